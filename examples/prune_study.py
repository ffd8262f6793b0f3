"""The thesis' pruning experiment (Tables 4.1/4.2) on ONE training sequence of the synthetic world, AugUndo on and off.

Per seed and augmentation setting (``--aug augundo`` = "all", ``--aug none``):

1. a dense run (``--dense-steps``), shared by every method of that seed and setting;
2. from its ``last.pt`` (``train --init``): irregular, filter and pattern pruning at 55.6%, each
   ``--admm-steps`` of ADMM, hard pruning and ``--finetune-steps`` of masked fine-tuning;
3. a "dense continued" control: the same ``--admm-steps + --finetune-steps`` further steps from the
   same weights without pruning, so that every pruned network is compared with a dense one trained
   exactly as long;
4. every run's ``last.pt`` (the dense run's too) is evaluated on the held-out test sequence with
   ``python -m integrations.sc_depth eval`` (depth and KITTI odometry errors).

It writes ``OUT/results.csv`` (one row per run), a markdown table (``--table``, default
``OUT/table.md``): abs_rel, rmse, a1, t_rel, r_rel as mean ± std over the seeds, and a figure of the
first setting's first seed (``--figure``, default ``OUT/pruning.png``): each pruned layer's sparsity per
method, the ADMM gap over the steps and the pattern library (``integrations.sc_depth.plots.plot_pruning``).

Every step is a subprocess (``--jobs`` at once, each with ``OMP_NUM_THREADS=--threads``); finished runs
are skipped and partial ones resumed, so the script can be stopped and started again (a run is
finished when its ``last.pt`` holds its last step). ``OUT/study.json`` keeps the settings that shape
the runs (:data:`SETTINGS`); a later start with other ones is refused, naming them, since its
finished runs would be reused under the new settings' table header. More ``--seeds``, ``--augs`` or
``--methods`` add runs. With
``--dense-root DIR`` the dense runs already exist as ``DIR/<all|none>-s<seed>/`` (with ``last.pt``) and
are not trained here.

    python examples/prune_study.py --data data/world64 --out runs/prune_study \\
        --dense-root runs/baselines/runs --jobs 2            # the CPU study (defaults below)
    examples/prune_study_gpu.sh                                 # 128x416, thousands of steps, one GPU
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from integrations.args import DefaultsHelpFormatter, csv_arg, flag_name, length_list_text, parse_size  # noqa: E402
from integrations.loop import check_out  # noqa: E402
from integrations.sc_depth.cli import USER_ERRORS  # noqa: E402
from integrations.sc_depth.options import check_options, read_config, shown_option, train_options  # noqa: E402
from integrations.sc_depth.pruning import admm_interval  # noqa: E402
from integrations.sc_depth.runfiles import read_json, same_option, write_json  # noqa: E402
from integrations.sc_depth.stats import trapped, trapped_count  # noqa: E402
from integrations.world.layout import check_world  # noqa: E402

AUGS = {"all": "augundo", "none": "none"}  # run-folder tag -> train --aug
METHODS = ("dense", "dense-continued", "irregular", "filter", "pattern")
COLUMNS = ("abs_rel", "rmse", "a1", "t_rel", "r_rel")
TITLES = {"dense": "SC-Depth (dense)", "dense-continued": "SC-Depth (dense, continued)",
          "irregular": "Irregular pruned", "filter": "Filter (structure) pruned", "pattern": "Pattern pruned",
          "pattern+connectivity": "Pattern + connectivity pruned"}


@dataclass
class Job:
    """One run: train (unless done) then eval (unless done); ``after``: names that must finish first."""

    name: str
    train: list[str] | None
    eval: list[str]
    run: Path
    metrics: Path
    total_steps: int
    after: list[str] = field(default_factory=list)


SETTINGS = ("data", "dense_root", "train_sequences", "size", "batch_size", "preset", "dense_steps", "admm_steps",
            "finetune_steps", "sparsity", "rho", "admm_every", "val_every", "val_frames", "vo_lengths")
"""The options that shape the study's runs (kept in OUT/study.json); the others (jobs, threads, device,
checkpoint interval, time limit, where the table goes) do not change what a run computes."""


def check_settings(a: argparse.Namespace, out: Path) -> str | None:
    """The error for an OUT whose study.json has other :data:`SETTINGS`; writes it when there is none
    (an OUT from before study.json existed is not checked: its first start writes the settings given).
    Folders are compared resolved and sizes and lengths parsed, so another spelling of the same
    setting is the same setting."""
    mine = {k: getattr(a, k) for k in SETTINGS}
    mine["data"] = str(Path(a.data).resolve())
    mine["dense_root"] = a.dense_root and str(Path(a.dense_root).resolve())
    mine["size"] = "x".join(map(str, parse_size(a.size)))
    mine["vo_lengths"] = length_list_text(a.vo_lengths)
    path = out / "study.json"
    if path.is_file():
        saved = read_json(path)
        diff = [k for k in SETTINGS if saved.get(k) != mine[k]]
        if diff:
            return (f"{out} holds a study with other settings ("
                    + ", ".join(f"{flag_name(k)} {saved.get(k)} there, {mine[k]} now" for k in diff)
                    + "): its finished runs would be reused; choose another --out")
        return None
    out.mkdir(parents=True, exist_ok=True)
    write_json(path, mine)
    return None


def train_problems(plan: dict) -> list[str]:
    """What train would refuse in the runs' own commands (a --sparsity of 2, a bad size), found before
    any run starts instead of after the dense ones (the first seed's commands: the others differ only
    in --seed and --out)."""
    problems: list[str] = []
    for job in next(iter(plan.values())):
        if job.train is None:
            continue
        try:
            opts = train_options(job.train[4:])  # after "python -m integrations.sc_depth train"
        except ValueError as e:
            problems += [str(e)] if str(e) not in problems else []
            continue
        opts.init = None  # the dense run it names is trained first (or, with --dense-root, checked apart)
        problems += [p for p in check_options(opts) if p not in problems]
    return problems


DENSE_SETTINGS = ("data", "aug", "preset", "seed", "size", "batch_size", "train_sequences")
"""What a --dense-root run must share with the study's own runs (its config.json against theirs)."""


def dense_root_problems(plan: dict) -> list[str]:
    """The --dense-root runs whose config.json differs from the study's runs in :data:`DENSE_SETTINGS`
    (the table's header would state settings that their row was not trained with)."""
    problems = []
    for jobs in plan.values():
        dense, later = jobs[0], next((j for j in jobs if j.train is not None), None)
        config = dense.run / "config.json"
        if later is None or not config.is_file():
            continue
        have, want = read_config(config), train_options(later.train[4:]).__dict__
        differ = [f"{flag_name(k)} {shown_option(k, have[k])} (the study: {shown_option(k, want[k])})"
                  for k in DENSE_SETTINGS if k in have and not same_option(k, have[k], want[k])]
        if differ:
            problems.append(f"{dense.run}: " + ", ".join(differ))
    return problems


def checkpoint_step(run: Path) -> int:
    """The step of RUN/last.pt (0 if there is none or it cannot be read). Not log.csv's last step: a
    run stopped while it wrote its last checkpoint has logged steps that last.pt does not hold."""
    try:
        ckpt = torch.load(run / "last.pt", map_location="cpu", mmap=True, weights_only=False)
        return int(ckpt["step"])
    except Exception:  # missing, damaged, another kind of file: not finished (the trainer names a damaged one)
        return 0


def train_done(run: Path, steps: int) -> bool:
    return checkpoint_step(run) >= steps


def dense_finished(run: Path, steps: int) -> bool:
    """A --dense-root run trained to ``--dense-steps`` (read from its last.pt: a run resumed with another
    ``--steps`` keeps its first config.json)."""
    return train_done(run, steps)


def commands(a: argparse.Namespace, tag: str, seed: int) -> list[Job]:
    """The jobs of one (augmentation, seed): dense (unless --dense-root), continued control, pruned runs, evals."""
    py, out = sys.executable, Path(a.out) / "runs" / f"{tag}-s{seed}"
    common = ["--data", str(a.data), "--aug", AUGS[tag], "--preset", a.preset, "--seed", str(seed),
              "--size", a.size, "--batch-size", str(a.batch_size), "--train-sequences", a.train_sequences,
              "--device", a.device, "--no-progress"]
    evaluate = [py, "-m", "integrations.sc_depth", "eval", "--data", str(a.data), "--vo-lengths", a.vo_lengths,
                "--device", a.device]
    jobs = []
    if a.dense_root:
        dense_run, dense_train = Path(a.dense_root) / f"{tag}-s{seed}", None
    else:
        dense_run = out / "dense"
        dense_train = [py, "-m", "integrations.sc_depth", "train", *common, "--out", str(dense_run),
                       "--steps", str(a.dense_steps), "--val-every", str(a.val_every), "--val-frames", str(a.val_frames),
                       "--checkpoint-every", str(a.checkpoint_every)]
    dense_eval = out / "dense-eval"
    jobs.append(Job(f"{tag}-s{seed}/dense", dense_train, evaluate + ["--checkpoint", str(dense_run / "last.pt"),
                                                                      "--out", str(dense_eval)],
                    dense_run, dense_eval / "metrics.json", a.dense_steps))
    extra = a.admm_steps + a.finetune_steps
    for method in a.methods:
        run = out / method
        prune = ["--prune", "none"] if method == "dense-continued" else [
            "--prune", method, "--sparsity", str(a.sparsity), "--admm-steps", str(a.admm_steps),
            "--finetune-steps", str(a.finetune_steps), "--rho", str(a.rho), "--admm-every", str(a.admm_every)]
        train = [py, "-m", "integrations.sc_depth", "train", *common, "--out", str(run), "--init", str(dense_run),
                 "--steps", str(extra), "--val-every", "0", "--checkpoint-every", str(a.checkpoint_every), *prune]
        jobs.append(Job(f"{tag}-s{seed}/{method}", train, evaluate + ["--checkpoint", str(run / "last.pt"),
                                                                       "--out", str(run / "eval")],
                        run, run / "eval" / "metrics.json", extra, after=[f"{tag}-s{seed}/dense"]))
    return jobs


def run_jobs(jobs: list[Job], n_parallel: int, threads: int, logs: Path,
             time_limit: float = 0) -> tuple[list[str], list[str]]:
    """Run the jobs' commands as subprocesses, ``n_parallel`` at a time, dependencies first; returns the
    failed jobs and the jobs left unfinished at ``time_limit`` seconds (0: none), whose running
    subprocesses are stopped there (a rerun resumes them from their last checkpoint)."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    logs.mkdir(parents=True, exist_ok=True)
    pending, running, done, failed = list(jobs), {}, set(), []
    deadline = time.monotonic() + time_limit if time_limit > 0 else math.inf
    try:
        while pending or running:
            if time.monotonic() > deadline:
                stop(running)
                stopped = [*running, *(j.name for j in pending)]
                print(f"[{time.strftime('%H:%M:%S')}] --time-limit {time_limit:g} s reached: stopped "
                      f"{len(running)} running and {len(pending)} waiting jobs (rerun to continue)", flush=True)
                return failed, stopped
            for job in [j for j in pending if all(d in done for d in j.after)][:max(0, n_parallel - len(running))]:
                pending.remove(job)
                steps = job_steps(job)
                if not steps:
                    done.add(job.name)
                    continue
                log = (logs / (job.name.replace("/", "_") + ".log")).open("a")
                print(f"[{time.strftime('%H:%M:%S')}] start {job.name}: {' / '.join(s[0] for s in steps)}", flush=True)
                running[job.name] = (job, steps, log, subprocess.Popen(steps[0][1], cwd=ROOT, env=env, stdout=log,
                                                                        stderr=subprocess.STDOUT))
            time.sleep(0.5)
            for name, (job, steps, log, proc) in list(running.items()):
                if proc.poll() is None:
                    continue
                if proc.returncode != 0:
                    print(f"[{time.strftime('%H:%M:%S')}] FAILED {name} ({steps[0][0]}, exit {proc.returncode}); "
                          f"see {log.name}", flush=True)
                    failed.append(name)
                    log.close()
                    del running[name]
                    pending = [j for j in pending if name not in j.after] + []  # its dependants cannot run
                    failed += [j.name for j in jobs if name in j.after and j.name not in failed]
                    continue
                steps.pop(0)
                if steps:
                    running[name] = (job, steps, log, subprocess.Popen(steps[0][1], cwd=ROOT, env=env, stdout=log,
                                                                        stderr=subprocess.STDOUT))
                else:
                    print(f"[{time.strftime('%H:%M:%S')}] done {name}", flush=True)
                    log.close()
                    done.add(name)
                    del running[name]
    except KeyboardInterrupt:  # Ctrl-C: the running subprocesses stop too (a rerun resumes them)
        stop(running)
        raise
    return failed, []


def stop(running: dict) -> None:
    """Stop the running jobs' subprocesses (terminate, then kill after 30 s) and close their logs."""
    for _, _, _, proc in running.values():
        proc.terminate()
    for _, _, log, proc in running.values():
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def job_steps(job: Job) -> list[tuple[str, list[str]]]:
    """What is left of a job: (train | resume, argv) and (eval, argv), skipping what is finished."""
    steps = []
    if job.train is not None and not train_done(job.run, job.total_steps):
        resume = ["--resume"] if (job.run / "last.pt").is_file() else []
        steps.append(("resume" if resume else "train", job.train + resume))
    if steps or not job.metrics.is_file():
        steps.append(("eval", job.eval))
    return steps


def read_row(job: Job, tag: str, seed: int, method: str) -> dict | None:
    """One results.csv row from a finished job's metrics.json (and its sparsity.json), or None."""
    if not job.metrics.is_file():
        return None
    m = read_json(job.metrics)  # a damaged one: a ValueError naming it
    odo = [v for v in m.get("odometry", {}).values() if "error" not in v]
    row = {"aug": tag, "seed": seed, "method": method, **{k: m["depth"].get(k, math.nan) for k in COLUMNS[:3]}}
    for k in COLUMNS[3:]:  # the mean over the test sequences (the world has one)
        row[k] = statistics.fmean(v[k] for v in odo) if odo else math.nan
    sparsity = job.run / "sparsity.json"
    row["sparsity"] = read_json(sparsity)["total"]["sparsity"] if sparsity.is_file() else 0.0
    row["trapped"] = trapped(job.run / "log.csv")  # ended in the degenerate early phase (docs/training.md)
    return row


def table(rows: list[dict], a: argparse.Namespace) -> str:
    """Thesis Tables 4.1/4.2's layout: per augmentation setting and method, mean ± std over the seeds."""
    def cell(values: list[float], digits: int) -> str:
        v = [x for x in values if not math.isnan(x)]
        if not v:
            return "n/a"
        if len(v) == 1:  # one seed: no spread to show
            return f"{v[0]:.{digits}f}"
        return f"{statistics.fmean(v):.{digits}f} ± {statistics.stdev(v):.{digits}f}"

    lines = [f"Pruning study: train on {a.train_sequences} of {a.data}, test on the held-out test sequence; "
             f"{a.size}, batch {a.batch_size}, dense {a.dense_steps} steps, then {a.admm_steps} ADMM + "
             f"{a.finetune_steps} fine-tuning steps (Z/U update every {admm_interval(a.admm_every, a.admm_steps)}; "
             f"the continued control: {a.admm_steps + a.finetune_steps} dense steps); "
             f"sparsity {a.sparsity} of the encoders' 3x3 convolutions; every network at its last.pt; "
             f"mean ± std over seeds {a.seeds}.", "",
             "| model | AugUndo | seeds | sparsity | abs_rel | rmse | a1 | t_rel (%) | r_rel (°/100m) | trapped |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for tag in a.augs:
        for method in ("dense", *a.methods):
            sel = [r for r in rows if r["aug"] == tag and r["method"] == method]
            if not sel:
                continue
            digits = {"abs_rel": 3, "rmse": 2, "a1": 3, "t_rel": 2, "r_rel": 2}
            cells = [cell([r[k] for r in sel], digits[k]) for k in COLUMNS]
            lines.append(f"| {TITLES.get(method, method)} | {'on' if tag == 'all' else 'off'} | {len(sel)} | "
                         f"{statistics.fmean(r['sparsity'] for r in sel):.3f} | " + " | ".join(cells) +
                         f" | {trapped_count([r['trapped'] for r in sel])} |")
    return "\n".join(lines) + "\n"


def figure_of(plan: dict, a: argparse.Namespace, path: Path) -> Path | None:
    """``plot_pruning`` of the first setting's first seed (every method's sparsity per layer, ADMM gap and
    pattern library), or None while none of its runs has been hard-pruned."""
    from integrations.sc_depth.plots import plot_pruning

    tag, seed = a.augs[0], a.seeds[0]
    runs = {job.name.split("/", 1)[1]: job.run for job in plan[(tag, seed)]}
    if not any((run / "sparsity.json").is_file() for run in runs.values()):
        return None
    return plot_pruning(path, runs, title=f"AugUndo {'on' if tag == 'all' else 'off'}, seed {seed}: dense "
                        f"{a.dense_steps} steps, then {a.admm_steps} ADMM (Z/U update every "
                        f"{admm_interval(a.admm_every, a.admm_steps)}) + {a.finetune_steps} fine-tuning steps")


def seed_list(text: str) -> list[int]:
    """``--seeds 0,1,2``: distinct integers >= 0, at least one (argparse reports the message)."""
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seeds like 0,1,2, got {text!r}") from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct seeds >= 0 like 0,1,2, got {text!r}")
    return seeds


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=DefaultsHelpFormatter)
    p.add_argument("--data", default="data/world64", help="the synthetic world (python -m integrations.world)")
    p.add_argument("--out", default="runs/prune_study", help="runs, logs, results.csv, table.md")
    p.add_argument("--table", default=None, help="markdown table file (default: OUT/table.md)")
    p.add_argument("--figure", default=None, help="the pruning figure of the first setting's first seed "
                   "(default: OUT/pruning.png)")
    p.add_argument("--dense-root", default=None, help="dense runs already trained as DIR/<all|none>-s<seed>/")
    p.add_argument("--seeds", default="0,1,2", type=seed_list,
                   help="the seeds to run, a comma-separated list (ablate's --seeds is a count: 3 there is 0,1,2 here)")
    p.add_argument("--augs", default="all,none", help="all = --aug augundo, none = --aug none")
    p.add_argument("--methods", default="dense-continued,irregular,filter,pattern",
                   help="besides the dense run: dense-continued, irregular, filter, pattern, pattern+connectivity")
    p.add_argument("--train-sequences", default="seq_00", help="ONE training sequence, as in the thesis")
    p.add_argument("--size", default="64x224")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--preset", default="kitti-mono")
    p.add_argument("--dense-steps", type=int, default=300)
    p.add_argument("--admm-steps", type=int, default=80)
    p.add_argument("--finetune-steps", type=int, default=80)
    p.add_argument("--sparsity", type=float, default=0.556)
    p.add_argument("--rho", type=float, default=1e-2)
    p.add_argument("--admm-every", type=int, default=0, metavar="N",
                   help="Z/U update every N ADMM steps (train's --admm-every; 0: --admm-steps // 8, at least 1). "
                        "docs/pruning.md: at --lr 1e-4 the gap falls for irregular and pattern pruning with 50 "
                        "steps between updates, not with 10, and not for filter pruning")
    p.add_argument("--val-every", type=int, default=100, help="validation of the dense runs trained here")
    p.add_argument("--val-frames", type=int, default=32)
    p.add_argument("--checkpoint-every", type=int, default=40, help="last.pt of every run trained here every N steps")
    p.add_argument("--vo-lengths", type=length_list_text, default="10,20,40,60,80",
                   help="eval's segment lengths, metres (checked here, before any training)")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--jobs", type=int, default=2, help="subprocesses at once")
    p.add_argument("--threads", type=int, default=1, help="OMP_NUM_THREADS of each subprocess")
    p.add_argument("--time-limit", type=float, default=0, metavar="SECONDS",
                   help="stop the jobs still running after this long (0: no limit) and write the table of the "
                        "finished ones; exit status 3 then, and a rerun continues the rest")
    return p


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    a.augs = csv_arg(a.augs)
    a.methods = csv_arg(a.methods)
    bad = [t for t in a.augs if t not in AUGS] + [m for m in a.methods if m not in (*METHODS[1:], "pattern+connectivity")]
    if bad:
        print(f"error: unknown --augs/--methods entries {bad}", file=sys.stderr)
        return 2
    if not a.augs:
        print(f"error: --augs names no setting (choose from {', '.join(AUGS)})", file=sys.stderr)
        return 2
    if a.jobs < 1 or a.threads < 1:
        print(f"error: --jobs and --threads must be >= 1, got {a.jobs} and {a.threads}", file=sys.stderr)
        return 2
    try:  # every run would fail on a wrong --data, one by one
        check_out(a.out)
        check_world(a.data, csv_arg(a.train_sequences))
    except USER_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if a.dense_root:
        missing = [f"{t}-s{s}" for t in a.augs for s in a.seeds if not dense_finished(Path(a.dense_root) / f"{t}-s{s}", a.dense_steps)]
        if missing:
            print(f"error: --dense-root {a.dense_root}: no run trained to --dense-steps {a.dense_steps} for "
                  f"{', '.join(missing)}", file=sys.stderr)
            return 1
    out = Path(a.out)
    plan = {(t, s): commands(a, t, s) for t in a.augs for s in a.seeds}
    try:
        problems = train_problems(plan) or (dense_root_problems(plan) if a.dense_root else [])
    except USER_ERRORS as e:  # a --dense-root run's damaged config.json, named
        problems = [str(e)]
    if problems:
        print("error: " + "; ".join(problems), file=sys.stderr)
        return 2
    problem = check_settings(a, out)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 1
    every = [j for jobs in plan.values() for j in jobs]
    first = [j for j in every if not j.after]  # the dense runs, which every other job waits for
    try:
        failed, stopped = run_jobs(first + [j for j in every if j.after], a.jobs, a.threads, out / "logs", a.time_limit)
    except KeyboardInterrupt:
        print("interrupted: the running jobs were stopped; rerun the same command to go on (a run resumes from "
              "its last checkpoint)", file=sys.stderr)
        return 130
    rows = []
    try:
        for (tag, seed), jobs in plan.items():
            for job in jobs:
                row = read_row(job, tag, seed, job.name.split("/", 1)[1])
                if row is not None:
                    rows.append(row)
    except USER_ERRORS as e:  # a damaged metrics.json or sparsity.json, named
        print(f"error: {e}", file=sys.stderr)
        return 1
    with (out / "results.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, ["aug", "seed", "method", *COLUMNS, "sparsity", "trapped"])
        w.writeheader()
        w.writerows(rows)
    text = table(rows, a)
    path = Path(a.table) if a.table else out / "table.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    print(text)
    figure = figure_of(plan, a, Path(a.figure) if a.figure else out / "pruning.png")
    if figure is not None:
        print(f"wrote {figure}")
    print(f"wrote {out / 'results.csv'} and {path}" + (f"; FAILED: {', '.join(failed)}" if failed else "")
          + (f"; not finished at the time limit: {', '.join(stopped)}" if stopped else ""))
    return 1 if failed else 3 if stopped else 0


if __name__ == "__main__":
    sys.exit(main())

"""Visual odometry of SC-Depth against its two baselines on the same tiny data: one Table II-shaped table.

Trains and evaluates, on ONE training sequence of the embedded world, with the same frames, steps budget,
batch size, frame size and seeds:

- SC-Depth with ``standard`` augmentation and with ``augundo`` (``python -m integrations.sc_depth``);
- DeepVO (supervised on ground-truth poses) without and with photometric augmentation
  (``python -m integrations.deepvo``);
- the geometric monocular VO (``python -m integrations.geometric_vo``; no training, deterministic).

Then every method's trajectory on every test sequence is scored with the same function (SC-Depth's
``odometry_metrics``, KITTI devkit drift) under the same alignment (``--align``, default ``scale``,
SC-Depth's protocol; DeepVO is also reported unaligned, since it predicts metric scale), read from the pose
files the evals write. Output: ``--table`` (default ``OUT/table.md``): t_rel, r_rel and ATE per test
sequence, mean ± std over the seeds; ``OUT/trajectories.png``: every trajectory over the ground truth;
``OUT/results.json``: every number.

Resumable: a finished run (``eval/metrics.json``) is skipped, an interrupted one continues with
``--resume``. ``--jobs 2`` runs two trainings at once, each a subprocess with ``OMP_NUM_THREADS=1``.
``--scdepth-root DIR`` takes the SC-Depth runs from ``DIR/standard-s<seed>/`` and ``DIR/all-s<seed>/``
(``all`` = augundo), each with ``eval/metrics.json`` and the eval's pose files, instead of training them.

    python examples/vo_baselines.py --data data/world64 --out runs/vo --seeds 0,1,2 --jobs 2 \\
        --scdepth-root /path/to/sc_depth_runs
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from integrations.args import DefaultsHelpFormatter, csv_arg, flag_name, int_list_arg, length_list_arg, size_arg  # noqa: E402
from integrations.deepvo.options import check_options as deepvo_check_options  # noqa: E402
from integrations.deepvo.options import train_options as deepvo_train_options  # noqa: E402
from integrations.loop import check_out, clear_unresumable  # noqa: E402
from integrations.sc_depth.cli import USER_ERRORS  # noqa: E402
from integrations.sc_depth.metrics import align_trajectory, odometry_metrics, read_kitti_poses  # noqa: E402
from integrations.sc_depth.options import check_options as sc_check_options  # noqa: E402
from integrations.sc_depth.options import train_options as sc_train_options  # noqa: E402
from integrations.sc_depth.runfiles import read_json, same_option  # noqa: E402
from integrations.sc_depth.stats import trapped, trapped_count  # noqa: E402
from integrations.world.layout import check_world, read_sequence, read_split  # noqa: E402

METHODS = {  # key: (label, family, variant)
    "scdepth-standard": ("SC-Depth standard", "sc_depth", "standard"),
    "scdepth-augundo": ("SC-Depth augundo", "sc_depth", "augundo"),
    "deepvo-none": ("DeepVO", "deepvo", "none"),
    "deepvo-photometric": ("DeepVO + photometric", "deepvo", "photometric"),
    "geometric": ("Geometric VO (VISO2-M-like)", "geometric_vo", ""),
}
SCDEPTH_ROOT_NAMES = {"standard": "standard", "augundo": "all"}  # --scdepth-root folder names
COLOURS = {"scdepth-standard": "tab:blue", "scdepth-augundo": "tab:green", "deepvo-none": "tab:orange",
           "deepvo-photometric": "tab:red", "geometric": "tab:purple"}


@dataclass
class Job:
    """One run: its commands in order (train, eval), its folder, and where its eval lands."""

    name: str
    commands: list[list[str]] = field(default_factory=list)
    run: Path | None = None
    eval_dir: Path | None = None

    @property
    def done(self) -> bool:
        return (self.eval_dir / "metrics.json").is_file()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=DefaultsHelpFormatter)
    p.add_argument("--data", type=Path, default=None, metavar="DIR",
                   help="the world; rendered there (3 sequences x --frames at --size, --world-seed) if missing; "
                        "default OUT/world")
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "vo_baselines", metavar="OUT", help="output folder")
    p.add_argument("--table", type=Path, default=None, metavar="FILE", help="the markdown table; default OUT/table.md")
    p.add_argument("--seeds", type=int_list_arg, default=(0, 1, 2), metavar="S1,S2", help="seeds (>= 3 for a spread)")
    p.add_argument("--steps", type=int, default=300, help="training steps of every learned method")
    p.add_argument("--batch-size", type=int, default=4, help="batch size of every learned method")
    p.add_argument("--size", type=size_arg, default=(64, 224), metavar="HxW", help="frame size")
    p.add_argument("--train-sequences", type=csv_arg, default=["seq_00"], metavar="A", help="the training sequence")
    p.add_argument("--max-frames", type=int, default=None, metavar="N", help="frames of it (default: all)")
    p.add_argument("--vo-lengths", type=length_list_arg, default=(10, 20, 40, 60, 80), metavar="L1,L2",
                   help="KITTI segment lengths, metres")
    p.add_argument("--align", choices=("scale", "7dof"), default="scale", help="alignment of the table")
    p.add_argument("--deepvo-width", type=float, default=0.25, help="DeepVO --width (channels of Table I x this)")
    p.add_argument("--deepvo-hidden", type=int, default=None, help="DeepVO LSTM units (default: 1000 x width)")
    p.add_argument("--deepvo-val-every", type=int, default=50, help="DeepVO validation interval (steps)")
    p.add_argument("--deepvo-patience", type=int, default=4, help="DeepVO early stop (validations)")
    p.add_argument("--methods", type=csv_arg, default=list(METHODS), metavar="M1,M2",
                   help=f"methods to run, of {', '.join(METHODS)}")
    p.add_argument("--scdepth-root", type=Path, default=None, metavar="DIR",
                   help="existing SC-Depth runs DIR/<standard|all>-s<seed>/ with eval/ (not trained here)")
    p.add_argument("--jobs", type=int, default=1, help="runs at once (subprocesses, OMP_NUM_THREADS=1 each)")
    p.add_argument("--frames", type=int, default=150, help="frames per sequence when rendering the world")
    p.add_argument("--world-seed", type=int, default=3, help="seed when rendering the world")
    return p


def _py(module: str, *args: object) -> list[str]:
    return [sys.executable, "-m", module, *[str(a) for a in args]]


def _common(a: argparse.Namespace, seed: int) -> list[str]:
    cmd = ["--seed", seed, "--steps", a.steps, "--size", f"{a.size[0]}x{a.size[1]}", "--batch-size", a.batch_size,
           "--train-sequences", ",".join(a.train_sequences), "--no-progress"]
    if a.max_frames is not None:
        cmd += ["--max-frames", a.max_frames]
    return [str(c) for c in cmd]


SCDEPTH_FIXED = {"preset": "kitti-mono", "val_every": 100, "val_frames": 32}
"""The train options this study gives its own SC-Depth runs (and compares with a finished run's config.json)."""


def make_jobs(a: argparse.Namespace) -> list[Job]:
    """Every run still to train or evaluate (SC-Depth ones only without --scdepth-root)."""
    lengths = ",".join(map(str, a.vo_lengths))
    jobs = []
    for key in a.methods:
        _, family, variant = METHODS[key]
        if family == "geometric_vo":
            ev = a.out / "runs" / "geometric" / "eval"
            jobs.append(Job(key, [_py("integrations.geometric_vo", "eval", "--data", a.data, "--out", ev,
                                      "--vo-lengths", lengths, "--align", "scale,7dof",
                                      "--size", f"{a.size[0]}x{a.size[1]}")], None, ev))  # the learned methods' frames
            continue
        for seed in a.seeds:
            if family == "sc_depth" and a.scdepth_root is not None:
                continue
            run = a.out / "runs" / f"{key}-s{seed}"
            resume = ["--resume"] if (run / "last.pt").is_file() else []
            if family == "sc_depth":
                fixed = [x for k, v in SCDEPTH_FIXED.items() for x in (flag_name(k), v)]
                train = _py("integrations.sc_depth", "train", "--data", a.data, "--out", run, "--aug", variant,
                            *fixed, *_common(a, seed), *resume)
                ev = _py("integrations.sc_depth", "eval", "--data", a.data, "--checkpoint", run, "--out", run / "eval",
                         "--vo-lengths", lengths)
            else:
                hidden = ["--hidden", a.deepvo_hidden] if a.deepvo_hidden is not None else []
                train = _py("integrations.deepvo", "train", "--data", a.data, "--out", run, "--aug", variant,
                            "--width", a.deepvo_width, *hidden, "--val-every", a.deepvo_val_every,
                            "--patience", a.deepvo_patience, *_common(a, seed), *resume)
                ev = _py("integrations.deepvo", "eval", "--data", a.data, "--checkpoint", run, "--out", run / "eval",
                         "--vo-lengths", lengths, "--align", "none,scale,7dof")
            jobs.append(Job(f"{key}-s{seed}", [train, ev], run, run / "eval"))
    return jobs


TRAIN_OPTIONS = {"integrations.sc_depth": (sc_train_options, sc_check_options),
                 "integrations.deepvo": (deepvo_train_options, deepvo_check_options)}


def train_problems(jobs: list[Job]) -> list[str]:
    """What train would refuse in the jobs' train commands (checked by each trainer's own options:
    ranges, sizes, files), each problem once."""
    problems: list[str] = []
    for job in jobs:
        cmd = job.commands[0]
        if cmd[3] != "train":
            continue
        parse, check = TRAIN_OPTIONS[cmd[2]]
        try:  # after "python -m MODULE train"
            found = check(parse(cmd[4:]))
        except ValueError as e:
            found = [str(e)]
        problems += [p for p in found if p not in problems]
    return problems


def run_job(job: Job, logs: Path) -> tuple[str, float, str | None]:
    """Run a job's commands in turn (OMP_NUM_THREADS=1); returns (name, seconds, error or None)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [v for v in [os.environ.get("PYTHONPATH")] if v])
    start = time.perf_counter()
    if job.run is not None:
        clear_unresumable(job.run)  # a run killed before its first last.pt starts afresh (no --resume was planned)
    log = logs / f"{job.name}.log"
    with log.open("a") as f:
        for cmd in job.commands:
            f.write("$ " + " ".join(cmd) + "\n")
            f.flush()
            if subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=ROOT).returncode != 0:
                return job.name, time.perf_counter() - start, f"failed, see {log}"
    return job.name, time.perf_counter() - start, None


def ensure_world(a: argparse.Namespace) -> None:
    if (a.data / "test.txt").is_file():
        return
    if a.data_given and a.data.exists():
        raise ValueError(f"--data {a.data}: no test.txt, so not a prepared world (leave --data out to render one "
                         f"into {a.out / 'world'}, or name a folder that does not exist yet)")
    from integrations.world import render_world

    print(f"rendering the world into {a.data} (3 sequences x {a.frames} frames, {a.size[0]}x{a.size[1]})")
    render_world(a.data, sequences=3, frames=a.frames, size=a.size, seed=a.world_seed, progress=False)


def scdepth_eval_dir(a: argparse.Namespace, variant: str, seed: int) -> Path:
    """Where an SC-Depth run's eval is: under --scdepth-root, or trained here."""
    if a.scdepth_root is not None:
        return a.scdepth_root / f"{SCDEPTH_ROOT_NAMES[variant]}-s{seed}" / "eval"
    return a.out / "runs" / f"scdepth-{variant}-s{seed}" / "eval"


def check_scdepth_root(a: argparse.Namespace) -> list[str]:
    """Errors for missing runs, warnings (printed) for runs trained with other settings than this study's."""
    errors = []
    for key in a.methods:
        if METHODS[key][1] != "sc_depth":
            continue
        for seed in a.seeds:
            ev = scdepth_eval_dir(a, METHODS[key][2], seed)
            if not (ev / "metrics.json").is_file():
                errors.append(f"--scdepth-root: {ev / 'metrics.json'} does not exist (run not finished or named "
                              f"differently; expected DIR/<standard|all>-s<seed>/eval/)")
                continue
            diff = config_diff(a, ev.parent / "config.json", seed)
            if diff:
                print(f"warning: {ev.parent / 'config.json'} differs from this study's settings: {diff}",
                      file=sys.stderr)
    return errors


def config_diff(a: argparse.Namespace, config: Path, seed: int, key: str | None = None) -> dict:
    """The settings in which a run's config.json differs from this study's ({} if it has none): the
    shared ones, and with ``key`` (a run of this study's own) the ones :func:`make_jobs` passes to
    that method (a DeepVO run of another --deepvo-width was reused, its table note saying the new one)."""
    if not config.is_file():
        return {}
    c = read_json(config)
    want = {"steps": a.steps, "batch_size": a.batch_size, "size": list(a.size),
            "train_sequences": list(a.train_sequences), "max_frames": a.max_frames, "seed": seed}
    if key is not None:
        family, variant = METHODS[key][1:]
        want["aug"] = variant
        if family == "deepvo":
            want.update(width=a.deepvo_width, hidden=a.deepvo_hidden, val_every=a.deepvo_val_every,
                        patience=a.deepvo_patience)
        elif family == "sc_depth":
            want.update(SCDEPTH_FIXED)
    diff = {k: c.get(k) for k, v in want.items() if c.get(k) != v}
    if c.get("data") is not None and not same_option("data", c["data"], str(a.data)):  # the world it learned from
        diff["data"] = c.get("data")
    return diff


def check_own_runs(a: argparse.Namespace, jobs: list[Job]) -> list[str]:
    """Runs already in OUT must have this study's settings (a finished one would be skipped, not retrained);
    the geometric VO's finished eval must be of this ``--data`` and ``--size`` (an eval from before its
    metrics.json recorded them is not checked)."""
    errors = []
    for job in jobs:
        if job.run is not None:
            key, seed = job.name.rsplit("-s", 1)
            diff = config_diff(a, job.run / "config.json", int(seed), key)
            if diff:
                errors.append(f"{job.run} was trained with other settings ({diff}); choose another --out")
        elif job.eval_dir is not None and (job.eval_dir / "metrics.json").is_file():
            metrics = read_json(job.eval_dir / "metrics.json")
            recorded, size = metrics.get("data"), metrics.get("size")
            if recorded is not None and not same_option("data", recorded, str(a.data)):
                errors.append(f"{job.eval_dir} was evaluated on another --data ({recorded}); choose another --out")
            elif size is not None and size != list(a.size):  # "stored": from before the study passed --size
                errors.append(f"{job.eval_dir} was evaluated at another size ({size}, not --size "
                              f"{a.size[0]}x{a.size[1]}); choose another --out")
    return errors


def check_test_sequences(a: argparse.Namespace) -> None:
    """Before any training: the training sequences are there, and every test sequence has
    ground-truth poses and fits the smallest --vo-lengths."""
    check_world(a.data, a.train_sequences)
    for name in read_split(a.data, "test", required=True):
        seq = read_sequence(a.data / name)
        if seq.poses is None:
            raise ValueError(f"{a.data / name}: no poses.txt, so its odometry cannot be scored")
        try:  # the ground truth against itself: the segments score() will need, by the same rule
            odometry_metrics(seq.poses, seq.poses, lengths=a.vo_lengths, step=10, align="none")
        except ValueError as e:
            raise ValueError(f"--vo-lengths on the test sequence {name}: {e}") from None


def trajectory_file(a: argparse.Namespace, key: str, seed: int, seq: str) -> Path:
    family, variant = METHODS[key][1:]
    if family == "sc_depth":
        return scdepth_eval_dir(a, variant, seed) / f"{seq}.txt"
    if family == "geometric_vo":
        return a.out / "runs" / "geometric" / "eval" / f"{seq}.txt"
    return a.out / "runs" / f"{key}-s{seed}" / "eval" / f"{seq}.txt"


def score(a: argparse.Namespace) -> dict:
    """Every method's metrics, recomputed from its pose files: {key: {align: {seq: [per-seed dicts]}}}."""
    results: dict = {}
    tests = read_split(a.data, "test")
    gts = {s: read_sequence(a.data / s).poses for s in tests}
    for key in a.methods:
        family = METHODS[key][1]
        seeds = [None] if family == "geometric_vo" else list(a.seeds)
        aligns = [a.align] + (["none"] if family == "deepvo" else [])
        results[key] = {al: {s: [] for s in tests} for al in aligns}
        for seed in seeds:
            for s in tests:
                path = trajectory_file(a, key, seed, s)
                pred = read_kitti_poses(path)
                for al in aligns:
                    m = odometry_metrics(gts[s], pred, lengths=a.vo_lengths, step=10, align=al)
                    results[key][al][s].append({**m, "seed": seed, "file": str(path)})
    return results


def _cell(values: list[float], digits: int = 2) -> str:
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        return f"{v[0]:.{digits}f}"
    return f"{v.mean():.{digits}f} ± {v.std(ddof=1):.{digits}f}"


def table(a: argparse.Namespace, results: dict) -> str:
    """Table II's shape: a row per test sequence (and the mean), per method t_rel, r_rel, ATE."""
    cols = [(key, a.align) for key in a.methods] + [(k, "none") for k in a.methods if METHODS[k][1] == "deepvo"]
    head = ["Seq."] + [f"{METHODS[k][0]}{' (unaligned)' if al == 'none' else ''} {m}" for k, al in cols
                       for m in ("t_rel (%)", "r_rel (°/100m)", "ATE (m)")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    tests = list(next(iter(results.values()))[a.align])
    for s in tests + ["mean"]:
        row = [s]
        for k, al in cols:
            per = results[k][al]
            for metric, d in (("t_rel", 2), ("r_rel", 2), ("ate", 3)):
                if s == "mean":  # per seed, the mean over test sequences; then mean ± std over seeds
                    vals = np.mean([[r[metric] for r in per[t]] for t in tests], axis=0)
                else:
                    vals = [r[metric] for r in per[s]]
                row.append(_cell(list(np.atleast_1d(vals)), d))
        lines.append("| " + " | ".join(row) + " |")
    seeds = ",".join(map(str, a.seeds))
    note = (f"\nAlignment: `{a.align}` for every method (unaligned: DeepVO predicts metric scale). Segments "
            f"{','.join(map(str, a.vo_lengths))} m. Mean ± std over seeds {seeds} (sample std); the geometric VO is "
            f"deterministic (one run). Training: {','.join(a.train_sequences)}, "
            f"{'all' if a.max_frames is None else a.max_frames} frames, {a.steps} steps, batch {a.batch_size}, "
            f"{a.size[0]}x{a.size[1]}; DeepVO width {a.deepvo_width} "
            f"(LSTM {a.deepvo_hidden or max(1, round(1000 * a.deepvo_width))} units).\n")
    return "\n".join(lines) + "\n" + note + "\n" + long_table(a, results, cols, tests)


def long_table(a: argparse.Namespace, results: dict, cols: list[tuple[str, str]], tests: list[str]) -> str:
    """The same numbers one method a row (easier to read than Table II's width), with the RPE and, for
    SC-Depth, how many of its runs ended in the degenerate early phase (docs/training.md)."""
    lines = ["| Method | align | Seq. | t_rel (%) | r_rel (°/100m) | ATE (m) | RPE t (m) | RPE r (°) | runs | trapped |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for k, al in cols:
        for s in tests:
            per = results[k][al][s]
            cells = [_cell([r[m] for r in per], d) for m, d in
                     (("t_rel", 2), ("r_rel", 2), ("ate", 3), ("rpe_t", 3), ("rpe_r", 3))]
            flags = [trapped(scdepth_eval_dir(a, METHODS[k][2], r["seed"]).parent / "log.csv") for r in per] \
                if METHODS[k][1] == "sc_depth" else []
            lines.append(f"| {METHODS[k][0]} | {al} | {s} | " + " | ".join(cells) + f" | {len(per)} | "
                         f"{trapped_count(flags)} |")
    return "\n".join(lines) + "\n"


def picture(a: argparse.Namespace, results: dict, path: Path) -> Path:
    """Every method's every trajectory (aligned with --align) over the ground truth, per test sequence."""
    from matplotlib.figure import Figure

    tests = list(next(iter(results.values()))[a.align])
    fig = Figure(figsize=(6.5 * len(tests), 6.5), dpi=100, layout="constrained")
    axes = fig.subplots(1, len(tests), squeeze=False)[0]
    for ax, s in zip(axes, tests):
        gt = read_sequence(a.data / s).poses
        gt = np.linalg.inv(gt[0]) @ gt  # from the first pose, as the predictions are aligned
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], "-", color="k", lw=2.5, label="ground truth")
        for key in a.methods:
            for i, r in enumerate(results[key][a.align][s]):
                pred = read_kitti_poses(r["file"])
                pred = np.linalg.inv(pred[0]) @ pred
                aligned, _ = align_trajectory(gt, pred, a.align)
                ax.plot(aligned[:, 0, 3], aligned[:, 2, 3], "-", color=COLOURS[key], lw=1.0, alpha=0.8,
                        label=METHODS[key][0] if i == 0 else None)
        ax.set_title(f"{s} (align {a.align}, every seed)")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    a.out = a.out.resolve()
    try:
        check_out(a.out)
    except FileExistsError as e:
        p.error(str(e))
    a.data_given = a.data is not None
    a.data = (a.data or a.out / "world").resolve()
    a.table = a.table or a.out / "table.md"
    # each seed and method once: a repeated one would be run twice into one folder and counted twice
    a.seeds, a.methods = tuple(dict.fromkeys(a.seeds)), list(dict.fromkeys(a.methods))
    unknown = [m for m in a.methods if m not in METHODS]
    if unknown:
        p.error(f"--methods: unknown {', '.join(unknown)}; choose from {', '.join(METHODS)}")
    if a.jobs < 1 or a.steps < 1 or a.batch_size < 1 or not a.seeds:
        p.error("--jobs, --steps and --batch-size must be >= 1 and --seeds non-empty")
    if a.scdepth_root is not None and not a.scdepth_root.is_dir():
        p.error(f"--scdepth-root {a.scdepth_root}: no such folder")
    if a.frames < 3:
        p.error(f"--frames must be >= 3 (a training triplet), got {a.frames}")
    problems = train_problems(make_jobs(a))
    if problems:  # each run would fail on its own after a start-up, and "rerun to resume" would not help
        p.error("the runs' train options: " + "; ".join(problems))
    if len(a.seeds) < 3:
        print(f"warning: {len(a.seeds)} seed(s): the table needs >= 3 for a spread", file=sys.stderr)
    try:
        return _study(a)
    except USER_ERRORS as e:  # a damaged file of the world or of a run, named
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # the queued runs are cancelled; a rerun resumes the others
        print("interrupted: rerun the same command to go on", file=sys.stderr)
        return 130


def _study(a: argparse.Namespace) -> int:
    a.out.mkdir(parents=True, exist_ok=True)
    ensure_world(a)
    check_test_sequences(a)
    if a.scdepth_root is not None:
        errors = check_scdepth_root(a)
        if errors:
            print("error: " + "\nerror: ".join(errors), file=sys.stderr)
            return 1
    logs = a.out / "logs"
    logs.mkdir(exist_ok=True)
    jobs = make_jobs(a)
    errors = check_own_runs(a, jobs)
    if errors:
        print("error: " + "\nerror: ".join(errors), file=sys.stderr)
        return 1
    todo = [j for j in jobs if not j.done]
    print(f"{len(todo)} run(s) to do, {a.jobs} at a time; logs in {logs}")
    failed = []
    with ThreadPoolExecutor(max_workers=a.jobs) as pool:
        for name, seconds, error in pool.map(lambda j: run_job(j, logs), todo):
            print(f"{name}: {error or 'done'} ({seconds:.0f} s)", flush=True)
            if error:
                failed.append(name)
    if failed:
        print(f"error: {len(failed)} run(s) failed: {', '.join(failed)}; rerun to resume", file=sys.stderr)
        return 1
    results = score(a)
    text = table(a, results)
    a.table.parent.mkdir(parents=True, exist_ok=True)
    a.table.write_text(text)
    (a.out / "results.json").write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    pic = picture(a, results, a.out / "trajectories.png")
    print(text)
    print(f"wrote {a.table}, {pic}, {a.out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

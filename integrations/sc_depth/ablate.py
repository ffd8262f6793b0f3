"""``python -m integrations.sc_depth ablate``: the AugUndo supplement's Table 2 (leave one out) and Fig. 2
(degree sweeps) as one command on the SC-Depth trainer.

Every run is a plain ``train`` + ``eval`` pair in ``OUT/runs/<variant>-s<seed>/`` (the trainer's run
folder, with the eval in ``eval/``). Variants and their folder names:

==============  ==============  ==================================================================
variant         folder          what is trained
==============  ==============  ==================================================================
``all``         ``all``         ``--aug augundo`` with the whole preset
``-FLP``        ``no-FLP``      ``--aug augundo --disable FLP`` (one per code of ``--codes``)
``standard``    ``standard``    a ``--baselines`` entry: ``--aug standard`` (also ``none``, ``naive``)
``ROT=10``      ``deg-ROT-10``  ``--aug augundo --degree ROT:10`` (one per value of ``--sweep``)
==============  ==============  ==================================================================

A run whose ``eval/metrics.json`` exists is done and skipped; a killed run is resumed from its
``last.pt``; a failing run is recorded in its ``result.json`` and the others go on. ``--collect OUT``
rebuilds ``results.csv``, ``table.md``, ``ablation.png`` (and ``sweep.png``) from the run folders
alone, so runs made elsewhere from the ``--dry-run`` lines merge the same way. Each run's
``trapped`` (it ended in the degenerate early phase: ``stats.trapped`` on its ``log.csv``, see
docs/training.md) is a column of ``results.csv``, and ``table.md`` counts them per variant. The runner drives the
trainer and the evaluation through their Python entry points (``--jobs 1``) or as subprocesses.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import re
import shlex
import subprocess
import sys
import threading
import time
import traceback
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..args import csv_arg, length_list_text
from ..loop import check_out, clear_unresumable
from ..world.layout import check_world
from .cli import USER_ERRORS
from .runfiles import last_step, read_json, write_json
from .stats import trapped, trapped_count

__all__ = ["Variant", "plan", "collect", "main", "DEPTH_KEYS", "ODOMETRY_KEYS"]

BASELINES = ("standard", "none", "naive")
DEPTH_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "mae", "imae", "irmse")
ODOMETRY_KEYS = ("t_rel", "r_rel", "ate")
OWN_FLAGS = ("--out", "--aug", "--disable", "--seed", "--resume", "--degree", "--data")  # the runner sets these
_FOLDER = re.compile(r"^(?P<slug>.+)-s(?P<seed>\d+)$")


@dataclass(frozen=True)
class Variant:
    """One configuration of the ablation: its label, folder name and trainer flags."""

    label: str
    slug: str
    aug: str
    disable: tuple[str, ...] = ()
    degree: tuple[str, float] | None = None

    def train_flags(self) -> list[str]:
        flags = ["--aug", self.aug]
        if self.disable:
            flags += ["--disable", ",".join(self.disable)]
        if self.degree is not None:
            flags += ["--degree", f"{self.degree[0]}:{self.degree[1]:g}"]
        return flags

    @staticmethod
    def from_slug(slug: str) -> "Variant":
        """The variant a folder name stands for (``all``, ``no-FLP``, ``standard``, ``deg-ROT-10``)."""
        if slug == "all":
            return Variant("all", "all", "augundo")
        if slug in BASELINES:
            return Variant(slug, slug, slug)
        if slug.startswith("no-"):
            codes = tuple(slug[3:].split("+"))
            return Variant("-" + "-".join(codes), slug, "augundo", disable=codes)
        m = re.fullmatch(r"deg-([A-Z]{3})-(.+)", slug)
        if m:
            v = float(m.group(2))
            return Variant(f"{m.group(1)}={v:g}", slug, "augundo", degree=(m.group(1), v))
        raise ValueError(f"run folder {slug!r}: not a variant name (all, no-CODE, standard, none, naive, deg-CODE-V)")


def preset_codes(preset: str) -> list[str]:
    """The paper codes of a preset, in its order, each once; a resize spanning 1 (``RZD+RZU``, one op)
    gives its two codes, which ``--disable`` takes one at a time (RZD: only the factors >= 1 stay)."""
    import augundo

    return list(dict.fromkeys(c for code in augundo.preset(preset).codes for c in code.split("+")))


def parse_codes(text: str, preset: str) -> list[str]:
    """``--codes``: ``all`` (every code of the preset), ``none`` (no leave-one-out runs) or ``FLP,ROT``."""
    have = preset_codes(preset)
    if text.strip().lower() == "all":
        return have
    if text.strip().lower() in ("none", ""):
        return []
    codes = [c.strip().upper() for c in text.split(",") if c.strip()]
    missing = [c for c in codes if c not in have]
    if missing:
        raise ValueError(f"--codes: {', '.join(missing)} not in preset {preset!r} (its codes: {', '.join(have)})")
    return list(dict.fromkeys(codes))


def parse_sweep(text: str | None) -> list[tuple[str, float]]:
    """``--sweep ROT:5,10,20`` -> ``[("ROT", 5.0), ("ROT", 10.0), ("ROT", 20.0)]``, checked by the trainer's rules."""
    if not text:
        return []
    from .degrees import parse_degrees

    code, sep, values = text.partition(":")
    if not sep or not values:
        raise ValueError(f"--sweep {text!r}: expected CODE:v1,v2,... e.g. ROT:5,10,20")
    out: list[tuple[str, float]] = []
    for v in values.split(","):
        for c, x in parse_degrees(f"{code}:{v}").items():  # ValueError naming the bad value
            if float(f"{x:g}") != x:  # folder names and --degree flags carry the value as :g
                raise ValueError(f"--sweep {code}:{v}: use at most 6 significant digits (it would run as {x:g})")
            if (c, x) not in out:
                out.append((c, x))
    return out


def plan(codes: list[str], baselines: list[str], sweep: list[tuple[str, float]]) -> list[Variant]:
    """The full preset, one leave-one-out per code, the baselines, the sweep points: in that order."""
    out = [Variant("all", "all", "augundo")]
    out += [Variant(f"-{c}", f"no-{c}", "augundo", disable=(c,)) for c in codes]
    out += [Variant(b, b, b) for b in baselines]
    out += [Variant(f"{c}={v:g}", f"deg-{c}-{v:g}", "augundo", degree=(c, v)) for c, v in sweep]
    return out


# ------------------------------------------------------------------------------------------ one run

@dataclass(frozen=True)
class Job:
    variant: Variant
    seed: int
    folder: Path

    @property
    def name(self) -> str:
        return self.folder.name


def train_argv(job: Job, data: str, preset: str, train_opts: list[str]) -> list[str]:
    return ["--data", data, "--out", str(job.folder), *job.variant.train_flags(), "--preset", preset,
            "--seed", str(job.seed), *train_opts]


def eval_argv(job: Job, data: str, eval_opts: list[str]) -> list[str]:
    return ["--data", data, "--checkpoint", str(job.folder), "--out", str(job.folder / "eval"), *eval_opts]


def is_done(folder: Path) -> bool:
    """The run has its evaluation (a damaged ``metrics.json``, left by a crash, does not count)."""
    try:
        read_json(folder / "eval" / "metrics.json")
    except (FileNotFoundError, ValueError):
        return False
    return True


_CHILDREN: set[subprocess.Popen] = set()  # the train/eval processes of the runs now running (--jobs > 1)
_CHILDREN_LOCK = threading.Lock()
_INTERRUPTED = threading.Event()  # Ctrl-C: the runs stopped by it are not recorded as failed


def stop_children() -> None:
    """Ctrl-C with --jobs > 1: stop the runs' processes (a run resumes from its last checkpoint)."""
    _INTERRUPTED.set()
    with _CHILDREN_LOCK:
        for child in _CHILDREN:
            child.terminate()


def run_job(job: Job, data: str, preset: str, train_opts: list[str], eval_opts: list[str],
            threads: int | None) -> dict:
    """Train (resuming a killed run) and evaluate one run; returns and writes its ``result.json``
    (not when Ctrl-C stopped it: the same command then goes on with it)."""
    job.folder.mkdir(parents=True, exist_ok=True)
    clear_unresumable(job.folder)
    targv = train_argv(job, data, preset, train_opts) + (["--resume"] if (job.folder / "last.pt").exists() else [])
    eargv = eval_argv(job, data, eval_opts)
    start, result = time.monotonic(), {"status": "ok", "error": None}
    try:
        if threads is None:
            _in_process(targv, eargv)
        else:
            _subprocess(job.folder, targv, eargv, threads)
    except Exception as e:  # a failing run is recorded; the others go on
        if _INTERRUPTED.is_set():
            return {"status": "interrupted", "error": None}
        result = {"status": "failed", "error": f"{type(e).__name__}: {e}".strip()}
        (job.folder / "error.txt").write_text(traceback.format_exc())
    result["seconds"] = round(time.monotonic() - start, 1)
    write_json(job.folder / "result.json", result)
    return result


def _in_process(targv: list[str], eargv: list[str]) -> None:
    from .distributed import DataParallel
    from .evaluate import build_parser as eval_parser
    from .evaluate import evaluate
    from .options import parse_train
    from .trainer import train

    try:
        opts = parse_train(targv + ["--no-progress"])  # the runner's bar and lines are the progress
        a = eval_parser().parse_args(eargv)
    except SystemExit as e:  # argparse's exit on a bad flag
        raise ValueError(f"train/eval rejected the options: {shlex.join(targv)} / {shlex.join(eargv)}") from e
    try:
        train(opts)
    finally:
        DataParallel.close()
    evaluate(a.data, a.checkpoint, a.out, a.sequences, a.vo_lengths, a.size, a.garg_crop, a.device, align=a.align,
             tta=a.tta, tta_aug=a.tta_aug)


def _subprocess(folder: Path, targv: list[str], eargv: list[str], threads: int) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    base = [sys.executable, "-m", "integrations.sc_depth"]
    for cmd, argv, log in (("train", targv + ["--no-progress"], "train.log"), ("eval", eargv, "eval.log")):
        with open(folder / log, "a") as f:
            with _CHILDREN_LOCK:
                if _INTERRUPTED.is_set():
                    raise RuntimeError("interrupted")
                child = subprocess.Popen([*base, cmd, *argv], stdout=f, stderr=subprocess.STDOUT, env=env)
                _CHILDREN.add(child)
            try:
                code = child.wait()
            finally:
                with _CHILDREN_LOCK:
                    _CHILDREN.discard(child)
        if code != 0:
            lines = (folder / log).read_text().strip().splitlines()
            raise RuntimeError(f"{cmd} exited with {code}: {lines[-1] if lines else ''}")


# ------------------------------------------------------------------------------------------ collect

def _number(value) -> float:
    """A metric as a float (None: NaN); TypeError for anything else, which :func:`read_run` names."""
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"a metric is {value!r}, not a number")
    return float(value)


def _mean_odometry(odometry: dict, key: str) -> float:
    vals = [_number(m[key]) for m in odometry.values() if isinstance(m, dict) and key in m]
    return float(np.mean(vals)) if vals else math.nan


def read_run(folder: Path, planned: bool = False) -> dict | None:
    """One results.csv row from a run folder (None for a folder that is not a run); ``planned``: a run
    of the plan, a pending row when its folder does not exist yet. A run file of the wrong structure
    (``"depth": [1, 2]``, a number that is a string) is a ValueError naming the folder."""
    m = _FOLDER.match(folder.name)
    if not m or not (folder.is_dir() or planned):
        return None
    try:
        return _row(folder, m)
    except (AttributeError, TypeError, KeyError, IndexError) as e:
        raise ValueError(f"{folder}: a run file there (eval/metrics.json, result.json or log.csv) does not hold "
                         f"what it should ({type(e).__name__}: {e})") from None


def _row(folder: Path, m: re.Match) -> dict:
    """:func:`read_run`'s row of a run folder whose name matched."""
    v = Variant.from_slug(m.group("slug"))
    row: dict = {"variant": v.label, "folder": folder.name, "aug": v.aug, "disabled": "+".join(v.disable),
                 "degree": f"{v.degree[0]}:{v.degree[1]:g}" if v.degree else "", "seed": int(m.group("seed")),
                 "steps": last_step(folder / "log.csv"), "trapped": trapped(folder / "log.csv")}
    result = read_json(folder / "result.json") if (folder / "result.json").is_file() else {}
    metrics_file = folder / "eval" / "metrics.json"
    metrics = read_json(metrics_file) if metrics_file.is_file() else None
    depth = (metrics or {}).get("depth", {})
    odometry = (metrics or {}).get("odometry", {})
    row.update({k: _number(depth.get(k, math.nan)) for k in DEPTH_KEYS})
    row.update({k: _mean_odometry(odometry, k) for k in ODOMETRY_KEYS})
    # no metrics.json: failed if the run says so, else pending (a result.json "ok" whose metrics were deleted reruns)
    row["status"] = "ok" if metrics is not None else ("failed" if result.get("status") == "failed" else "pending")
    row["seconds"] = result.get("seconds", "")
    row["error"] = result.get("error") or ""
    return row


FIELDS = ["variant", "folder", "aug", "disabled", "degree", "seed", "steps", *DEPTH_KEYS, *ODOMETRY_KEYS,
          "trapped", "status", "seconds", "error"]


def summarise(rows: list[dict]) -> list[dict]:
    """Per variant (first-seen order): n and mean/std over the seeds of every metric (ok runs only)."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["variant"], []).append(r)
    out = []
    for label, rs in groups.items():
        ok = [r for r in rs if r["status"] == "ok"]
        s = {"variant": label, "aug": rs[0]["aug"], "disabled": rs[0]["disabled"], "degree": rs[0]["degree"],
             "n": len(ok), "runs": len(rs), "steps": sorted({r["steps"] for r in ok if r["steps"] is not None}),
             "trapped": trapped_count([r["trapped"] for r in ok])}
        for k in (*DEPTH_KEYS, *ODOMETRY_KEYS):
            vals = np.array([r[k] for r in ok], dtype=float)
            vals = vals[np.isfinite(vals)]
            s[k] = float(vals.mean()) if vals.size else math.nan
            s[k + "_std"] = float(vals.std(ddof=1)) if vals.size > 1 else math.nan
        out.append(s)
    return out


TABLE_METRICS = (("abs_rel", False), ("rmse", False), ("a1", True), ("t_rel", False))


def table_markdown(summary: list[dict], codes: list[str]) -> str:
    """Table 2's shape: a column per code (x where on), then mean +- std over seeds; best in bold."""
    best = {}
    for k, higher in TABLE_METRICS:
        vals = [s[k] for s in summary if math.isfinite(s[k])]
        best[k] = (max(vals) if higher else min(vals)) if vals else None
    head = ["variant", *codes, *(k for k, _ in TABLE_METRICS), "seeds", "trapped"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join([":--"] + [":-:"] * (len(head) - 1)) + "|"]
    for s in summary:
        on = _codes_on(s, codes)
        cells = [s["variant"], *("x" if c in on else "" for c in codes)]
        for k, _ in TABLE_METRICS:
            if not math.isfinite(s[k]):
                cells.append("-")
                continue
            text = f"{s[k]:.4f}" + (f" ± {s[k + '_std']:.4f}" if math.isfinite(s[k + "_std"]) else "")
            cells.append(f"**{text}**" if s[k] == best[k] else text)
        cells += [f"{s['n']}/{s['runs']}", s["trapped"]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _codes_on(s: dict, codes: list[str]) -> set[str]:
    if s["aug"] in ("augundo", "naive"):
        return set(codes) - set(filter(None, s["disabled"].split("+")))
    if s["aug"] == "standard":
        return {"FLP"} & set(codes)  # SC-Depth's own flip (and scale-crop, no code)
    return set()


def plot_ablation(path: Path, summary: list[dict]) -> Path:
    """Bar chart of abs_rel per variant with the spread over seeds as error bars."""
    from matplotlib.figure import Figure

    rows = [s for s in summary if not s["degree"] and math.isfinite(s["abs_rel"])]
    fig = Figure(figsize=(max(4.0, 0.6 * len(rows) + 1.5), 3.2), dpi=120)
    ax = fig.add_subplot()
    x = np.arange(len(rows))
    err = [s["abs_rel_std"] if math.isfinite(s["abs_rel_std"]) else 0.0 for s in rows]
    colours = ["tab:blue" if s["aug"] == "augundo" else "tab:gray" for s in rows]
    ax.bar(x, [s["abs_rel"] for s in rows], yerr=err, capsize=3, color=colours)
    ax.set_xticks(x, [s["variant"] for s in rows], rotation=45, ha="right")
    ax.set_ylabel("abs_rel, mean ± std over seeds", fontsize=9)
    ax.set_title("abs_rel per variant\n(all = augundo, the whole preset)", fontsize=10)  # fits a 3-bar figure
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_sweep(path: Path, summary: list[dict]) -> Path:
    """abs_rel against the degree of each swept code (Fig. 2's shape), error bars over seeds."""
    from matplotlib.figure import Figure

    by_code: dict[str, list[dict]] = {}
    for s in summary:
        if s["degree"]:
            by_code.setdefault(s["degree"].split(":")[0], []).append(s)
    fig = Figure(figsize=(4.5, 3.2), dpi=120)
    ax = fig.add_subplot()
    for code, ss in by_code.items():
        ss = sorted(ss, key=lambda s: float(s["degree"].split(":")[1]))
        ax.errorbar([float(s["degree"].split(":")[1]) for s in ss], [s["abs_rel"] for s in ss],
                    yerr=[s["abs_rel_std"] if math.isfinite(s["abs_rel_std"]) else 0.0 for s in ss],
                    marker="o", capsize=3, label=code)
    for s in summary:
        if s["variant"] == "none" and math.isfinite(s["abs_rel"]):
            ax.axhline(s["abs_rel"], color="gray", ls="--", label="none")
    ax.set_xlabel("degree")
    ax.set_ylabel("abs_rel (mean ± std over seeds)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    return path


def collect(out: str | Path, codes: list[str] | None = None, folders: list[str] | None = None) -> list[dict]:
    """Rebuild ``results.csv``, ``table.md``, ``ablation.png`` (and ``sweep.png``) from ``OUT/runs/*``,
    or, with ``folders`` (the plan of an ablate command), from those runs alone: other runs in OUT,
    of another command's seeds, codes or steps, stay out of its table, and a planned run that has not
    started counts in the table's n/m."""
    out = Path(out)
    runs = out / "runs"
    if not runs.is_dir():
        raise FileNotFoundError(f"{runs}: no run folders (run an ablation into {out} first)")
    found = ((runs / name, True) for name in folders) if folders is not None else \
        ((f, False) for f in sorted(runs.iterdir()))
    rows = [r for r in (read_run(f, planned) for f, planned in found) if r is not None]
    if not rows:
        raise FileNotFoundError(f"{runs}: no run folders named <variant>-s<seed>")
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    if codes is None:
        codes = _codes_from_config(runs) or sorted({c for r in rows for c in r["disabled"].split("+") if c})
    rows.sort(key=lambda r: _row_order(r, codes))
    summary = summarise(rows)
    (out / "table.md").write_text(table_markdown(summary, codes))
    plot_ablation(out / "ablation.png", summary)
    if any(s["degree"] for s in summary):
        plot_sweep(out / "sweep.png", summary)
    return rows


def _row_order(row: dict, codes: list[str]) -> tuple:
    """The table's order (by the rows' variants, the same for a command's plan and for --collect): the full preset, leave-one-out in the
    preset's code order, the baselines in ``BASELINES`` order (standard, none, naive), then the sweep by code and
    numeric degree, and any other label last; seeds in order within each."""
    v = row["variant"]
    if v == "all":
        key: tuple = (0,)
    elif v.startswith("-"):
        key = (1, codes.index(v[1:]) if v[1:] in codes else len(codes), v)
    elif v in BASELINES:
        key = (2, BASELINES.index(v))
    else:
        code, _, value = v.partition("=")
        try:
            key = (5, code, float(value))
        except ValueError:
            key = (6, v)
    return (*key, row["seed"])


def _codes_from_config(runs: Path) -> list[str]:
    """The preset's codes, read from the first augundo run's config.json."""
    for cfg in sorted(runs.glob("*/config.json")):
        data = read_json(cfg)
        if data.get("aug") in ("augundo", "naive") and data.get("preset"):
            try:
                return preset_codes(data["preset"])
            except (TypeError, ValueError, KeyError, AttributeError) as e:
                raise ValueError(f"{cfg}: its preset {data['preset']!r} is not one of augundo's ({e})") from None
    return []


# ------------------------------------------------------------------------------------------ the command

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m integrations.sc_depth ablate", allow_abbrev=False,
        description="Leave-one-out ablation over augmentation codes (AugUndo supplement Table 2) and degree sweeps "
                    "(Fig. 2) on the SC-Depth trainer. Any other flag is a train option (--steps, --size, ...).")
    p.add_argument("--data", help="SC-Depth-prepared folder (default: none; required unless --collect)")
    p.add_argument("--out", help="ablation folder: runs/, results.csv, table.md, ablation.png (default: none; required unless "
                   "--collect)")
    p.add_argument("--preset", default="kitti-mono", help="augundo preset (default: kitti-mono)")
    p.add_argument("--codes", default="all", help="codes to leave out one at a time: all (the preset's), none, or "
                   "FLP,ROT,... (default: all)")
    p.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 for every variant (default: 3)")
    p.add_argument("--baselines", default="", help=f"comma list of {', '.join(BASELINES)} (default: none)")
    p.add_argument("--sweep", default=None, metavar="CODE:v1,v2", help="degree sweep of one code, e.g. ROT:5,10,20 "
                   "(default: none)")
    p.add_argument("--jobs", type=int, default=1, help="trainings at once, as subprocesses splitting the CPU threads "
                   "(default: 1, in this process)")
    p.add_argument("--threads", type=int, default=None, help="CPU threads in all (default: os.cpu_count())")
    p.add_argument("--dry-run", action="store_true", help="print one train+eval command line per run "
                   "instead (default: off)")
    p.add_argument("--python", default="python", help="interpreter in the --dry-run lines (default: python)")
    p.add_argument("--collect", metavar="OUT", default=None, help="only rebuild results.csv, table.md and the pictures "
                   "from OUT's finished run folders (default: off: plan and run)")
    p.add_argument("--vo-lengths", type=length_list_text, default="10,20,40,60,80", help="eval: odometry segment lengths in metres "
                   "(default: 10,20,40,60,80, for the synthetic world's short sequences)")
    p.add_argument("--eval-sequences", default=None, help="eval: sequences (default: the data's test.txt)")
    p.add_argument("--align", default="scale", choices=("scale", "7dof"), help="eval: trajectory alignment (default: scale)")
    return p


def _check_train_opts(rest: list[str], data: str):
    """The pass-through train flags as the runs will get them; the runner's own (and ``--config``,
    which could set them) are refused, abbreviations too; the rest must be valid train options
    (ranges and files checked here, before any run starts; each run checks them again as it parses)."""
    from .options import check_options, train_options

    for flag in rest:
        name = flag.split("=")[0]
        if name in OWN_FLAGS or name == "--config":
            what = "could set the runner's own options" if name == "--config" else "set by the runner for each run"
            raise ValueError(f"{name}: {what}; not a pass-through train option")
    try:  # "--see 3" must not become --seed 3 for every run
        opts = train_options(["--data", data, "--out", "x", *rest], allow_abbrev=False)
    except ValueError as e:
        raise ValueError(f"unknown or bad train option(s): {e} (write flags in full; see train --help)") from None
    problems = check_options(opts)
    if problems:
        raise ValueError("pass-through train options: " + "; ".join(problems))
    return opts


def dry_run_line(job: Job, args: argparse.Namespace, rest: list[str], eval_opts: list[str]) -> str:
    """One shell line per run that can be run again after it was killed or preempted: it skips a run
    whose evaluation exists (a ``metrics.json`` that holds a JSON object, as :func:`is_done`; one cut
    short while being written is evaluated again), resumes one that has last.pt, and starts one
    afresh otherwise (removing the checkpoints left without last.pt, as the runner's
    ``clear_unresumable`` does)."""
    py = [args.python, "-m", "integrations.sc_depth"]
    f = shlex.quote(str(job.folder))
    train = shlex.join([*py, "train", *train_argv(job, args.data, args.preset, rest)])
    evaluate = shlex.join([*py, "eval", *eval_argv(job, args.data, eval_opts)])
    done = shlex.join([args.python, "-c", _DONE_CHECK, f"{job.folder}/eval/metrics.json"])
    return (f"{done} 2>/dev/null || {{ if [ -f {f}/last.pt ]; then {train} --resume; "
            f"else rm -f {f}/*.pt; {train}; fi && {evaluate}; }}")


# the dry-run lines' test for a finished evaluation: exit status 0 only for a JSON object
_DONE_CHECK = "import json, sys; sys.exit(not isinstance(json.load(open(sys.argv[1], 'rb')), dict))"


def main(argv: list[str]) -> int:
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if args.collect:
        try:
            collect(args.collect)
        except USER_ERRORS as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        print(f"wrote {Path(args.collect) / 'results.csv'}, table.md, ablation.png")
        return 0
    if not args.data or not args.out:
        parser.error("--data and --out are required (or --collect OUT)")
    try:
        codes = parse_codes(args.codes, args.preset)
        baselines = list(dict.fromkeys(b.strip() for b in args.baselines.split(",") if b.strip()))
        bad = [b for b in baselines if b not in BASELINES]
        if bad:
            raise ValueError(f"--baselines: unknown {', '.join(bad)}; choose from {', '.join(BASELINES)}")
        if args.seeds < 1 or args.jobs < 1:
            raise ValueError("--seeds and --jobs must be >= 1")
        if args.threads is not None and args.threads < 1:
            raise ValueError(f"--threads must be >= 1 (or left out: os.cpu_count()), got {args.threads}")
        sweep = parse_sweep(args.sweep)
        check_out(args.out)
        train = _check_train_opts(rest, args.data)
        # each run would fail on a wrong --data or sequence name, one by one, after its training
        check_world(args.data, [*(train.train_sequences or []), *csv_arg(args.eval_sequences or "")])
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        parser.error(str(e))
    eval_opts = ["--vo-lengths", args.vo_lengths, "--align", args.align, "--device", train.device]  # eval where they train
    if args.eval_sequences:
        eval_opts += ["--sequences", args.eval_sequences]
    runs = Path(args.out) / "runs"
    jobs = [Job(v, s, runs / f"{v.slug}-s{s}") for s in range(args.seeds) for v in plan(codes, baselines, sweep)]
    if args.dry_run:
        for j in jobs:
            print(dry_run_line(j, args, rest, eval_opts))
        return 0
    try:
        return _run_all(jobs, args, rest, eval_opts, preset_codes(args.preset), train.size, train.steps)
    except USER_ERRORS as e:  # a damaged file of an earlier run, named
        print(f"error: {e}", file=sys.stderr)
        return 1


def planned_differences(job: Job, data: str, preset: str, train_opts: list[str]) -> dict:
    """The options in which a finished run's config.json differs from what this command would train
    ({} when it has no config.json). Such a run would be skipped, so the table would mix settings."""
    from .options import read_config, resumable_options, train_options
    from .runfiles import same_option

    config = job.folder / "config.json"
    if not config.is_file():
        return {}
    have = read_config(config)  # a finished run's damaged config: a ValueError naming it
    # config.json is written when a run starts and kept by --resume: the steps it ran are its log's
    have["steps"] = last_step(job.folder / "log.csv")
    want = train_options(train_argv(job, data, preset, train_opts)).__dict__
    # where the run lives, and the options a --resume may change that do not change what it computes
    ignore = {"out"} | (resumable_options() - {"steps", "val_every", "val_frames", "device"})
    return {k: (have.get(k), v) for k, v in want.items() if k not in ignore and k in have and not same_option(k, have[k], v)}


def eval_protocol(args: argparse.Namespace, size: tuple[int, int]) -> dict:
    """What this command's evals would record in ``metrics.json``'s ``protocol`` (they run without
    --garg-crop and --size, so at the training ``size``)."""
    from ..args import csv_arg, length_list_arg
    from .evaluate import eval_protocol as protocol

    return {**protocol(args.data, csv_arg(args.eval_sequences) if args.eval_sequences else None,
                       length_list_arg(args.vo_lengths), args.align, garg_crop=False),
            "size": [int(n) for n in size]}


def evaluated_differences(job: Job, want: dict) -> dict:
    """The eval options (``--align``, ``--vo-lengths``, ``--eval-sequences``, the size, and no
    ``--garg-crop``; ``want``: :func:`eval_protocol`) in which a finished run's ``metrics.json``
    differs (those it does not record are not compared: an older eval), and a test-time
    augmentation, which the runner's evals do not use."""
    metrics = read_json(job.folder / "eval" / "metrics.json")
    protocol = metrics.get("protocol") or {}
    differ = {k: (protocol[k], v) for k, v in want.items() if k in protocol and protocol[k] != v}
    if metrics.get("tta"):
        differ["tta"] = (metrics["tta"], None)
    return differ


def _run_all(jobs: list[Job], args: argparse.Namespace, rest: list[str], eval_opts: list[str], codes: list[str],
             size: tuple[int, int], steps: int) -> int:
    """Train and evaluate the jobs not done (``size``, ``steps``: the training size and steps the
    pass-through options set)."""
    from tqdm import tqdm

    done = [j for j in jobs if is_done(j.folder)]
    protocol = eval_protocol(args, size) if done else {}
    stale = [(j, d) for j in done if (d := planned_differences(j, args.data, args.preset, rest)
                                      | evaluated_differences(j, protocol))]
    # a run not yet evaluated that trained past --steps would be evaluated as it is (a resume trains no step)
    stale += [(j, {"steps": (n, steps)}) for j in jobs
              if j not in done and (n := last_step(j.folder / "log.csv") or 0) > steps]
    if stale:
        lines = [f"  {j.folder}: " + ", ".join(f"{k} {a!r} (now {b!r})" for k, (a, b) in d.items()) for j, d in stale[:10]]
        print(f"error: {len(stale)} run(s) in {args.out} were trained or evaluated with other options and "
              "would be reused as they are:\n" + "\n".join(lines) + "\nchoose another --out (or delete those runs)",
              file=sys.stderr)
        return 2
    if args.jobs == 1 and args.threads:  # the runs train in this process: --threads is its thread count
        import torch

        torch.set_num_threads(args.threads)
    todo = [j for j in jobs if j not in done]
    _INTERRUPTED.clear()  # an earlier call's Ctrl-C (the same process: the Python API, tests)
    threads = args.threads or os.cpu_count() or 1  # --threads is None or >= 1 (checked)
    per_job = None if args.jobs == 1 else max(1, threads // args.jobs)
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="ablate", unit="run", dynamic_ncols=True)
    if len(todo) < len(jobs):
        bar.write(f"{len(jobs) - len(todo)} of {len(jobs)} runs already done: skipped")
    failed = []

    def report(j: Job, res: dict) -> None:
        bar.update(1)
        if res["status"] == "ok":
            row = read_run(j.folder)
            bar.write(f"{j.name}: abs_rel {row['abs_rel']:.4f} rmse {row['rmse']:.3f} a1 {row['a1']:.3f} "
                      f"t_rel {row['t_rel']:.2f} ({res['seconds']:.0f} s)")
        else:
            failed.append(j.name)
            bar.write(f"{j.name}: FAILED: {res['error']}")

    try:
        if args.jobs == 1:  # in this thread, so that Ctrl-C stops the run at once
            for j in todo:
                report(j, run_job(j, args.data, args.preset, rest, eval_opts, None))
        else:
            pool = ThreadPoolExecutor(max_workers=args.jobs)
            try:
                futures = {pool.submit(run_job, j, args.data, args.preset, rest, eval_opts, per_job): j for j in todo}
                for fut in as_completed(futures):
                    report(futures[fut], fut.result())
            finally:  # on Ctrl-C: no queued run starts, and the running ones are stopped
                pool.shutdown(wait=False, cancel_futures=True)
    except KeyboardInterrupt:
        stop_children()
        bar.close()
        print(f"interrupted: {sum(is_done(j.folder) for j in jobs)} of {len(jobs)} runs done; the same command "
              "goes on from there (a run resumes from its last checkpoint)", file=sys.stderr)
        return 130
    bar.close()
    collect(args.out, codes, folders=[j.folder.name for j in jobs])
    print(f"wrote {Path(args.out) / 'results.csv'}, table.md, ablation.png")
    if failed:
        print(f"{len(failed)} of {len(jobs)} runs failed: {', '.join(failed)} (see each run's result.json/error.txt; "
              "rerun the same command to retry them)", file=sys.stderr)
        return 1
    return 0

"""The main job (`make demo`): SC-Depth on ONE short sequence, standard augmentation vs AugUndo.

    python examples/demo.py [--minutes 11 | --steps N] [--size 64x224] [--out runs/demo] [--data data/demo-world]

1. renders the embedded synthetic driving world (3 sequences: train / val / test, different layouts);
2. trains SC-Depth v1 twice on the first 60 frames of the training sequence, same seed, same steps:
   ``--aug standard`` (SC-Depth's flip + scale-crop) and ``--aug augundo`` (kitti-mono preset, undone);
3. evaluates both on the held-out test sequence (depth metrics, visual odometry);
4. prints a table and writes ``runs/demo/summary.md`` with the pictures next to it.

How many steps: as many as ``--minutes`` of training (both modes together; 11 by default, so that
the whole demo stays within 15 minutes on 2 CPU cores) allow on this machine. A few timed steps of
the first mode's trainer measure the step time first; both modes then train the same number of
steps (a multiple of 10, between 50 and 5000), written in the summary. ``--steps N`` fixes it instead.
A few hundred CPU steps at 64x224 show the pipeline working end to end and the first trend; they are
not a converged model (the thesis trains for hours on a GPU).
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from integrations import memory  # noqa: E402
from integrations.sc_depth.cli import user_errors_as_one_line  # noqa: E402
from integrations.sc_depth.evaluate import evaluate  # noqa: E402
from integrations.sc_depth.options import TrainOptions, parse_size  # noqa: E402
from integrations.sc_depth.trainer import Trainer, train  # noqa: E402
from integrations.world import render_world  # noqa: E402
from integrations.world.layout import read_sequence  # noqa: E402

MODES = ("standard", "augundo")
VO_LENGTHS = (10, 20, 30, 40, 50)
STEP_RANGE = (50, 5000)  # the fewest and the most steps --minutes may choose
MARGIN = 1.1  # validation, checkpoints and noise on top of the timed steps


def steps_for_budget(seconds_per_step: float, minutes: float, modes: int = len(MODES)) -> int:
    """Steps per mode that fit ``minutes`` of training for ``modes`` runs: a multiple of 10 in STEP_RANGE."""
    steps = int(minutes * 60 / (modes * seconds_per_step * MARGIN) + 1e-6) // 10 * 10  # 1e-6: float rounding
    return max(STEP_RANGE[0], min(STEP_RANGE[1], steps))


def time_a_step(opts: TrainOptions, timed: int = 3) -> float:
    """Median seconds of ``timed`` training steps (after one warm-up) of a throwaway trainer."""
    with tempfile.TemporaryDirectory() as tmp:
        t = Trainer(replace(opts, out=str(Path(tmp) / "calibration"), val_every=0, progress=False))
        batches = t.batches()
        t.train_step(next(batches))
        seconds = []
        for _ in range(timed):
            start = time.perf_counter()
            t.train_step(next(batches))
            seconds.append(time.perf_counter() - start)
    return statistics.median(seconds)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=None, help="steps per mode (default: as --minutes allow)")
    p.add_argument("--minutes", type=float, default=11.0, help="training time of both modes together, when "
                   "--steps is not given")
    p.add_argument("--size", type=parse_size, default=(64, 224))
    p.add_argument("--frames", type=int, default=80, help="frames per rendered sequence")
    p.add_argument("--max-frames", type=int, default=60, help="frames of the training sequence used")
    p.add_argument("--out", default=str(ROOT / "runs" / "demo"))
    p.add_argument("--data", default=str(ROOT / "data" / "demo-world"))
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    return user_errors_as_one_line(lambda: run(args))  # a world too small for a batch, a damaged file: one line


def run(args: argparse.Namespace) -> None:
    """Render (or reuse) the world, time a step, train both modes, evaluate, write the summary."""
    out, data = Path(args.out), Path(args.data)
    t0 = time.time()

    if not (data / "world.json").exists():
        print(f"[1/3] rendering the synthetic world into {data}")
        shutil.rmtree(data, ignore_errors=True)
        render_world(data, sequences=3, frames=args.frames, size=(128, 416), seed=args.seed)
    else:
        print(f"[1/3] using the world already rendered in {data}")
    train_seq = (data / "train.txt").read_text().split()[0]
    args.frames_used = min(args.max_frames, len(read_sequence(data / train_seq).frames))  # for the messages

    base = TrainOptions(data=str(data), preset="kitti-mono", batch_size=4, size=args.size, seed=args.seed,
                        train_sequences=[train_seq], max_frames=args.max_frames, min_valid=1000)
    memory.use_malloc(base.malloc)  # before the calibration, as train() does: no page faults every step
    args.seconds_per_step = None  # measured when --steps is not given
    if args.steps is None:
        args.seconds_per_step = time_a_step(replace(base, aug=MODES[0]))
        args.steps = steps_for_budget(args.seconds_per_step, args.minutes)
        if over_budget(args):  # even the fewest steps do not fit: a slow or busy machine
            print(f"[2/3] {args.seconds_per_step:.2f} s a step here: even the fewest, {args.steps} steps per mode, "
                  f"take about {minutes_needed(args):.0f} minutes, more than --minutes {args.minutes:g} "
                  "(a slow or busy machine)")
        else:
            print(f"[2/3] {args.seconds_per_step:.2f} s a step here: {args.steps} steps per mode fit --minutes "
                  f"{args.minutes:g}")
    results = {}
    for mode in MODES:
        run = out / mode
        shutil.rmtree(run, ignore_errors=True)
        print(f"[2/3] training --aug {mode} on {train_seq} ({args.frames_used} frames), {args.steps} steps")
        train(replace(base, out=str(run), aug=mode, steps=args.steps, checkpoint_every=max(args.steps // 2, 1),
                      val_every=max(args.steps // 3, 1)))
        print(f"[3/3] evaluating {mode} on the test sequence")
        results[mode] = evaluate(data, run, run / "eval", vo_lengths=VO_LENGTHS)

    summary = write_summary(out, results, args, train_seq, time.time() - t0)
    print("\n" + summary)


def minutes_needed(args) -> float:
    """Minutes of training the chosen steps take at the calibrated step time (both modes, with MARGIN)."""
    return len(MODES) * args.steps * args.seconds_per_step * MARGIN / 60


def over_budget(args) -> bool:
    """The budget chose the fewest steps and even they take more than ``--minutes``."""
    return args.steps == STEP_RANGE[0] and minutes_needed(args) > args.minutes


def _steps_note(args) -> str:
    """How the steps were chosen, for the summary ("" when --steps fixed them)."""
    if args.seconds_per_step is None:
        return ""
    if over_budget(args):
        return (f" The fewest steps the demo runs: at {args.seconds_per_step:.2f} s a step measured here (a slow or "
                f"busy machine) even they take more than {args.minutes:g} minutes of training.")
    return f" Steps chosen to fit {args.minutes:g} minutes of training ({args.seconds_per_step:.2f} s a step measured here)."


def _odometry_cell(result: dict, key: str) -> str:
    """Mean of ``key`` over the sequences with odometry metrics; "n/a" where every entry is an error."""
    values = [o[key] for o in result["odometry"].values() if "error" not in o]
    return f"{sum(values) / len(values):.2f}" if values else "n/a"


def write_summary(out: Path, results: dict, args, train_seq: str, seconds: float) -> str:
    steps_text = f"{args.steps:,} training steps are" if args.steps < 1000 else f"Even {args.steps:,} training steps are"
    lines = [
        "# Demo: SC-Depth on one short sequence, standard augmentation vs AugUndo", "",
        f"Synthetic world, trained on `{train_seq}` (first {args.frames_used} frames), {args.steps} steps, batch 4, "
        f"{args.size[0]}x{args.size[1]}, seed {args.seed}; evaluated on the held-out test sequence. "
        f"Whole demo: {seconds / 60:.1f} min."
        + _steps_note(args), "",
        "| mode | abs_rel | a1 | t_rel (%) | r_rel (deg/100m) |", "|---|---|---|---|---|",
    ]
    for mode, r in results.items():
        d = r["depth"]  # empty when the test sequence has no depth maps
        depth = [f"{d[k]:.4f}" if k in d else "n/a" for k in ("abs_rel", "a1")]
        lines.append(f"| {mode} | {depth[0]} | {depth[1]} | {_odometry_cell(r, 't_rel')} | "
                     f"{_odometry_cell(r, 'r_rel')} |")
    lines += [
        "", f"VO segment lengths {', '.join(map(str, VO_LENGTHS))} m (the sequences are too short for KITTI's 100-800 m).",
        "", "What this shows: the whole pipeline (render, train with augment + undo, evaluate) on a CPU in minutes. "
        f"{steps_text} far from convergence, and one seed on one test sequence is not a significant "
        "comparison; see the README for what a full run takes.", "",
    ]
    for mode, r in results.items():
        lines += [f"## {mode}", ""]
        for seq, odo in r["odometry"].items():
            lines += [f"![depth {mode} {seq}]({mode}/eval/depth_{seq}.png)", ""]
            if "error" in odo:  # no trajectory picture: the sequence has no segment of the VO lengths
                lines += [f"{seq}: no odometry metrics ({odo['error']})", ""]
            else:
                lines += [f"![trajectory {mode} {seq}]({mode}/eval/trajectory_{seq}.png)", ""]
    text = "\n".join(lines)
    (out / "summary.md").write_text(text)
    (out / "summary.json").write_text(json.dumps(results, indent=2, sort_keys=True))
    return text


if __name__ == "__main__":
    sys.exit(main())

"""The default training step of two source trees, in separate processes: issue 8's before / after.

    git worktree add /tmp/before 862f4ee      # the tree when the throughput target was set
    python benchmarks/step_before_after.py --before /tmp/before --data data/world64 --size 64x224

Each tree trains ``--short`` and ``--long`` steps from scratch (augundo mode, batch 4, every other
option at that tree's default, no validation, no checkpoint), and its s/step is
(T(long) - T(short)) / (long - short), which leaves out the start-up (imports, reading the frames,
building the networks). The trees alternate, their order swapped every round; medians over rounds.
Each tree's own code runs (``python -m integrations.sc_depth`` from its folder). The data folder is
rendered by this tree; an old tree must be able to read it (862f4ee can).
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def seconds(tree: Path, data: str, size: str, steps: int, threads: int) -> float:
    """Wall time of one ``train`` process of ``steps`` steps in ``tree``."""
    out = Path(tempfile.mkdtemp(prefix="step_before_after_"))
    try:
        cmd = [sys.executable, "-m", "integrations.sc_depth", "train", "--data", str(Path(data).resolve()),
               "--out", str(out / "run"), "--aug", "augundo", "--steps", str(steps), "--batch-size", "4", "--size", size,
               "--val-every", "0", "--checkpoint-every", "100000", "--no-progress", "--seed", "0"]
        env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=tree, env=env, check=True, capture_output=True)
        return time.perf_counter() - t0
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", required=True, help="the other source tree (a git worktree of an older commit)")
    p.add_argument("--after", default=str(ROOT), help="this tree (default: the one this script is in)")
    p.add_argument("--data", default="data/world64")
    p.add_argument("--size", default="64x224")
    p.add_argument("--short", type=int, default=2)
    p.add_argument("--long", type=int, default=14)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    if a.long <= a.short:
        p.error("--long must be more than --short")
    trees = {"before": Path(a.before), "after": Path(a.after)}
    res: dict[str, list[float]] = {k: [] for k in trees}
    for r in range(a.rounds):
        for name in (list(trees) if r % 2 == 0 else list(trees)[::-1]):
            short = seconds(trees[name], a.data, a.size, a.short, a.threads)
            long_ = seconds(trees[name], a.data, a.size, a.long, a.threads)
            res[name].append((long_ - short) / (a.long - a.short))
            print(f"round {r} {name} ({trees[name]}): {short:.1f} s ({a.short} steps), {long_:.1f} s ({a.long}), "
                  f"{res[name][-1]:.3f} s/step", flush=True)
    for name, v in res.items():
        print(f"{name}: median {statistics.median(v):.3f} s/step over {len(v)} rounds: {[round(x, 3) for x in v]}")
    before, after = (statistics.median(v) for v in res.values())
    print(f"before / after = {before / after:.2f}x ({a.size}, batch 4, {a.threads} threads, augundo)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

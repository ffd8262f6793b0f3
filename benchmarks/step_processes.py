"""The SC-Depth step before and after this project's CPU throughput changes, each in a fresh process.

    python benchmarks/step_processes.py [--size 64x224] [--rounds 2] [--steps 6] [--threads 2]

Some settings cannot be undone inside a process (glibc's malloc settings, ``train --malloc``), so
``train_step.py --variants`` times its memory-kept row after the others. This script instead starts
one process per (setting, round), alternating the settings round by round, and prints each
process's median seconds per step (after two warm-up steps) and its minor page faults per step:

- ``before``: the C library's default malloc and oneDNN's backward for every block convolution
  (``BlockConv3x3.small_map_pixels = 0``), the step as it was before both changes;
- ``malloc keep``: freed memory kept (``train --malloc keep``), oneDNN's backward;
- ``after``: freed memory kept and the matrix-product backward on small maps (today's defaults).

augundo mode, batch 4, random frames, the trainer's real ``train_step``. Ratios: before / setting.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = {"before": ("default", 0), "malloc keep": ("keep", 0), "after": ("keep", None)}


def one_process(size: tuple[int, int], steps: int, malloc: str, small: int | None, threads: int) -> dict:
    """In this process: ``steps`` timed training steps with these settings; median s/step, faults/step."""
    import torch

    sys.path.insert(0, str(ROOT))
    from integrations import memory
    from integrations.sc_depth.model.resnet import BlockConv3x3
    from integrations.sc_depth.options import TrainOptions
    from integrations.sc_depth.trainer import Trainer

    memory.use_malloc(malloc)
    torch.set_num_threads(threads)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from train_step import RandomTriplets

    data = RandomTriplets(4, size)
    batch = torch.utils.data.default_collate([data[i] for i in range(4)])
    t = Trainer(TrainOptions(aug="augundo", size=size, batch_size=4, val_every=0, progress=False), train_set=data)
    if small is not None:
        for net in t.nets:
            for m in net.modules():
                if isinstance(m, BlockConv3x3):
                    m.small_map_pixels = small
    for _ in range(2):
        t.train_step(batch)
    times, f0 = [], memory.page_faults()
    for _ in range(steps):
        start = time.perf_counter()
        t.train_step(batch)
        times.append(time.perf_counter() - start)
    return {"s": statistics.median(times), "faults": (memory.page_faults() - f0) / steps}


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from integrations.args import default_threads, size_arg

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=size_arg, default=(64, 224))
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--steps", type=int, default=6)
    p.add_argument("--threads", type=int, default=default_threads())
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)  # one process's setting (internal)
    a = p.parse_args(argv)
    if a.child is not None:
        malloc, small = SETTINGS[a.child]
        print(json.dumps(one_process(a.size, a.steps, malloc, small, a.threads)))
        return 0
    h, w = a.size
    results: dict[str, list[dict]] = {k: [] for k in SETTINGS}
    for r in range(a.rounds):
        order = list(SETTINGS) if r % 2 == 0 else list(SETTINGS)[::-1]
        for name in order:
            out = subprocess.run([sys.executable, __file__, "--child", name, "--size", f"{h}x{w}", "--steps", str(a.steps),
                                  "--threads", str(a.threads)], capture_output=True, text=True, check=True,
                                 env={**os.environ, "OMP_NUM_THREADS": str(a.threads)})
            results[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
    print(f"SC-Depth step, augundo, batch 4, {h}x{w}, {a.threads} threads, {a.rounds} rounds of fresh processes "
          f"({a.steps} timed steps each, medians)")
    print(f"{'setting':<14}{'s/step per round':>30}{'before / setting':>30}{'faults/step':>14}")
    for name, rows in results.items():
        ratios = [b["s"] / x["s"] for b, x in zip(results["before"], rows)]
        seconds = " / ".join(format(x["s"], ".3f") for x in rows)
        speedups = " / ".join(format(q, ".2f") + "x" for q in ratios)
        faults = statistics.mean(x["faults"] for x in rows)
        print(f"{name:<14}{seconds:>30}{speedups:>30}{faults:>14.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

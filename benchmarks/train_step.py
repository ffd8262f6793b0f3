"""Seconds per SC-Depth training step for each augmentation mode, and augundo's share of it.

    python benchmarks/train_step.py [--size 128x416] [--batch-size 4] [--repeats 5] [--threads 2]

Each mode gets its own Trainer (same seed, same initial weights) and the same batch of random
frames; modes are interleaved repeat by repeat, in a rotating order, so machine noise hits all of
them alike, and medians are reported. A step is the trainer's real ``train_step``: views, depth of 3 frames,
undo (augundo), 4 pose passes, Eq. 3.8, backward, Adam. The augundo share times, on the same
batch, what augundo adds to a step: augmenting the 3B depth-net inputs and undoing the 3B
depth maps.
"""
from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from integrations.sc_depth.modes import Snippet, make_views  # noqa: E402
from integrations.sc_depth.options import TrainOptions, parse_size  # noqa: E402
from integrations.sc_depth.trainer import Trainer  # noqa: E402

MODES = ("none", "standard", "naive", "augundo")


class RandomTriplets(torch.utils.data.Dataset):
    def __init__(self, n: int, size: tuple[int, int]) -> None:
        g = torch.Generator().manual_seed(0)
        h, w = size
        self.items = [{
            "image": torch.rand(3, h, w, generator=g), "ref_images": torch.rand(2, 3, h, w, generator=g),
            "intrinsics": torch.tensor([[0.58 * w, 0, w / 2 - 0.5], [0, 1.92 * h, h / 2 - 0.5], [0, 0, 1.0]]),
        } for _ in range(n)]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict:
        return self.items[i]


def seconds(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=parse_size, default=(128, 416))
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    data = RandomTriplets(args.batch_size, args.size)
    batch = torch.utils.data.default_collate([data[i] for i in range(args.batch_size)])
    trainers = {m: Trainer(TrainOptions(aug=m, size=args.size, batch_size=args.batch_size, device=args.device,
                                        val_every=0, progress=False), train_set=data) for m in MODES}
    sync = torch.cuda.synchronize if args.device == "cuda" else (lambda: None)

    def step(m):
        trainers[m].train_step(batch)
        sync()

    def augundo_overhead():
        t = trainers["augundo"]
        views = make_views("augundo", Snippet.from_batch(batch, t.device), t.pipe, t.aug_generator)
        b = args.batch_size
        depths = [[torch.rand(b, 1, *args.size, device=t.device)] for _ in range(3)]
        views.undo(depths)
        sync()

    for m in MODES:  # warm-up
        step(m)
    times = {m: [] for m in MODES}
    overhead = []
    for r in range(args.repeats):
        for m in MODES[r % len(MODES):] + MODES[:r % len(MODES)]:  # rotate the order: no position bias
            times[m].append(seconds(lambda: step(m)))
        overhead.append(seconds(augundo_overhead))
    med = {m: statistics.median(v) for m, v in times.items()}
    ovh = statistics.median(overhead)
    h, w = args.size
    print(f"torch {torch.__version__}, {platform.processor() or platform.machine()}, {args.device}, "
          f"{args.threads} threads, batch {args.batch_size}, {h}x{w}, medians of {args.repeats}")
    print(f"{'mode':<10}{'s/step':>8}{'vs none':>9}")
    for m in MODES:
        print(f"{m:<10}{med[m]:>8.3f}{med[m] / med['none']:>9.3f}")
    print(f"augundo augment+undo: {ovh * 1e3:.1f} ms = {ovh / med['augundo']:.1%} of the augundo step")
    return 0


if __name__ == "__main__":
    sys.exit(main())

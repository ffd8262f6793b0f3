"""Seconds per SC-Depth training step for each augmentation mode, and augundo's share of it;
then, with ``--variants``, what each throughput option changes against today's step.

    python benchmarks/train_step.py [--size 128x416] [--batch-size 4] [--repeats 5] [--threads 2]
    python benchmarks/train_step.py --variants [--compile] [--size 64x224]

Variants (augundo mode, same batch, same initial weights, interleaved in a rotating order, medians):
``baseline`` (one depth call per frame, contiguous tensors), ``channels_last`` (networks and inputs),
``stacked`` (one depth call over the 3B frames, ``--stacked-depth``), ``channels_last+stacked``,
``Adam foreach (before)`` (the optimiser before the fused Adam became the default),
``1 thread`` (``torch.set_num_threads(1)`` for the baseline step; the switch to one thread and
back is inside its timer, and the next candidate may pay for the pool's start-up: a small cost
next to a second's step, spread over the candidates by the rotating order), and with ``--compile``,
``compiled`` (``torch.compile`` of both networks; compile time excluded). Validation: 32 frames
through the depth net under ``torch.no_grad`` against ``torch.inference_mode``. These rows run
with the C library's default malloc: ``baseline`` is the step as it was before ``train --malloc
keep`` (``integrations.memory``) became the trainer's default. Last, the baseline again with freed
memory kept (today's step): glibc's setting cannot be undone in a process, so that row is timed
after all the others, with the same repeats; both baseline rows print their page faults per step.
In the variants table "vs baseline" is baseline / variant (above 1: faster).

The modes table (without ``--variants``) runs with ``--malloc keep`` (the default, as
``train``'s) or ``--malloc default``, set before anything is timed; "vs none" is mode / none
(above 1: slower). Each mode gets its own Trainer (same seed, same initial weights) and the same
batch of random frames; modes are interleaved repeat by repeat, in a rotating order, so machine
noise hits all of them alike, and medians are reported. A step is the trainer's real
``train_step``: views, depth of 3 frames, undo (augundo), 4 pose passes, Eq. 3.8, backward, Adam.
The augundo share times, on the same batch, what augundo adds to a step: augmenting the depth-net
inputs and undoing their depth maps (the B targets by default; 3B frames with ``--augment-refs
yes``), each depth map at full resolution; the batch's snippet (on the device, the reference
frames split out), which every mode builds, is made outside the timer.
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
from integrations import memory  # noqa: E402
from integrations.args import default_threads, yes_no_arg  # noqa: E402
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


VARIANTS = {"baseline": {}, "channels_last": {"channels_last": True}, "stacked": {"stacked_depth": True},
            "channels_last+stacked": {"channels_last": True, "stacked_depth": True}}


def variants(args, data, batch) -> None:
    """Throughput options against today's step, in one process."""
    base = dict(aug="augundo", size=args.size, batch_size=args.batch_size, device=args.device, val_every=0,
                progress=False)
    trainers = {name: Trainer(TrainOptions(**base, **kw), train_set=data) for name, kw in VARIANTS.items()}
    before = Trainer(TrainOptions(**base), train_set=data)  # the optimiser as it was: Adam's default foreach path
    before.optimizer = torch.optim.Adam([p for n in before.nets for p in n.parameters()], lr=before.opts.lr,
                                        betas=(0.9, 0.999), foreach=True)
    trainers["Adam foreach (before)"] = before
    if args.compile:
        t = Trainer(TrainOptions(**base), train_set=data)
        t.depth_net, t.pose_net = torch.compile(t.depth_net), torch.compile(t.pose_net)
        t.nets = (t.depth_net, t.pose_net)
        trainers["compiled"] = t
    runs = {name: (lambda t=t: t.train_step(batch)) for name, t in trainers.items()}
    one = trainers["baseline"]

    def one_thread():
        torch.set_num_threads(1)
        try:
            one.train_step(batch)
        finally:
            torch.set_num_threads(args.threads)

    runs["1 thread"] = one_thread
    net = one.depth_net
    images = torch.rand(32, 3, *args.size).to(next(net.parameters()).device)

    def validate(context):
        net.eval()
        with context():
            for chunk in images.split(8):
                (1.0 / net(chunk)[0]).sum().item()
        net.train()

    runs["val no_grad (32 frames)"] = lambda: validate(torch.no_grad)
    runs["val inference_mode (32 frames)"] = lambda: validate(torch.inference_mode)
    names = list(runs)
    for name in names:  # warm-up (and, for compiled, the compilation)
        t0 = time.perf_counter()
        runs[name]()
        if name == "compiled":
            print(f"torch.compile: first step {time.perf_counter() - t0:.1f} s (compilation)")
    times = {n: [] for n in names}
    for r in range(args.repeats):
        for n in names[r % len(names):] + names[:r % len(names)]:
            times[n].append(seconds(runs[n]))
    med = {n: statistics.median(v) for n, v in times.items()}
    faults = {"baseline": page_faults(runs["baseline"], args.repeats)}
    kept = "baseline, memory kept (--malloc keep)"
    if memory.keep_freed_memory():  # cannot be undone, so after every other row: the same step, the same repeats
        runs["baseline"]()  # warm-up: the heap grows to the step's peak once
        med[kept] = statistics.median([seconds(runs["baseline"]) for _ in range(args.repeats)])
        faults[kept] = page_faults(runs["baseline"], args.repeats)
        names.insert(1, kept)
    h, w = args.size
    print(f"\nvariants: augundo, batch {args.batch_size}, {h}x{w}, {args.threads} threads, medians of {args.repeats}")
    print(f"{'variant':<40}{'s':>8}{'vs baseline':>13}{'page faults per step':>22}  (baseline / variant: above 1 is faster)")
    for n in names:
        ref = med["val no_grad (32 frames)"] if n.startswith("val") else med["baseline"]
        extra = f"{faults[n]:>22.0f}" if n in faults else ""
        print(f"{n:<40}{med[n]:>8.3f}{ref / med[n]:>12.2f}x{extra}")
    if kept not in med:
        print("(no 'memory kept' row: the C library is not glibc)")


def page_faults(fn, repeats: int) -> float:
    """Mean minor page faults per call of ``fn`` over a few calls."""
    counts = []
    for _ in range(max(1, min(repeats, 3))):
        f0 = memory.page_faults()
        fn()
        counts.append(memory.page_faults() - f0)
    return statistics.mean(counts)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=parse_size, default=(128, 416))
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=default_threads(),
                   help="torch threads (default: OMP_NUM_THREADS, else 2)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--variants", action="store_true", help="measure the throughput options instead of the modes")
    p.add_argument("--compile", action="store_true", help="with --variants: also torch.compile (slow to compile)")
    p.add_argument("--augment-refs", type=yes_no_arg, default=False, metavar="yes|no",
                   help="augundo mode: augment the reference frames' depth-net inputs too (the trainer's default: no)")
    p.add_argument("--malloc", choices=memory.MALLOC_CHOICES, default=None,
                   help="the modes table's malloc, as train --malloc (default: keep, the trainer's default); "
                        "--variants times both itself")
    args = p.parse_args(argv)
    if args.variants and args.augment_refs:
        p.error("--augment-refs yes applies to the modes table; --variants times the trainer's default (no)")
    if args.variants and args.malloc is not None:
        p.error("--variants times both mallocs itself (its last row keeps freed memory); leave out --malloc")
    torch.set_num_threads(args.threads)
    data = RandomTriplets(args.batch_size, args.size)
    batch = torch.utils.data.default_collate([data[i] for i in range(args.batch_size)])
    if args.variants:
        variants(args, data, batch)
        return 0
    kept = memory.use_malloc(args.malloc or "keep")  # before the trainers allocate anything
    trainers = {m: Trainer(TrainOptions(aug=m, size=args.size, batch_size=args.batch_size, device=args.device,
                                        augment_refs=args.augment_refs,
                                        val_every=0, progress=False), train_set=data) for m in MODES}
    sync = torch.cuda.synchronize if args.device == "cuda" else (lambda: None)

    def step(m):
        trainers[m].train_step(batch)
        sync()

    depths = [[torch.rand(args.batch_size, 1, *args.size, device=trainers["augundo"].device)] for _ in range(3)]

    def augundo_overhead(snippet):  # the depth maps to undo (full resolution, as the step's scale 0) are made once
        t = trainers["augundo"]
        views = make_views("augundo", snippet, t.pipe, t.aug_generator, augment_refs=t.opts.augment_refs)
        views.undo(depths)
        sync()

    for m in MODES:  # warm-up
        step(m)
    times = {m: [] for m in MODES}
    overhead = []
    for r in range(args.repeats):
        for m in MODES[r % len(MODES):] + MODES[:r % len(MODES)]:  # rotate the order: no position bias
            times[m].append(seconds(lambda: step(m)))
        snippet = Snippet.from_batch(batch, trainers["augundo"].device)  # every mode's work: untimed
        sync()
        overhead.append(seconds(lambda: augundo_overhead(snippet)))
    med = {m: statistics.median(v) for m, v in times.items()}
    ovh = statistics.median(overhead)
    h, w = args.size
    malloc = "freed memory kept" if kept else "the C library's default malloc"
    print(f"torch {torch.__version__}, {platform.processor() or platform.machine()}, {args.device}, "
          f"{args.threads} threads, batch {args.batch_size}, {h}x{w}, medians of {args.repeats}, {malloc}")
    print(f"{'mode':<10}{'s/step':>8}{'vs none':>9}  (mode / none: above 1 is slower)")
    for m in MODES:
        print(f"{m:<10}{med[m]:>8.3f}{med[m] / med['none']:>9.3f}")
    print(f"augundo augment+undo: {ovh * 1e3:.1f} ms = {ovh / med['augundo']:.1%} of the augundo step")
    return 0


if __name__ == "__main__":
    sys.exit(main())

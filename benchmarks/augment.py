"""Augment + undo speed: augundo vs kornia vs the floor, same inputs, same process.

    python benchmarks/augment.py [--repeats 30] [--batch 8] [--size 192x640] [--threads 2]

What is timed, per iteration (medians over repeats, after warm-up):

* augundo: ``preset("kitti-completion")`` on image + sparse depth + intrinsics (colour jitter,
  patch removal, point removal, flip, translation, zoom, rotation), then ``record.undo`` of a
  1-channel prediction (with its validity mask).
* kornia: the closest ``AugmentationSequential`` (ColorJitter, RandomErasing,
  RandomHorizontalFlip, RandomAffine with the same ranges), forward on image + sparse depth as
  a mask, then ``inverse`` on the prediction as a mask. Kornia does not update intrinsics, so
  it does less work than augundo here.
* floor: one ``F.affine_grid`` + ``F.grid_sample`` pass over the image (bilinear) and the
  sparse depth (nearest) with the forward matrix, and one over the prediction with the inverse
  matrix, using the very matrices augundo draws with the same seed: the least any
  single-warp augment + undo of these tensors must cost (no colour, occlusion, K or mask).
"""
from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import augundo  # noqa: E402


def make_inputs(b: int, h: int, w: int, device: str) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    image = torch.rand(b, 3, h, w, generator=g)
    points = torch.rand(b, 1, h, w, generator=g) < 0.05  # ~5% dense, like projected lidar
    sparse = torch.where(points, 1 + 79 * torch.rand(b, 1, h, w, generator=g), 0.0)
    k = torch.tensor([[0.58 * w, 0, w / 2 - 0.5], [0, 1.92 * h, h / 2 - 0.5], [0, 0, 1.0]])
    batch = {"image": image, "sparse_depth": sparse, "intrinsics": k.repeat(b, 1, 1)}
    return {k: v.to(device) for k, v in batch.items()}


def timed(fns: dict, repeats: int, device: str, warmup: int = 3) -> dict[str, float]:
    """Median ms per call of each function; calls are interleaved round-robin so that machine
    noise (shared CPUs) hits every candidate alike."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            if device == "cuda":
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            fn()
            if device == "cuda":
                torch.cuda.synchronize()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) * 1e3 for name, t in times.items()}


def bench_augundo(batch, pred):
    pipe = augundo.preset("kitti-completion")
    gen = torch.Generator().manual_seed(0)

    def run():
        out, record = pipe(batch, generator=gen)
        undone, valid = record.undo(pred)
        return out, undone, valid

    return run


def bench_kornia(batch, pred):
    import kornia.augmentation as K

    aug = K.AugmentationSequential(
        K.ColorJitter(0.5, 0.5, 0.5, 0.1, p=0.5),
        K.RandomErasing(scale=(0.025, 0.125), p=0.5),
        K.RandomHorizontalFlip(p=0.5),
        K.RandomAffine(degrees=20.0, translate=(0.1, 0.1), scale=(0.8, 1.2), p=0.5),
        data_keys=["input", "mask"],
    )

    def run():
        image, sparse = aug(batch["image"], batch["sparse_depth"])
        undone = aug.inverse(pred, data_keys=["mask"])
        return image, sparse, undone

    return run


def bench_floor(batch, pred, draws: int):
    """The same matrices augundo draws (same seed), warped with plain affine_grid + grid_sample."""
    b, _, h, w = batch["image"].shape
    pipe, gen = augundo.preset("kitti-completion"), torch.Generator().manual_seed(0)
    thetas = []
    for _ in range(draws):
        a = augundo.geometry.to_normalised(pipe(batch, generator=gen)[1].matrix, (h, w))
        dev = batch["image"].device
        thetas.append((torch.linalg.inv(a)[:, :2].float().to(dev), a[:, :2].float().to(dev)))
    it = iter(thetas * 2)

    def run():
        theta_inv, theta = next(it)
        grid = F.affine_grid(theta_inv, (b, 3, h, w), align_corners=False)
        image = F.grid_sample(batch["image"], grid, mode="bilinear", align_corners=False)
        sparse = F.grid_sample(batch["sparse_depth"], grid, mode="nearest", align_corners=False)
        grid_undo = F.affine_grid(theta, (b, 1, h, w), align_corners=False)
        undone = F.grid_sample(pred, grid_undo, mode="bilinear", align_corners=False)
        return image, sparse, undone

    return run


def run_device(device: str, args) -> dict[str, float]:
    h, w = args.size
    batch = make_inputs(args.batch, h, w, device)
    pred = torch.rand(args.batch, 1, h, w, generator=torch.Generator().manual_seed(1)).to(device)
    fns = {"floor": bench_floor(batch, pred, args.repeats + 3), "augundo": bench_augundo(batch, pred),
           "kornia": bench_kornia(batch, pred)}
    return timed(fns, args.repeats, device)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--size", type=lambda s: tuple(int(v) for v in s.lower().split("x")), default=(192, 640))
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    import kornia

    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    print(f"torch {torch.__version__}, kornia {kornia.__version__}, {platform.processor() or platform.machine()}, "
          f"{args.threads} threads, B={args.batch}, 3x{args.size[0]}x{args.size[1]}, medians of {args.repeats}")
    print(f"{'device':<7}{'floor ms':>10}{'augundo ms':>12}{'kornia ms':>11}{'kornia/augundo':>16}{'augundo/floor':>15}")
    for device in devices:
        r = run_device(device, args)
        print(f"{device:<7}{r['floor']:>10.1f}{r['augundo']:>12.1f}{r['kornia']:>11.1f}"
              f"{r['kornia'] / r['augundo']:>16.2f}{r['augundo'] / r['floor']:>15.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

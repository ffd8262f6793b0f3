"""Augment + undo speed: augundo vs kornia vs the floor, same inputs, same process.

    python benchmarks/augment.py [--repeats 30] [--batch 8] [--size 192x640] [--threads 2]

What is timed, per iteration (medians over repeats, after warm-up):

* augundo: ``preset("kitti-completion")`` on image + sparse depth + intrinsics (colour jitter,
  patch removal, point removal, flip, translation, zoom, rotation), then ``record.undo`` of a
  1-channel prediction (with its validity mask).
* kornia: the closest ``AugmentationSequential`` (ColorJitter, RandomErasing,
  RandomHorizontalFlip, RandomAffine with the same ranges), forward on image + sparse depth as
  a mask, then ``inverse`` on the prediction as an image (bilinear, like augundo's undo). Not the
  same work in every respect: kornia updates no intrinsics, returns no validity mask and removes
  no sparse points; its RandomErasing cuts one rectangle of 2.5-12.5% of the image (and of the
  sparse map, which augundo's patch removal leaves alone) where the preset removes many 5x5 patches; it applies the four colour ops together
  to half of the samples and the three affine ops together to half, where augundo draws each op
  per sample; and in kornia 0.9 every op is computed on the whole batch and blended with
  ``torch.where``, so p = 0.5 does not halve its work.
* floor: the two bilinear resamplings alone, with the very matrices augundo draws (same seed):
  ``F.grid_sample`` of the image with the forward matrix and of the prediction with the inverse,
  over the samples whose geometry needs interpolation (identities and flips are exact index ops,
  counted as free), each run of consecutive samples as a view of the batch (no gather), with the
  grids built by broadcasting (``x = a u + (b v + c)``, as augundo builds them;
  ``F.affine_grid``'s batched product costs more than the resampling on a CPU). No colour,
  occlusion, sparse points, K or mask. (Before 2026-12-18 the floor also gathered the samples with
  ``index_select`` and ran a nearest ``grid_sample`` of the sparse map, which augundo does not do:
  it scatters the points; BENCHMARKS.md's earlier floors include that work.)

The CPU rows come twice (``--allocator both``, the default): first with the C library's default
malloc, then with freed memory kept (``integrations.memory.keep_freed_memory``). glibc hands large freed blocks back
to the kernel, and the next call that needs the memory pays a page fault per 4 KiB page to map it
again; the last column counts those faults. kornia's calls allocate and free about 80-100 MB each
and pay ~20,000 faults a call; that cost is the allocator's as much as kornia's, so the second row,
where no call pays for another's frees, is the comparison of the work itself. The two tables
below run after the main one, so with ``--allocator both`` or ``keep`` they run with the memory kept.

Two more tables:

* scan-line collisions: a scan-line lidar map (a point in every column of every third row,
  128x416, B=8) rotated by 20 degrees with ``augundo.apply_matrix``: the default rule
  (displaced points take a free neighbour) against ``sparse_collisions="drop"`` and against
  ``grid_sample`` nearest, with the fraction of in-view points each keeps.
* tta: ``augundo.tta(model, batch, pipe, n=8)`` (copies augmented and undone in one batched
  call each) against 8 separate calls (augment, predict, undo, per copy) merged the same way
  (mean, count and standard deviation over the copies that saw each pixel), on a small
  convolutional model, with the model's own time for reference. Both draw from the same
  distribution with the same seed, but not the same draws: ``tta`` draws its 7 augmented copies
  as one batch of 7B samples, the separate calls 7 batches of B. This table takes
  ``max(5, --repeats // 3)`` repeats (10 at the default 30, 13 at 40), since each call runs the model 8 times.

``--stages`` prints instead what each stage of the preset costs (the preset with that stage's
transforms at p = 0, so that every other transform draws the same values, freed memory kept) and the kornia / augundo ratio the whole
would reach if that stage cost nothing.
"""
from __future__ import annotations

import argparse
import itertools
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import augundo  # noqa: E402
from integrations import memory  # noqa: E402
from integrations.args import default_threads, size_arg  # noqa: E402


def make_inputs(b: int, h: int, w: int, device: str) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    image = torch.rand(b, 3, h, w, generator=g)
    points = torch.rand(b, 1, h, w, generator=g) < 0.05  # ~5% dense, like projected lidar
    sparse = torch.where(points, 1 + 79 * torch.rand(b, 1, h, w, generator=g), 0.0)
    k = torch.tensor([[0.58 * w, 0, w / 2 - 0.5], [0, 1.92 * h, h / 2 - 0.5], [0, 0, 1.0]])
    batch = {"image": image, "sparse_depth": sparse, "intrinsics": k.repeat(b, 1, 1)}
    return {k: v.to(device) for k, v in batch.items()}


def timed(fns: dict, repeats: int, device: str, warmup: int = 3, faults: dict | None = None) -> dict[str, float]:
    """Median ms per call of each function; calls are interleaved in a rotating order so that
    machine noise (shared CPUs) hits every candidate alike. ``faults``, if given, receives each
    function's mean minor page faults per call (fresh pages the kernel had to map for it)."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    counts: dict[str, list[int]] = {name: [] for name in fns}
    names = list(fns)
    for r in range(repeats):
        for name in names[r % len(names):] + names[:r % len(names)]:  # rotating order: no candidate always follows another
            fn = fns[name]
            if device == "cuda":
                torch.cuda.synchronize()
            f0 = memory.page_faults()
            t0 = time.perf_counter()
            fn()
            if device == "cuda":
                torch.cuda.synchronize()
            times[name].append(time.perf_counter() - t0)
            counts[name].append(memory.page_faults() - f0)
    if faults is not None:
        faults.update({name: statistics.mean(c) for name, c in counts.items()})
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
        undone = aug.inverse(pred, data_keys=["input"])  # bilinear, as augundo's undo
        return image, sparse, undone

    return run


def broadcast_grid(theta: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``F.affine_grid(theta, (B,C,h,w), align_corners=False)`` by broadcasting: x = a u + (b v + c)."""
    h, w = size
    u = (torch.arange(w, device=theta.device, dtype=theta.dtype) * 2 + 1) / w - 1
    v = (torch.arange(h, device=theta.device, dtype=theta.dtype) * 2 + 1) / h - 1
    planes = torch.empty(2, theta.shape[0], h, w, device=theta.device, dtype=theta.dtype)  # augundo's layout:
    for k in range(2):  # each plane written contiguously, the grid a permuted view
        t = theta[:, k]
        torch.add(t[:, 0, None, None] * u, t[:, 1, None, None] * v[:, None] + t[:, 2, None, None], out=planes[k])
    return planes.permute(1, 2, 3, 0)


def needs_interpolation(matrix: torch.Tensor, size: tuple[int, int], tol: float = 1e-9) -> list[int]:
    """Samples whose (B,3,3) pixel map is not an identity or a flip (those are exact index ops)."""
    h, w = size
    a = matrix.double()
    sx, sy = a[:, 0, 0], a[:, 1, 1]
    exact = ((a[:, 0, 1].abs() < tol) & (a[:, 1, 0].abs() < tol) & ((sx.abs() - 1).abs() < tol)
             & ((sy.abs() - 1).abs() < tol) & ((a[:, 0, 2] - torch.where(sx < 0, float(w), 0.0)).abs() < tol * w)
             & ((a[:, 1, 2] - torch.where(sy < 0, float(h), 0.0)).abs() < tol * h))
    return (~exact).nonzero().squeeze(1).tolist()


def runs_of(indices: list[int]) -> list[tuple[int, int]]:
    """Sorted indices as half-open runs of consecutive values: [0, 2, 3] -> [(0, 1), (2, 4)]."""
    groups = itertools.groupby(enumerate(indices), key=lambda pair: pair[1] - pair[0])  # constant within a run
    return [(g[0][1], g[-1][1] + 1) for g in (list(grp) for _, grp in groups)]


def bench_floor(batch, pred, draws: int):
    """The same matrices augundo draws (same seed): the image's and the prediction's resamplings of
    the samples that need them, each run of consecutive samples resampled in place as a view (no
    gather, no copy)."""
    _, _, h, w = batch["image"].shape
    pipe, gen = augundo.preset("kitti-completion"), torch.Generator().manual_seed(0)
    plans = []
    dev = batch["image"].device
    for _ in range(draws):
        matrix = pipe(batch, generator=gen)[1].matrix
        idx = needs_interpolation(matrix, (h, w))
        a = augundo.geometry.to_normalised(matrix[idx], (h, w))
        plans.append((runs_of(idx), torch.linalg.inv(a)[:, :2].float().to(dev), a[:, :2].float().to(dev)))
    it = iter(plans * 2)

    def run():
        runs, theta_inv, theta = next(it)
        out, k = [], 0
        for start, stop in runs:
            n = stop - start
            image = F.grid_sample(batch["image"][start:stop], broadcast_grid(theta_inv[k:k + n], (h, w)),
                                  mode="bilinear", padding_mode="border", align_corners=False)
            undone = F.grid_sample(pred[start:stop], broadcast_grid(theta[k:k + n], (h, w)), mode="bilinear",
                                   padding_mode="border", align_corners=False)
            out.append((image, undone))
            k += n
        return out

    return run


def scan_lines(b: int, h: int, w: int, device: str) -> torch.Tensor:
    sp = torch.zeros(b, 1, h, w)
    n = (h + 2) // 3 * w  # distinct depths per sample, so kept points can be counted by value
    sp[:, :, ::3, :] = (5 + 50 * torch.stack([torch.randperm(n, generator=torch.Generator().manual_seed(i))
                                              for i in range(b)]) / n).view(b, 1, (h + 2) // 3, w)
    return sp.to(device)


def kept_fraction(sp: torch.Tensor, out: torch.Tensor, matrix: torch.Tensor) -> float:
    """Distinct depths in ``out`` over the points whose exact destination is in view (the map's
    depths are distinct, so a duplicated point counts once)."""
    b, _, h, w = sp.shape
    total = kept = 0
    for i in range(b):
        ii, jj = torch.nonzero(sp[i, 0].cpu(), as_tuple=True)
        d = torch.stack([jj + 0.5, ii + 0.5, torch.ones_like(jj)], 1).double() @ matrix[i].T
        total += int(((d[:, 0] >= 0) & (d[:, 0] < w) & (d[:, 1] >= 0) & (d[:, 1] < h)).sum())
        o = out[i].cpu()
        kept += torch.unique(o[o > 0]).numel()
    return kept / total


def bench_collisions(device: str, repeats: int) -> None:
    b, h, w = 8, 128, 416
    sp = scan_lines(b, h, w, device)
    image = torch.rand(b, 3, h, w).to(device)
    m = augundo.geometry.rotation(torch.full((b,), 20.0), (h, w))
    theta = torch.linalg.inv(augundo.geometry.to_normalised(m, (h, w)))[:, :2].float().to(device)
    grid = F.affine_grid(theta, (b, 1, h, w), align_corners=False)
    fns = {
        "neighbour": lambda: augundo.apply_matrix({"image": image, "sparse_depth": sp}, m)[0]["sparse_depth"],
        "drop": lambda: augundo.apply_matrix({"image": image, "sparse_depth": sp}, m,
                                             sparse_collisions="drop")[0]["sparse_depth"],
        "image only": lambda: augundo.apply_matrix({"image": image}, m)[0]["image"],
        "grid_sample nearest (grid precomputed)": lambda: F.grid_sample(sp, grid, mode="nearest", align_corners=False),
    }
    r = timed(fns, repeats, device)
    print(f"\nscan-line map {b}x1x{h}x{w}, rotation 20 deg ({device}); the first three include the image warp")
    print(f"{'':<40}{'ms':>8}{'kept':>8}")
    for name, fn in fns.items():
        kept = "" if name == "image only" else f"{kept_fraction(sp, fn(), m):.4f}"
        print(f"{name:<40}{r[name]:>8.1f}{kept:>8}")


def bench_tta(device: str, repeats: int, n: int = 8) -> None:
    b, h, w = 2, 192, 640
    torch.manual_seed(0)
    model = torch.nn.Sequential(
        torch.nn.Conv2d(3, 16, 3, stride=2, padding=1), torch.nn.ReLU(),
        torch.nn.Conv2d(16, 32, 3, stride=2, padding=1), torch.nn.ReLU(),
        torch.nn.Conv2d(32, 1, 3, padding=1), torch.nn.Softplus()).to(device).eval()
    batch = {"image": torch.rand(b, 3, h, w).to(device)}
    pipe = augundo.Pipeline([augundo.HorizontalFlip(p=0.5), augundo.Resize((1.0, 1.15), p=0.5)])

    def predict(x):
        return model(x["image"])

    gens = {k: torch.Generator().manual_seed(0) for k in ("default", "chunk", "separate")}  # the same draws for each

    def separate():
        preds, seen = [predict(batch)], [None]
        for _ in range(n - 1):
            out, record = pipe(batch, generator=gens["separate"])
            p, v = record.undo(predict(out))
            preds.append(p)
            seen.append(v)
        seen[0] = torch.ones_like(seen[1])
        stack, mask = torch.stack(preds), torch.stack(seen)
        count = mask.sum(0)
        mean = torch.where(mask, stack, 0.0).sum(0) / count
        spread = (torch.where(mask, (stack - mean) ** 2, 0.0).sum(0) / count).sqrt()
        return mean, count, spread

    with torch.inference_mode():
        r = timed({"tta n=8 (default)": lambda: augundo.tta(predict, batch, pipe, n=n, generator=gens["default"]),
                   "tta n=8, chunk=8": lambda: augundo.tta(predict, batch, pipe, n=n, generator=gens["chunk"], chunk=n),
                   "8 separate calls": separate,
                   "model alone, 8 calls": lambda: [predict(batch) for _ in range(n)]}, repeats, device)
    print(f"\ntta, B={b}, 3x{h}x{w}, a 3-layer conv model ({device}); default chunk: "
          f"{'1 copy' if device == 'cpu' else 'all copies'} per model call")
    for name, ms in r.items():
        print(f"{name:<21}{ms:>8.1f} ms")
    print(f"{'separate / default':<21}{r['8 separate calls'] / r['tta n=8 (default)']:>8.2f}")


STAGES = {"colour (BRI CON SAT HUE)": ["BRI", "CON", "SAT", "HUE"], "occlusion (RMI RMP)": ["RMI", "RMP"],
          "geometry (FLP TRN RZD RZU ROT)": ["FLP", "TRN", "RZD", "RZU", "ROT"]}


def at_p0(pipe: augundo.Pipeline, codes) -> augundo.Pipeline:
    """``pipe`` with the transforms of these paper codes at p = 0: they apply to no sample and are
    skipped, while every transform still draws its values, so the others draw what they draw in the
    whole pipeline (removing them, as ``preset(disable=...)`` does, shifts every later draw)."""
    for t in pipe.transforms:
        if set(t.codes) & set(codes):
            t.p = 0.0
    return pipe


def bench_stages(device: str, args) -> None:
    """``--stages``: what each stage of the preset costs, as the preset with that stage's transforms at
    p = 0 (the same draws otherwise), interleaved with kornia and the floor; and the kornia / augundo ratio the
    whole would reach if that stage cost nothing."""
    batch, pred = main_inputs(args, device)

    def variant(disable):
        pipe = at_p0(augundo.preset("kitti-completion"), disable)
        gen = torch.Generator().manual_seed(0)
        return lambda: pipe(batch, generator=gen)[1].undo(pred)

    every = [c for codes in STAGES.values() for c in codes]
    fns = {"augundo": variant(()), **{f"{k} at p = 0": variant(v) for k, v in STAGES.items()},
           "nothing applied (checks, record, undo)": variant(every), "floor": bench_floor(batch, pred, args.repeats + 3)}
    if args.kornia:
        fns["kornia"] = bench_kornia(batch, pred)
    r = timed(fns, args.repeats, device)
    print(f"\nstages of kitti-completion + undo ({device}; each row: the preset with those codes at p = 0)")
    print(f"{'':<48}{'ms':>8}{'stage ms':>10}{'kornia / this':>15}")
    for name, ms in r.items():
        stage = r["augundo"] - ms if name.endswith("at p = 0") else None
        ratio = f"{r['kornia'] / ms:>15.2f}" if "kornia" in r and (name == "augundo" or stage is not None) else ""
        print(f"{name:<48}{ms:>8.1f}" + (f"{stage:>10.1f}" if stage is not None else f"{'':>10}") + ratio)


def main_inputs(args, device: str) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """The main table's batch and the 1-channel prediction to undo (the stages table uses the same)."""
    h, w = args.size
    pred = torch.rand(args.batch, 1, h, w, generator=torch.Generator().manual_seed(1)).to(device)
    return make_inputs(args.batch, h, w, device), pred


def run_device(device: str, args, faults: dict | None = None) -> dict[str, float]:
    batch, pred = main_inputs(args, device)
    fns = {"floor": bench_floor(batch, pred, args.repeats + 3), "augundo": bench_augundo(batch, pred)}
    if args.kornia:
        fns["kornia"] = bench_kornia(batch, pred)
    return timed(fns, args.repeats, device, faults=faults)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--batch", type=int, default=8, help="batch of the main table (the scan-line and tta tables have "
                   "their own fixed sizes: 8x128x416 and 2x192x640)")
    p.add_argument("--size", type=size_arg, default=(192, 640), help="HxW of the main table")
    p.add_argument("--threads", type=int, default=default_threads(),
                   help="torch threads (default: OMP_NUM_THREADS, else 2)")
    p.add_argument("--allocator", choices=("both", "default", "keep"), default="both",
                   help="CPU rows: with the C library's default malloc (glibc hands large freed blocks back "
                        "to the kernel, so later calls pay page faults to map them again), with freed memory "
                        "kept (keep_freed_memory: no call pays for another's frees), or both, in that order")
    p.add_argument("--stages", action="store_true",
                   help="instead of the tables: each stage's cost (the preset with its codes at p = 0) and the "
                        "kornia / augundo ratio if that stage cost nothing (with freed memory kept)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        import kornia
        args.kornia, version = True, kornia.__version__
    except ImportError:  # a dev extra; without it the other columns still come
        args.kornia, version = False, "not installed (its columns say n/a)"

    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    if args.stages:
        memory.keep_freed_memory()
        for device in devices:
            bench_stages(device, args)
        return 0
    print(f"torch {torch.__version__}, kornia {version}, {platform.processor() or platform.machine()}, "
          f"{args.threads} threads, B={args.batch}, 3x{args.size[0]}x{args.size[1]}, medians of {args.repeats}")
    print(f"{'device':<7}{'malloc':<9}{'floor ms':>10}{'augundo ms':>12}{'kornia ms':>11}{'kornia/augundo':>16}"
          f"{'augundo/floor':>15}{'page faults per call: augundo / kornia':>41}")
    rows = [("cpu", "default"), ("cpu", "keep")] if args.allocator == "both" else [("cpu", args.allocator)]
    rows += [(d, "-") for d in devices[1:]]
    for device, malloc in rows:
        if malloc == "keep" and not memory.keep_freed_memory():
            print(f"{device:<7}{malloc:<9}(not glibc: mallopt unavailable, row skipped)")
            continue
        faults: dict[str, float] = {}
        r = run_device(device, args, faults)
        if "kornia" in r:
            kornia = f"{r['kornia']:>11.1f}{r['kornia'] / r['augundo']:>16.2f}"
            kornia_faults = f"{faults['kornia']:<11.0f}"
        else:  # not installed
            kornia, kornia_faults = f"{'n/a':>11}{'n/a':>16}", f"{'n/a':<11}"
        print(f"{device:<7}{malloc:<9}{r['floor']:>10.1f}{r['augundo']:>12.1f}{kornia}"
              f"{r['augundo'] / r['floor']:>15.2f}{faults['augundo']:>27.0f} / {kornia_faults}")
    for device in devices:
        bench_collisions(device, args.repeats)
        bench_tta(device, max(5, args.repeats // 3))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""PNG plots: trajectories (top view), depth comparisons, and what pruning did to a run's layers.

Uses matplotlib's object API (``matplotlib.figure.Figure``, rendered by Agg on ``savefig``), never
``pyplot``: no global figure state, no backend switch, works headless.
"""

from __future__ import annotations

import json
import math
from os import PathLike
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from .runfiles import read_log

__all__ = ["plot_trajectories", "plot_depth_comparison", "plot_pruning"]


def _positions(name: str, traj: np.ndarray) -> np.ndarray:
    """(N, 3) positions from (N, 4, 4) / (N, 3, 4) poses or (N, 3) points."""
    arr = np.asarray(traj, dtype=np.float64)
    if arr.ndim == 3 and arr.shape[1:] in ((4, 4), (3, 4)):
        return arr[:, :3, 3]
    if arr.ndim == 2 and arr.shape[1] == 3:
        return arr
    raise ValueError(f"plot_trajectories: {name} must be (N, 4, 4), (N, 3, 4) poses or (N, 3) points, got {arr.shape}")


def plot_trajectories(
    path: str | PathLike[str],
    gt: np.ndarray,
    pred: np.ndarray | None,
    title: str = "",
) -> Path:
    """Top view (x right, z forward: the x-z plane of KITTI camera axes, y down) of gt and predicted paths.

    Pass the trajectories already aligned (e.g. ``metrics.align_trajectory``) if they should overlap.

    Args:
        path: output PNG file (parent folders are created).
        gt: ground truth, (N, 4, 4) / (N, 3, 4) camera-to-world poses or (N, 3) positions.
        pred: prediction in the same forms (any N), or None to plot gt only.
        title: figure title.

    Returns:
        The written path.
    """
    tracks = [("ground truth", _positions("gt", gt), "k")]
    if pred is not None:
        tracks.append(("prediction", _positions("pred", pred), "tab:red"))
    fig = Figure(figsize=(6, 6), dpi=100)
    ax = fig.add_subplot()
    for label, xyz, colour in tracks:
        ax.plot(xyz[:, 0], xyz[:, 2], "-", color=colour, lw=1.5, label=label)
        ax.plot(xyz[:1, 0], xyz[:1, 2], "o", color=colour, ms=5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    if title:
        ax.set_title(title)
    return _save(fig, path)


def _as_rgb(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) or (H, W) float image in [0, 1] from HWC / CHW / HW, uint8 or float."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[0] in (1, 3) and img.shape[-1] not in (1, 3):
        img = np.moveaxis(img, 0, -1)
    if img.ndim == 3 and img.shape[-1] == 1:
        img = img[..., 0]
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[-1] != 3):
        raise ValueError(f"plot_depth_comparison: an image must be (H, W, 3), (3, H, W) or (H, W), got {img.shape}")
    img = img.astype(np.float64) / 255.0 if img.dtype == np.uint8 else img.astype(np.float64)
    return np.clip(img, 0.0, 1.0)


def plot_depth_comparison(
    path: str | PathLike[str],
    images: Sequence[np.ndarray] | np.ndarray,
    gt_depths: Sequence[np.ndarray] | np.ndarray,
    pred_depths: Sequence[np.ndarray] | np.ndarray,
    titles: Sequence[str] | None = None,
) -> Path:
    """Grid with one column per sample; rows: image / gt depth / median-scaled predicted depth.

    Each prediction is scaled by ``median(gt) / median(pred)`` over its pixels with ``gt > 0`` (unscaled
    when it has none). Both depth rows share one colour range (1st to 99th percentile of all valid gt, or of
    the predictions when no gt is valid); pixels with ``gt <= 0`` (no ground truth) are black.

    Args:
        path: output PNG file (parent folders are created).
        images: N images, each (H, W, 3), (3, H, W) or (H, W); uint8 or float in [0, 1].
        gt_depths: N ground-truth depth maps (H, W), 0 where missing.
        pred_depths: N predicted depth maps, each the shape of its gt.
        titles: N column titles, or None.

    Returns:
        The written path.
    """
    n = len(images)
    if n == 0 or len(gt_depths) != n or len(pred_depths) != n or (titles is not None and len(titles) != n):
        raise ValueError(
            f"plot_depth_comparison: need the same non-zero number of images ({n}), gt_depths ({len(gt_depths)}), "
            f"pred_depths ({len(pred_depths)}) and titles ({'None' if titles is None else len(titles)})")
    gts = [np.asarray(g, dtype=np.float64) for g in gt_depths]
    preds = []
    for i, (g, p) in enumerate(zip(gts, pred_depths)):
        p = np.asarray(p, dtype=np.float64)
        if g.ndim != 2 or p.shape != g.shape:
            raise ValueError(f"plot_depth_comparison: gt_depths[{i}] {g.shape} and pred_depths[{i}] {p.shape} "
                             "must be the same (H, W)")
        valid = np.isfinite(g) & (g > 0)
        med = float(np.median(p[valid])) if valid.any() else 0.0
        preds.append(p * (float(np.median(g[valid])) / med) if med > 0 else p)
    pool = np.concatenate([g[np.isfinite(g) & (g > 0)] for g in gts])
    if pool.size == 0:
        pool = np.concatenate([p[np.isfinite(p)].ravel() for p in preds])
    vmin, vmax = np.percentile(pool, [1, 99]) if pool.size else (0.0, 1.0)
    norm = Normalize(vmin=float(vmin), vmax=float(max(vmax, vmin + 1e-6)))

    h, w = gts[0].shape
    fig = Figure(figsize=(3.2 * n + 1.0, 3 * 3.2 * h / w + 0.6), dpi=100, layout="constrained")
    axes = fig.subplots(3, n, squeeze=False)
    for i in range(n):
        img = _as_rgb(images[i])
        axes[0, i].imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=1)
        gt_shown = np.ma.masked_where(~(np.isfinite(gts[i]) & (gts[i] > 0)), gts[i])
        mappable = axes[1, i].imshow(gt_shown, cmap=_cmap(), norm=norm, interpolation="nearest")
        axes[2, i].imshow(preds[i], cmap=_cmap(), norm=norm)
        if titles is not None:
            axes[0, i].set_title(titles[i], fontsize=9)
    for ax, label in zip(axes[:, 0], ("image", "gt depth", "prediction\n(median-scaled)")):
        ax.set_ylabel(label, fontsize=9)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(mappable, ax=axes[1:, :].ravel().tolist(), label="depth (m)", shrink=0.9)
    return _save(fig, path)


def _short(layer: str) -> str:
    """``depth.layer1.0.conv2`` -> ``d 1.0.2``: net, stage, block, conv."""
    net, stage, block, conv = layer.split(".")
    return f"{net[0]} {stage.removeprefix('layer')}.{block}.{conv.removeprefix('conv')}"


def _admm_gaps(log: Path) -> tuple[list[int], list[float]]:
    """The (step, admm_gap) pairs of a log.csv's ADMM steps (the column is empty elsewhere)."""
    rows = [r for r in read_log(log) or [] if r.get("admm_gap")]
    return [int(r["step"]) for r in rows], [float(r["admm_gap"]) for r in rows]


def plot_pruning(path: str | PathLike[str], runs: Mapping[str, str | PathLike[str]], title: str = "") -> Path:
    """What pruning did in some runs: each pruned layer's sparsity, the ADMM gap over the steps, and
    the pattern library with the share of kernels that keep each pattern.

    Args:
        path: output PNG file (parent folders are created).
        runs: ``{label: run folder}``; each folder's ``sparsity.json`` and ``log.csv`` are read (a run
            without ``sparsity.json``, a dense one, is left out of the first panel; one without ADMM
            steps, of the second).
        title: figure title.

    Returns:
        The written path. ValueError when no run has a ``sparsity.json``.
    """
    reports = {}
    for label, run in runs.items():
        f = Path(run) / "sparsity.json"
        if f.is_file():
            reports[label] = json.loads(f.read_text())
    if not reports:
        raise ValueError(f"plot_pruning: none of {', '.join(map(str, runs.values()))} has a sparsity.json")
    patterns = next(((k, r) for k, r in reports.items() if r.get("library") and r.get("library_use")), None)
    fig = Figure(figsize=(12, 6.5), dpi=100, layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=(1.15, 1.0))
    left, right = bottom.subfigures(1, 2)
    ax = top.add_subplot()
    names = list(dict.fromkeys(n for r in reports.values() for n in r["layers"]))  # every run's, in order
    for label, r in reports.items():
        ys = [r["layers"].get(n, {}).get("sparsity", math.nan) for n in names]
        ax.plot(range(len(names)), ys, "o-", ms=4, lw=1, label=f"{label} (total {r['total']['sparsity']:.3f})")
    ax.set_xticks(range(len(names)), [_short(n) for n in names], rotation=90, fontsize=7)
    ax.set_ylabel("sparsity (zeros / weights)")
    ax.set_title("each pruned 3x3 convolution (d: depth, p: pose encoder; stage.block.conv)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax = left.add_subplot()
    for label, run in runs.items():
        steps, gaps = _admm_gaps(Path(run) / "log.csv")
        if steps:
            ax.semilogy(steps, gaps, "-", lw=1.2, label=label)
    ax.set_xlabel("step")
    ax.set_ylabel("||W - Z|| / ||W||")
    ax.set_title("ADMM gap (log.csv's admm_gap)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no ADMM steps", ha="center", va="center", transform=ax.transAxes)
    if patterns is not None:
        label, r = patterns
        lib, use = np.asarray(r["library"], dtype=float), np.asarray(r["library_use"], dtype=float)
        cells = right.subplots(2, (len(lib) + 1) // 2, squeeze=False)
        for i, cell in enumerate(cells.T.ravel()):
            if i >= len(lib):
                cell.set_axis_off()
                continue
            cell.imshow(lib[i], cmap="Greys", vmin=0, vmax=1)
            cell.set_title(f"{100 * use[i] / max(use.sum(), 1):.1f}%", fontsize=8)
            cell.set_xticks([])
            cell.set_yticks([])
        right.suptitle(f"{label}: the pattern library (black: kept)\nand the share of the kept kernels that use each", fontsize=10)
    else:
        right.text(0.5, 0.5, "no pattern run among these", ha="center", va="center", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=11)
    return _save(fig, path)


def _cmap():  # viridis has no black, so black can mean "no ground truth"
    from matplotlib import colormaps

    return colormaps["viridis"].with_extremes(bad="black")


def _save(fig: Figure, path: str | PathLike[str]) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png")
    return out

"""Shared helpers of the examples: the real motorcycle photo with its real depth, and plotting."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

OUT = Path(__file__).resolve().parent / "out"


def out_folder(doc: str | None, argv: list[str] | None = None) -> Path:
    """``--out DIR`` of an example that writes a picture (default ``examples/out``), with ``--help``."""
    import argparse

    p = argparse.ArgumentParser(description=(doc or "").strip().splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", type=Path, default=OUT, help="folder for the picture")
    return p.parse_args(argv).out


def motorcycle(size: tuple[int, int] = (192, 288)) -> dict[str, torch.Tensor]:
    """Middlebury 2014 'Motorcycle' (bundled with scikit-image): image, depth, sparse depth, K.

    Depth is ``f * baseline / disparity`` with the dataset's calibration scaled to the bundled
    resolution, in metres (an approximation: the bundled disparity is already downsampled).
    Sparse depth keeps ~5% of the valid pixels, like projected lidar.
    """
    from skimage.data import stereo_motorcycle

    left, _, disp = stereo_motorcycle()
    h0, w0 = disp.shape
    f = 3979.911 * w0 / 2964.0  # calib of the full-size pair, scaled to the bundled width
    depth = np.where(np.isfinite(disp) & (disp > 0), f * 0.193 / np.maximum(disp, 1e-6), 0.0)
    image = torch.from_numpy(left).permute(2, 0, 1)[None].float() / 255
    depth_t = torch.from_numpy(depth.astype(np.float32))[None, None]
    image = F.interpolate(image, size=size, mode="bilinear", align_corners=False, antialias=True).clamp(0, 1)
    depth_t = F.interpolate(depth_t, size=size, mode="nearest")
    keep = torch.rand(depth_t.shape, generator=torch.Generator().manual_seed(0)) < 0.05
    sx, sy = size[1] / w0, size[0] / h0
    k = torch.tensor([[f * sx, 0, (w0 / 2) * sx - 0.5], [0, f * sy, (h0 / 2) * sy - 0.5], [0, 0, 1.0]])
    return {"image": image, "depth": depth_t, "sparse_depth": depth_t * keep, "intrinsics": k[None]}


def save_grid(path: Path, rows: list[list[tuple[str, np.ndarray]]], title: str = "") -> Path:
    """Save a grid of images/depth maps (each entry: (caption, HxW or HxWx3 array)) as a PNG."""
    from matplotlib.figure import Figure

    n_rows, n_cols = len(rows), max(len(r) for r in rows)
    fig = Figure(figsize=(3.2 * n_cols, 2.4 * n_rows), dpi=72)
    for r, row in enumerate(rows):
        for c, (caption, arr) in enumerate(row):
            ax = fig.add_subplot(n_rows, n_cols, r * n_cols + c + 1)
            if arr.ndim == 2 and arr.dtype != bool:
                valid = arr > 0
                vmax = np.percentile(arr[valid], 99) if valid.any() else 1.0
                ax.imshow(np.where(valid, arr, np.nan), cmap="magma_r", vmin=0, vmax=vmax)
                ax.set_facecolor("black")
            else:
                ax.imshow(arr, cmap="gray" if arr.ndim == 2 else None)
            ax.set_title(caption, fontsize=9)
            ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def rgb(t: torch.Tensor) -> np.ndarray:
    return t.permute(1, 2, 0).clamp(0, 1).numpy()

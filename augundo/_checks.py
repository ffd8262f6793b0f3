"""Boundary checks: bad input gets a ValueError/TypeError naming it, never a deep torch error."""
from __future__ import annotations

from collections.abc import Mapping

import torch


def _tensor(name: str, x: object) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {x.dtype}")
    return x


def _finite_range(name: str, x: torch.Tensor, low: float | None, high: float | None) -> None:
    if x.numel() == 0:
        raise ValueError(f"{name} is empty (shape {tuple(x.shape)})")
    lo, hi = torch.aminmax(x.detach())
    lo, hi = float(lo), float(hi)  # one host sync for both
    if lo != lo or hi != hi or hi == float("inf") or lo == float("-inf"):
        raise ValueError(f"{name} contains NaN or inf")
    if low is not None and lo < low:
        raise ValueError(f"{name} must be >= {low}, found {lo:g}")
    if high is not None and hi > high:
        raise ValueError(f"{name} must be <= {high}, found {hi:g}")


def check_batch(batch: object) -> tuple[int, int, int]:
    """Validate a batch dict; returns (B, H, W)."""
    if not isinstance(batch, Mapping):
        raise TypeError(f"batch must be a dict of tensors, got {type(batch).__name__}")
    if "image" not in batch:
        raise ValueError(f"batch must contain 'image', got keys {sorted(batch)}")
    image = _tensor("image", batch["image"])
    if image.ndim != 4 or image.shape[1] != 3:
        raise ValueError(f"image must be (B,3,H,W), got shape {tuple(image.shape)}")
    b, _, h, w = image.shape
    _finite_range("image", image, 0.0, 1.0)
    for key in ("sparse_depth", "depth"):
        if key in batch:
            d = _tensor(key, batch[key])
            if d.shape != (b, 1, h, w):
                raise ValueError(f"{key} must be (B,1,H,W) = {(b, 1, h, w)} to match image, got {tuple(d.shape)}")
            if d.device != image.device:
                raise ValueError(f"{key} is on {d.device} but image is on {image.device}")
            _finite_range(key, d, 0.0, None)
    if "intrinsics" in batch:
        k = _tensor("intrinsics", batch["intrinsics"])
        if k.shape != (b, 3, 3):
            raise ValueError(f"intrinsics must be (B,3,3) = {(b, 3, 3)} to match image, got {tuple(k.shape)}")
        _finite_range("intrinsics", k, None, None)
    return b, h, w

"""Boundary checks: bad input gets a ValueError/TypeError naming it, never a deep torch error."""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

# Antialiased resizes overshoot [0, 1] by a few ulps; images this close are clamped, not refused.
IMAGE_SLACK = 1e-6


def image_slack(dtype: torch.dtype) -> float:
    """How far outside [0, 1] an image of ``dtype`` may lie and be clamped: IMAGE_SLACK, or the
    dtype's step above 1 where that is larger (float16: 2^-10, bfloat16: 2^-7), since there the
    smallest overshoot is that step and -1e-6 itself is stored beyond -1e-6."""
    return max(IMAGE_SLACK, float(torch.finfo(dtype).eps))


FLOATS = (torch.float16, torch.bfloat16, torch.float32, torch.float64)  # the dtypes torch computes in


def _tensor(name: str, x: object) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {x.dtype}")
    if x.dtype not in FLOATS:  # float8: a storage format, with no min/max or warps in torch
        raise TypeError(f"{name} must be float16, bfloat16, float32 or float64, got {x.dtype}")
    if x.is_meta:
        raise ValueError(f"{name} is on the meta device, which holds no values to augment")
    return x


def show(value: float, dtype: torch.dtype) -> str:
    """A value at the full precision of its dtype: the shortest text that reads back the same."""
    if dtype == torch.float64:
        return repr(float(value))
    return str(np.float32(value))  # float32, and float16/bfloat16 (exactly representable in float32)


def _extremes(name: str, x: torch.Tensor) -> tuple[float, float]:
    if x.numel() == 0:
        raise ValueError(f"{name} is empty (shape {tuple(x.shape)})")
    lo, hi = torch.aminmax(x.detach())
    lo, hi = float(lo), float(hi)  # one synchronising copy for both
    if lo != lo or hi != hi or hi == float("inf") or lo == float("-inf"):
        raise ValueError(f"{name} contains NaN or inf")
    return lo, hi


def _finite_range(name: str, x: torch.Tensor, low: float | None, high: float | None) -> tuple[float, float]:
    lo, hi = _extremes(name, x)
    if low is not None and lo < low:
        raise ValueError(f"{name} must be >= {low}, found {show(lo, x.dtype)}")
    if high is not None and hi > high:
        raise ValueError(f"{name} must be <= {high}, found {show(hi, x.dtype)}")
    return lo, hi


def _check_image(image: object) -> torch.Tensor:
    """The image, clamped to [0, 1] when it overshoots by at most :func:`image_slack` (a new tensor then)."""
    image = _tensor("image", image)
    if image.ndim != 4 or image.shape[1] != 3:
        raise ValueError(f"image must be (B,3,H,W), got shape {tuple(image.shape)}")
    lo, hi = _extremes("image", image)
    slack = image_slack(image.dtype)
    if lo < -slack:
        raise ValueError(f"image must be >= 0.0 (values down to -{slack:g} are clamped), found {show(lo, image.dtype)}")
    if hi > 1.0 + slack:
        raise ValueError(f"image must be <= 1.0 (values up to 1 + {slack:g} are clamped), found {show(hi, image.dtype)}")
    if lo < 0.0 or hi > 1.0:
        image = image.clamp(0.0, 1.0)
    return image


def check_batch(batch: object) -> tuple[dict, tuple[int, int, int]]:
    """Validate a batch dict; returns (batch, (B, H, W)), the batch with its image clamped if needed."""
    if not isinstance(batch, Mapping):
        raise TypeError(f"batch must be a dict of tensors, got {type(batch).__name__}")
    if "image" not in batch:
        raise ValueError(f"batch must contain 'image', got keys {sorted(batch)}")
    image = _check_image(batch["image"])
    b, _, h, w = image.shape
    for key in ("sparse_depth", "depth"):
        if key in batch:
            d = _tensor(key, batch[key])
            if d.shape != (b, 1, h, w):
                raise ValueError(f"{key} must be (B,1,H,W) = {(b, 1, h, w)} to match image, got {tuple(d.shape)}")
            if d.device != image.device:
                raise ValueError(f"{key} is on {d.device} but image is on {image.device}")
            _finite_range(key, d, 0.0, None)
    if "intrinsics" in batch:
        check_intrinsics(batch["intrinsics"], b)
    if image is not batch["image"]:
        batch = {**batch, "image": image}
    return dict(batch) if not isinstance(batch, dict) else batch, (b, h, w)


def check_intrinsics(k: object, b: int | None, name: str = "intrinsics") -> torch.Tensor:
    """(B,3,3) float camera matrices, finite, with the last row ``(0, 0, k22 != 0)`` that every
    affine augmentation keeps (a transposed K or one of zeros is refused, not warped into garbage).
    ``b`` None: any batch size."""
    k = _tensor(name, k)
    if k.ndim != 3 or k.shape[1:] != (3, 3) or (b is not None and k.shape[0] != b):
        want = "(B,3,3)" if b is None else f"(B,3,3) = {(b, 3, 3)}"
        raise ValueError(f"{name} must be {want}, got {tuple(k.shape)}")
    _finite_range(name, k, None, None)
    last = k.detach()[:, 2].to("cpu", torch.float64)
    bad = ((last[:, 0] != 0) | (last[:, 1] != 0) | (last[:, 2] == 0)).nonzero().flatten().tolist()
    if bad:
        raise ValueError(f"{name} of sample {bad[0]} has the last row {last[bad[0]].tolist()}; a camera matrix "
                         "[[fx, s, cx], [0, fy, cy], [0, 0, 1]] has (0, 0, non-zero) there (a transposed K?)")
    return k


def check_extra(batch: Mapping, extra: Mapping[str, str], b: int, size: tuple[int, int]) -> None:
    """The pipeline's ``extra`` keys: present, tensors, (B,C,H,W) or (B,T,C,H,W) at the image's size."""
    for key, kind in extra.items():
        if key not in batch:
            raise ValueError(f"extra key {key!r} ({kind}) is not in the batch, which has {sorted(batch)}")
        x = batch[key]
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"{key} must be a torch.Tensor, got {type(x).__name__}")
        if x.ndim not in (4, 5) or x.shape[0] != b or tuple(x.shape[-2:]) != tuple(size):
            raise ValueError(f"{key} must be (B,C,H,W) or (B,T,C,H,W) with B={b}, H x W = {size[0]}x{size[1]}, "
                             f"got {tuple(x.shape)}")
        if kind == "sparse" and (x.ndim == 5 or x.shape[1] != 1):
            raise ValueError(f"{key}: a sparse map must be (B,1,H,W), got {tuple(x.shape)}")
        if kind != "label":
            _tensor(key, x)
        check_values(key, x, kind)


def check_values(name: str, x: torch.Tensor, kind: str) -> None:
    """The values a tensor of each kind may hold: finite, and >= 0 for depth and sparse maps (a
    negative depth would never win its pixel in the sparse scatter); labels are anything."""
    if kind != "label":
        _finite_range(name, x, 0.0 if kind in ("depth", "sparse") else None, None)

"""Public, stable builders of geometric maps, for :func:`augundo.apply_matrix` and your own code.

Convention (the one place it is written down): pixel (row ``i``, column ``j``) spans
``[j, j+1) x [i, i+1)`` in *continuous pixel coordinates*, so its centre is ``(j + 0.5, i + 0.5)``
and an image of width ``W`` covers ``[0, W)``. A map ``A`` (B,3,3) takes ``(x, y, 1)`` of the
original image to the augmented one; a horizontal flip is ``x -> W - x``. In the normalised
coordinates of ``grid_sample`` (``align_corners=False``, ``u = 2x/W - 1``) the same map is
``N A N^-1``, which does not depend on the resolution. OpenCV / KITTI intrinsics put pixel centres
at integer coordinates, so ``K' = T(-1/2) A T(1/2) K`` (:func:`intrinsics_after`).

Every matrix builder takes per-sample (B,) tensors and returns a (B,3,3) float64 CPU tensor
(:func:`intrinsics_after` returns K' in K's dtype); compose maps with ``@`` (the right-hand one
acts first).

    >>> import torch
    >>> from augundo import geometry
    >>> flip = geometry.hflip(torch.tensor([True, False]), width=8)
    >>> zoom = geometry.scaling(torch.tensor([2.0, 1.0]), size=(4, 8))
    >>> (zoom @ flip)[0]
    tensor([[-2.,  0., 12.],
            [ 0.,  2., -2.],
            [ 0.,  0.,  1.]], dtype=torch.float64)
"""
from __future__ import annotations

import torch

from . import _functional as Fn
from ._checks import check_intrinsics

__all__ = ["about_centre", "hflip", "identity", "intrinsics_after", "rotation", "scaling", "to_normalised",
           "translation", "vflip"]


def _cpu(x: torch.Tensor, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    return torch.as_tensor(x).detach().to("cpu", dtype)


def _per_sample(name: str, x: torch.Tensor, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``x`` as a (B,) CPU tensor of ``dtype``; anything else (a scalar, a (B,1)) is an error."""
    t = _cpu(x, dtype)
    if t.ndim != 1 or t.shape[0] == 0:
        raise ValueError(f"{name} must be a (B,) tensor with one value per sample, got shape {tuple(t.shape)}")
    return t


def _size(size: object) -> tuple[int, int]:
    """``(H, W)``, two positive integers (a TypeError naming the argument otherwise)."""
    if (not isinstance(size, (tuple, list, torch.Size)) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in size)):
        raise TypeError(f"size must be (H, W), two positive integers, got {size!r}")
    return int(size[0]), int(size[1])


def identity(batch: int) -> torch.Tensor:
    """(B,3,3) identities."""
    return Fn.eye(batch)


def translation(tx: torch.Tensor, ty: torch.Tensor) -> torch.Tensor:
    """Shift by ``tx``, ``ty`` (B,) pixels: ``x -> x + tx``."""
    tx, ty = _per_sample("tx", tx), _per_sample("ty", ty)
    if tx.shape != ty.shape:
        raise ValueError(f"tx and ty must have the same shape (B,), got {tuple(tx.shape)} and {tuple(ty.shape)}")
    return Fn.translation(tx, ty)


def about_centre(linear: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """A 2x2 linear map (B,2,2) acting about the image centre ``(W/2, H/2)`` of an (H, W) image."""
    m = _cpu(linear)
    if m.ndim != 3 or m.shape[1:] != (2, 2) or m.shape[0] == 0:
        raise ValueError(f"linear must be a (B,2,2) tensor, got shape {tuple(m.shape)}")
    return Fn.about_centre(m, _size(size))


def scaling(scale: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Zoom by ``scale`` (B,) about the image centre (> 1 zooms in); the output keeps the size."""
    s = _per_sample("scale", scale)
    return Fn.about_centre(s[:, None, None] * torch.eye(2, dtype=torch.float64), _size(size))


def rotation(degrees: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Rotate by ``degrees`` (B,) about the image centre, counter-clockwise as displayed."""
    a = torch.deg2rad(_per_sample("degrees", degrees))
    c, s = torch.cos(a), torch.sin(a)
    return Fn.about_centre(torch.stack([torch.stack([c, s], -1), torch.stack([-s, c], -1)], -2), _size(size))


def _flip(applied: torch.Tensor, extent: int, axis: int) -> torch.Tensor:
    on = _per_sample("applied", applied, torch.bool)
    m = Fn.eye(on.shape[0])
    m[:, axis, axis] = torch.where(on, -1.0, 1.0)
    m[:, axis, 2] = torch.where(on, float(extent), 0.0)
    return m


def hflip(applied: torch.Tensor, width: int) -> torch.Tensor:
    """``x -> W - x`` where ``applied`` (B,) bool is True (exact: an index op when applied)."""
    return _flip(applied, width, 0)


def vflip(applied: torch.Tensor, height: int) -> torch.Tensor:
    """``y -> H - y`` where ``applied`` (B,) bool is True."""
    return _flip(applied, height, 1)


def to_normalised(matrix: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``N A N^-1``: the map in ``grid_sample`` coordinates (align_corners=False), resolution-free."""
    return Fn.normalise_matrix(_cpu(matrix), _size(size))


@Fn.no_autocast
def intrinsics_after(matrix: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """OpenCV-convention intrinsics of the image seen through ``matrix``: ``T(-1/2) A T(1/2) K``.

    Args:
        matrix: (B,3,3) original -> augmented continuous pixel map (one per sample of ``intrinsics``).
        intrinsics: (B,3,3) float, finite, last row ``(0, 0, non-zero)``.

    Returns a new (B,3,3) tensor with ``intrinsics``' dtype and device (float16 and bfloat16 are
    computed in float32 and rounded once). A flip gives ``fx' = -fx, cx' = W - 1 - cx``; a
    rotation gives a K that is not upper-triangular.
    """
    k = check_intrinsics(intrinsics, None)
    m = _cpu(matrix)
    if m.ndim != 3 or m.shape[1:] != (3, 3) or m.shape[0] != k.shape[0]:
        raise ValueError(f"matrix must be (B,3,3) with B = {k.shape[0]}, one per sample of intrinsics, "
                         f"got {tuple(m.shape)}")
    if not bool(torch.isfinite(m).all()):
        raise ValueError("matrix contains NaN or inf")
    return Fn.intrinsics_after(m, k)

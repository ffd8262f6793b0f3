"""Pure, batched kernels: colour matrices, patch masks, point scatter, warps.

Nothing here draws random numbers or keeps state; the transforms in
:mod:`augundo.transforms` sample parameters and the :class:`~augundo.Pipeline` calls these.

Coordinate convention (the one place it is written down): pixel (row ``i``, column ``j``)
spans ``[j, j+1) x [i, i+1)`` in *continuous pixel coordinates*, so its centre is
``(j + 0.5, i + 0.5)`` and an image of width ``W`` covers ``[0, W)``. A horizontal flip is
``x -> W - x``. Geometric matrices ``A`` (B,3,3) map continuous coordinates ``(x, y, 1)`` of
the original image to the augmented one. In the *normalised* coordinates of
``torch.nn.functional.grid_sample`` with ``align_corners=False`` (``u = 2x/W - 1``) the same
map is ``N A N^-1``, which does not depend on the resolution: that is why one record undoes
every scale of a multi-scale decoder.

OpenCV / KITTI intrinsics put pixel centres at integer coordinates, ``x_cv = x - 0.5``, so
``K' = T(-1/2) A T(1/2) K`` with ``T(t)`` a shift by ``t`` in x and y.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

# ITU-R 601 luma weights, as torchvision's rgb_to_grayscale.
GRAY_WEIGHTS = (0.299, 0.587, 0.114)
# RGB -> YIQ; hue is a rotation of the (I, Q) chroma plane.
_RGB_TO_YIQ = (
    (0.299, 0.587, 0.114),
    (0.595716, -0.274453, -0.321263),
    (0.211456, -0.522591, 0.311135),
)


# --------------------------------------------------------------------------- matrices


def eye(batch: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """A batch of 3x3 identities, shape (B,3,3)."""
    return torch.eye(3, dtype=dtype).expand(batch, 3, 3).clone()


def translation(tx: torch.Tensor, ty: torch.Tensor) -> torch.Tensor:
    """Translation matrices (B,3,3) from per-sample shifts tx, ty (B,) in pixels."""
    m = eye(tx.shape[0], tx.dtype)
    m[:, 0, 2] = tx
    m[:, 1, 2] = ty
    return m


def about_centre(linear: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``T(c) L T(-c)``: a 2x2 linear map (B,2,2) acting about the image centre, as (B,3,3)."""
    h, w = size
    m = eye(linear.shape[0], linear.dtype)
    m[:, :2, :2] = linear
    c = linear.new_tensor([w / 2.0, h / 2.0])
    m[:, :2, 2] = c - linear @ c
    return m


def normaliser(size: tuple[int, int], dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``N`` (3,3): continuous pixel coordinates -> grid_sample coordinates (align_corners=False)."""
    h, w = size
    return torch.tensor([[2.0 / w, 0.0, -1.0], [0.0, 2.0 / h, -1.0], [0.0, 0.0, 1.0]], dtype=dtype)


def normalise_matrix(matrix: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``N A N^-1`` (B,3,3): the map in resolution-free normalised coordinates."""
    n = normaliser(size, matrix.dtype)
    return n @ matrix @ torch.linalg.inv(n)


def intrinsics_after(matrix: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Exact OpenCV-convention intrinsics of the augmented image, ``T(-1/2) A T(1/2) K``.

    Args:
        matrix: (B,3,3) original -> augmented continuous pixel map.
        intrinsics: (B,3,3) original intrinsics, pixel centres at integer coordinates.

    Returns:
        (B,3,3) new tensor, same dtype and device as ``intrinsics``. A flip gives
        ``fx' = -fx, cx' = W - 1 - cx``; a rotation gives a K that is not upper-triangular.
    """
    shift = torch.eye(3, dtype=torch.float64)
    shift[:2, 2] = 0.5
    unshift = torch.linalg.inv(shift)
    tat = (unshift @ matrix.to(torch.float64) @ shift).to(intrinsics.device, intrinsics.dtype)  # small, CPU-built
    return tat @ intrinsics  # on K's device, no host sync; differentiable in K


@dataclass(frozen=True)
class ExactGroups:
    """Which samples of a batch are exact index ops (identity / flips) and which need a warp.

    Each field is a Python list of sample indices. Computed on the CPU from the matrices, so
    choosing a code path never synchronises with the device.
    """

    identity: list[int]
    hflip: list[int]
    vflip: list[int]
    hvflip: list[int]
    general: list[int]

    @staticmethod
    def from_matrix(matrix: torch.Tensor, size: tuple[int, int], tol: float = 1e-9) -> "ExactGroups":
        """Classify each sample's (3,3) matrix; flips must map ``x -> W - x`` / ``y -> H - y``."""
        h, w = size
        a = matrix.detach().to("cpu", torch.float64)
        sx, sy = a[:, 0, 0], a[:, 1, 1]
        off_diag_zero = (a[:, 0, 1].abs() < tol) & (a[:, 1, 0].abs() < tol)
        unit = ((sx.abs() - 1).abs() < tol) & ((sy.abs() - 1).abs() < tol)
        tx_ok = (a[:, 0, 2] - torch.where(sx < 0, float(w), 0.0)).abs() < tol * max(w, 1)
        ty_ok = (a[:, 1, 2] - torch.where(sy < 0, float(h), 0.0)).abs() < tol * max(h, 1)
        exact = (off_diag_zero & unit & tx_ok & ty_ok).tolist()
        groups: dict[str, list[int]] = {k: [] for k in ("identity", "hflip", "vflip", "hvflip", "general")}
        for b, (ok, fx, fy) in enumerate(zip(exact, (sx < 0).tolist(), (sy < 0).tolist())):
            key = "general" if not ok else ("hvflip" if fx and fy else "hflip" if fx else "vflip" if fy else "identity")
            groups[key].append(b)
        return ExactGroups(**groups)

    @property
    def all_identity(self) -> bool:
        return not (self.hflip or self.vflip or self.hvflip or self.general)


# --------------------------------------------------------------------------- warps


def _grid_terms(theta: torch.Tensor, size: tuple[int, int], dtype: torch.dtype, device: torch.device,
                row_coefficient: bool = False):
    """Per plane k: the row term ``a_k u`` (B,1,w) and column term ``b_k v + c_k`` (B,h,1).

    An affine grid is ``x_src = a u + b v + c``: a row term plus a column term, so it is built
    by broadcasting two small tensors instead of a (B, h*w, 3) x (B, 3, 2) product.
    With ``row_coefficient`` the first element is ``a_k`` itself, (B,1,1).
    """
    h, w = size
    t = theta[:, :2, :].to(device, dtype)
    u = (torch.arange(w, device=device, dtype=dtype) * 2 + 1) / w - 1
    v = (torch.arange(h, device=device, dtype=dtype) * 2 + 1) / h - 1
    return [(t[:, k, 0, None, None] if row_coefficient else t[:, k, 0, None, None] * u,
             t[:, k, 1, None, None] * v[:, None] + t[:, k, 2, None, None]) for k in range(2)]


def inside_mask(theta: torch.Tensor, size: tuple[int, int], device: torch.device) -> torch.Tensor:
    """(B,1,h,w) bool: where the grid of ``theta`` lies inside [-1, 1]^2 (the input's extent).

    Each plane is ``a u + c(v)``, affine in the column coordinate u, so on every row the inside
    points form one interval of u: ``lo(v) <= u <= hi(v)``. The mask is two comparisons against
    per-row bounds instead of evaluating and testing both planes at every pixel. Computed in
    float64, so it agrees with the float32 grid up to rounding at the very edge, where border
    padding makes the sample the edge pixel anyway.
    """
    h, w = size
    u = (torch.arange(w, device=device, dtype=torch.float64) * 2 + 1) / w - 1
    lo = torch.full((theta.shape[0], h, 1), -torch.inf, dtype=torch.float64, device=device)
    hi = torch.full_like(lo, torch.inf)
    for (a, col) in _grid_terms(theta, size, torch.float64, device, row_coefficient=True):
        a = a.expand_as(col)  # (B,h,1)
        safe = torch.where(a == 0, 1.0, a)
        left, right = (-1 - col) / safe, (1 - col) / safe
        lo_k = torch.where(a > 0, left, torch.where(a < 0, right, torch.where(col.abs() <= 1, -torch.inf, torch.inf)))
        hi_k = torch.where(a > 0, right, torch.where(a < 0, left, torch.where(col.abs() <= 1, torch.inf, -torch.inf)))
        lo, hi = torch.maximum(lo, lo_k), torch.minimum(hi, hi_k)
    return ((u >= lo) & (u <= hi)).unsqueeze(1)


def affine_grid(theta: torch.Tensor, size: tuple[int, int], dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Separable equivalent of ``F.affine_grid(theta, (B,C,h,w), align_corners=False)``.

    Each plane is written straight into the (B,h,w,2) grid (no stacking copy).

    Args:
        theta: (B,2,3) or (B,3,3) map from output to input normalised coordinates.
        size: (h, w) of the grid.

    Returns:
        (B,h,w,2) grid of ``dtype`` on ``device``.
    """
    h, w = size
    grid = torch.empty(theta.shape[0], h, w, 2, device=device, dtype=dtype)
    for k, (row, col) in enumerate(_grid_terms(theta, size, dtype, device)):
        torch.add(row, col, out=grid[..., k])
    return grid


def _flip(x: torch.Tensor, key: str) -> torch.Tensor:
    if key == "hflip":
        return x.flip(-1)
    if key == "vflip":
        return x.flip(-2)
    if key == "hvflip":
        return x.flip(-2, -1)
    return x


def warp_with_valid(
    x: torch.Tensor,
    theta: torch.Tensor,
    groups: ExactGroups,
    mode: str = "bilinear",
    padding_mode: str = "zeros",
    need_valid: bool = True,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Resample each sample of ``x`` once: index ops for identity/flips, ``grid_sample`` otherwise.

    Args:
        x: (B,C,h,w) float tensor.
        theta: (B,3,3) map from output to input normalised coordinates.
        groups: the exact/general split of the batch (from the forward matrix).
        mode: ``"bilinear"`` or ``"nearest"`` for the general samples.
        padding_mode: ``grid_sample`` padding for the general samples.
        need_valid: compute the mask (else ``valid`` is None).

    Returns:
        ``(out, valid)``: (B,C,h,w) new tensor (gradients flow to ``x``) and (B,1,h,w) bool,
        True where the sampled point lies inside the input (always True for exact samples).
    """
    b, _, h, w = x.shape
    dev = x.device
    general = groups.general
    exact = [(key, getattr(groups, key)) for key in ("identity", "hflip", "vflip", "hvflip") if getattr(groups, key)]
    if not general:
        if len(exact) == 1:  # one exact op for the whole batch
            out = _flip(x, exact[0][0])
            out = out.clone() if out is x else out
        else:
            out = x.new_empty(x.shape)
            for key, idx in exact:
                ix = torch.as_tensor(idx, device=dev)
                out.index_copy_(0, ix, _flip(x[ix], key))
        return out, torch.ones(b, 1, h, w, dtype=torch.bool, device=dev) if need_valid else None
    # General samples need grid_sample. When they are the majority, warp the whole batch and
    # overwrite the few exact samples (cheaper than gathering and scattering the many).
    whole = 2 * len(general) >= b
    sub_idx = list(range(b)) if whole else general
    ix = torch.as_tensor(sub_idx, device=dev)
    sub = x if len(sub_idx) == b else x[ix]
    th = theta if len(sub_idx) == b else theta[sub_idx]
    grid = affine_grid(th, (h, w), x.dtype, dev)
    inside = inside_mask(th, (h, w), dev) if need_valid else None
    warped = F.grid_sample(sub, grid, mode=mode, padding_mode=padding_mode, align_corners=False)
    if whole:
        out, valid = warped, inside
    else:
        out = x.new_empty(x.shape).index_copy_(0, ix, warped)
        valid = None
        if need_valid:
            valid = torch.ones(b, 1, h, w, dtype=torch.bool, device=dev).index_copy_(0, ix, inside)
    for key, idx in exact:  # in place on fresh tensors; grid_sample's backward does not need its output
        ex = torch.as_tensor(idx, device=dev)
        out.index_copy_(0, ex, _flip(x[ex], key))
        if valid is not None:
            valid[ex] = True
    return out, valid


def warp(
    x: torch.Tensor,
    theta: torch.Tensor,
    groups: ExactGroups,
    mode: str = "bilinear",
    padding_mode: str = "zeros",
) -> torch.Tensor:
    """:func:`warp_with_valid` without the mask."""
    return warp_with_valid(x, theta, groups, mode, padding_mode, need_valid=False)[0]


# --------------------------------------------------------------------------- colour


def gray_weights(dtype: torch.dtype = torch.float64) -> torch.Tensor:
    return torch.tensor(GRAY_WEIGHTS, dtype=dtype)


def saturation_matrix(factor: torch.Tensor) -> torch.Tensor:
    """``s I + (1 - s) 1 w^T`` (B,3,3): blend with the luma, as torchvision's adjust_saturation."""
    w = gray_weights(factor.dtype)
    s = factor[:, None, None]
    return s * torch.eye(3, dtype=factor.dtype) + (1 - s) * torch.ones(3, 1, dtype=factor.dtype) * w


def hue_matrix(shift: torch.Tensor) -> torch.Tensor:
    """Rotate chroma by ``2 pi shift`` in YIQ (B,3,3). Linear, so it fuses with the other colour ops.

    torchvision's adjust_hue shifts H in HSV, which is not linear; the YIQ rotation keeps luma
    and saturation and is the usual linear stand-in (as in kornia's and DALI's hue matrices).
    The direction matches HSV's: a positive shift of 1/3 takes red towards green. In the (I, Q)
    plane HSV hue runs clockwise, hence the minus sign.
    """
    t = torch.tensor(_RGB_TO_YIQ, dtype=shift.dtype)
    ang = -2 * math.pi * shift
    rot = eye(shift.shape[0], shift.dtype)
    rot[:, 1, 1], rot[:, 1, 2] = torch.cos(ang), -torch.sin(ang)
    rot[:, 2, 1], rot[:, 2, 2] = torch.sin(ang), torch.cos(ang)
    return torch.linalg.inv(t) @ rot @ t


def apply_colour(image: torch.Tensor, matrix: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """``clamp(M x + o, 0, 1)`` per pixel, one batched matrix product.

    Args:
        image: (B,3,H,W) float.
        matrix: (B,3,3); offset: (B,3).

    Returns:
        (B,3,H,W) new tensor in [0, 1].
    """
    b, c, h, w = image.shape
    m = matrix.to(image.device, image.dtype)
    o = offset.to(image.device, image.dtype)
    out = torch.baddbmm(o[:, :, None], m, image.reshape(b, c, h * w))
    return out.clamp_(0.0, 1.0).view(b, c, h, w)


# --------------------------------------------------------------------------- occlusion


def patch_pixels(centres: torch.Tensor, size: tuple[int, int], patch: int) -> torch.Tensor:
    """Flat pixel indices (M, patch*patch) of the ``patch x patch`` square around each centre.

    Scatters the patch offsets of each centre instead of dilating a seed map with a max-pool
    (which would touch every pixel ``patch**2`` times). Offsets that fall outside the image are
    replaced by the centre itself (removed anyway), so no boolean compaction is needed.

    Args:
        centres: (M,) int64 flat pixel indices ``i*W + j``.
        size: (H, W).
        patch: odd side length.
    """
    h, w = size
    d = torch.arange(-(patch // 2), patch - patch // 2, device=centres.device)
    ci, cj = centres // w, centres % w
    row_ok = ((ci[:, None] + d) >= 0) & ((ci[:, None] + d) < h)  # (M,P): separable bounds
    col_ok = ((cj[:, None] + d) >= 0) & ((cj[:, None] + d) < w)
    ok = (row_ok[:, :, None] & col_ok[:, None, :]).reshape(-1, patch * patch)
    pixel = centres[:, None] + (d[:, None] * w + d).reshape(1, -1)
    return torch.where(ok, pixel, centres[:, None])


_MIX1 = -4658895280553007687  # 0xbf58476d1ce4e5b9 as int64 (splitmix64 constants)
_MIX2 = -7723592293110705685  # 0x94d049bb133111eb


def hash_uniform(keys: torch.Tensor, seed: int) -> torch.Tensor:
    """Uniform [0, 1) float32 values that depend only on (``seed``, each key): a splitmix64 mix.

    Used where each element needs its own random number independent of how many other elements
    there are (e.g. one per sparse point, keyed by its pixel), so samples stay independent.

    Args:
        keys: int64 tensor of any shape.
        seed: int.
    """
    def shr(x: torch.Tensor, k: int) -> torch.Tensor:  # logical shift (torch's >> is arithmetic)
        return (x >> k) & ((1 << (64 - k)) - 1)

    z = keys.to(torch.int64) + (int(seed) * 0x9E3779B9 + 0x632BE5AB) % (1 << 61)
    z = (z ^ shr(z, 30)) * _MIX1  # int64 multiply wraps: that is the mix
    z = (z ^ shr(z, 27)) * _MIX2
    z = z ^ shr(z, 31)
    return shr(z, 40).to(torch.float32) / float(1 << 24)


@dataclass(frozen=True)
class Points:
    """Sparse points of a (B,1,H,W) map, each (N,): flat index in the map, sample, row, column
    (int64) and value."""

    flat: torch.Tensor
    b: torch.Tensor
    i: torch.Tensor
    j: torch.Tensor
    z: torch.Tensor

    @staticmethod
    def from_map(sparse: torch.Tensor) -> "Points":
        _, _, h, w = sparse.shape
        values = sparse.reshape(-1)
        idx = values.nonzero().squeeze(1)
        return Points(idx, idx // (h * w), (idx // w) % h, idx % w, values[idx])


def scatter_points(
    points: Points,
    matrix: torch.Tensor,
    shape: tuple[int, int, int, int],
    value_scale: torch.Tensor | None = None,
    keep: torch.Tensor | None = None,
) -> torch.Tensor:
    """Move sparse points through ``A`` without interpolation (nearest-wins z-buffer).

    Each point goes to the pixel containing ``A (j + 0.5, i + 0.5)``; points leaving the view
    are dropped; when several land on one pixel the smallest depth wins
    (``scatter_reduce(..., "amin")``).

    Args:
        points: the points to move.
        matrix: (B,3,3) original -> augmented map.
        shape: (B,1,H,W) of the output.
        value_scale: optional (B,) divisor of the values (depth scaling under a zoom).
        keep: optional (N,) bool, the points to keep (point removal).

    Returns:
        (B,1,H,W) map, 0 where no point; same dtype and device as ``points.z``.
    """
    b, c, h, w = shape
    dev = points.z.device
    # float32 is exact for flips (x + 0.5 and W - x are representable) and ample otherwise
    coef = matrix[:, :2, :].reshape(b, 6).to(dev, torch.float32)[points.b]  # (N,6)
    x = points.j.to(torch.float32).add_(0.5)
    y = points.i.to(torch.float32).add_(0.5)
    xd = torch.addcmul(coef[:, 2], coef[:, 0], x).addcmul_(coef[:, 1], y)
    yd = torch.addcmul(coef[:, 5], coef[:, 3], x).addcmul_(coef[:, 4], y)
    inside = (xd >= 0) & (xd < w) & (yd >= 0) & (yd < h)
    if keep is not None:
        inside &= keep
    # points that leave the view (or are removed) go to one extra dump slot: no compaction pass
    dump = b * c * h * w
    dest = torch.where(inside, points.b * (h * w) + yd.long() * w + xd.long(), dump)  # coords >= 0: trunc == floor
    z = points.z if value_scale is None else points.z / value_scale.to(dev, points.z.dtype)[points.b]
    out = torch.zeros(dump + 1, dtype=points.z.dtype, device=dev)
    out.scatter_reduce_(0, dest, z, reduce="amin", include_self=False)
    return out[:dump].view(b, c, h, w)

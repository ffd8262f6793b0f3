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

import contextlib
import functools
from dataclasses import dataclass

import torch
import torch.nn.functional as F

_AUTOCAST_DEVICES = ("cpu", "cuda", "xpu", "mps")


def no_autocast(fn):
    """``fn`` with autocast off on every device where it is on: under ``torch.autocast`` (mixed
    precision, e.g. Lightning's ``precision="bf16-mixed"``) matrix products and means would run in
    bfloat16/float16, so K' came back rounded to bfloat16 and a colour op met tensors of two dtypes.
    The library computes in its inputs' dtypes (float32 for float16/bfloat16), as without autocast."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        on = [d for d in _AUTOCAST_DEVICES if torch.is_autocast_enabled(d)]
        if not on:
            return fn(*args, **kwargs)
        with contextlib.ExitStack() as stack:
            for d in on:
                stack.enter_context(torch.autocast(d, enabled=False))
            return fn(*args, **kwargs)
    return wrapper

# The luma weights of torchvision's rgb_to_grayscale (0.2989, not ITU-R 601's 0.299: torchvision's
# adjust_contrast and adjust_saturation, which the released AugUndo code calls, use these).
GRAY_WEIGHTS = (0.2989, 0.587, 0.114)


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
        (B,3,3) new tensor, same dtype and device as ``intrinsics`` (float16 and bfloat16 K are
        computed in float32 and rounded once, as images are). A flip gives
        ``fx' = -fx, cx' = W - 1 - cx``; a rotation gives a K that is not upper-triangular.
    """
    k = _compute(intrinsics)
    return (_opencv(matrix).to(k.dtype).to(k.device) @ k).to(intrinsics.dtype)  # on K's device, no sync


def _compute(x: torch.Tensor) -> torch.Tensor:
    """``x`` in the dtype to compute in: float32 for float16/bfloat16 (one rounding at the end)."""
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def _opencv(matrix: torch.Tensor) -> torch.Tensor:
    """``T(-1/2) A T(1/2)``: the map in OpenCV pixel coordinates (centres at integers), float64 CPU."""
    shift = torch.eye(3, dtype=torch.float64)
    shift[:2, 2] = 0.5
    return torch.linalg.inv(shift) @ matrix.detach().to("cpu", torch.float64) @ shift


def intrinsics_after_camera_zoom(matrix: torch.Tensor, zoom: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Intrinsics when the zoom ``s`` of ``A`` is modelled as camera motion (depth divided by ``s``).

    ``A_cv = T(-1/2) A T(1/2) = M Z`` with ``Z`` the zoom by ``s`` about the principal point
    ``c = (K_02, K_12) / K_22``; returns ``M K = A_cv Z^-1 K``. Then for every pixel ``x`` with
    depth ``d`` and ray ``r = K^-1 x``, the augmented pixel ``A_cv x`` with depth ``d / s``
    back-projects through ``K'`` to ``(d / s) (s r + (1 - s) e3) = (X, Y, Z / s)``.

    Args:
        matrix: (B,3,3) original -> augmented continuous pixel map.
        zoom: (B,) float64 ``s = sqrt(|det A|)``.
        intrinsics: (B,3,3).

    Returns:
        (B,3,3) new tensor, dtype and device of ``intrinsics``.
    """
    k = _compute(intrinsics)
    inv_s = (1.0 / zoom).to(k.dtype).to(k.device)[:, None]  # (B,1)
    centre = k[:, :2, 2] / k[:, 2, 2:3]  # (B,2) principal point, OpenCV pixels
    z_inv = torch.eye(3, dtype=k.dtype, device=k.device).repeat(k.shape[0], 1, 1)
    z_inv[:, :2, :2] = z_inv[:, :2, :2] * inv_s[:, :, None]
    z_inv[:, :2, 2] = (1 - inv_s) * centre
    return (_opencv(matrix).to(k.dtype).to(k.device) @ z_inv @ k).to(intrinsics.dtype)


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
    t = theta[:, :2, :].to(dtype).to(device)  # cast on the CPU: devices without float64 never see it
    u = (torch.arange(w, device=device, dtype=dtype) * 2 + 1) / w - 1
    v = (torch.arange(h, device=device, dtype=dtype) * 2 + 1) / h - 1
    return [(t[:, k, 0, None, None] if row_coefficient else t[:, k, 0, None, None] * u,
             t[:, k, 1, None, None] * v[:, None] + t[:, k, 2, None, None]) for k in range(2)]


def inside_mask(theta: torch.Tensor, size: tuple[int, int], device: torch.device) -> torch.Tensor:
    """(B,1,h,w) bool: where the grid of ``theta`` lies inside [-1, 1]^2 (the input's extent).

    Each plane is ``a u + c(v)``, affine in the column coordinate u, so on every row the inside
    points form one interval of u: ``lo(v) <= u <= hi(v)``, i.e. one interval of column indices.
    The bounds are computed on the CPU in float64 and turned into integer columns, so the mask is
    two integer comparisons per pixel on the device, exact on devices without float64 too. At the
    very edge it may differ from the float32 grid by rounding, where border padding makes the
    sample the edge pixel anyway.
    """
    h, w = size
    lo = torch.full((theta.shape[0], h, 1), -torch.inf, dtype=torch.float64)
    hi = torch.full_like(lo, torch.inf)
    for (a, col) in _grid_terms(theta.detach().to("cpu"), size, torch.float64, torch.device("cpu"), row_coefficient=True):
        a = a.expand_as(col)  # (B,h,1)
        safe = torch.where(a == 0, 1.0, a)
        left, right = (-1 - col) / safe, (1 - col) / safe
        lo_k = torch.where(a > 0, left, torch.where(a < 0, right, torch.where(col.abs() <= 1, -torch.inf, torch.inf)))
        hi_k = torch.where(a > 0, right, torch.where(a < 0, left, torch.where(col.abs() <= 1, torch.inf, -torch.inf)))
        lo, hi = torch.maximum(lo, lo_k), torch.minimum(hi, hi_k)
    # column j has u_j = (2j + 1)/w - 1, so u_j >= lo  <=>  j >= (w (lo + 1) - 1) / 2
    first = ((w * (lo + 1) - 1) / 2).ceil().clamp(0, w)
    last = ((w * (hi + 1) - 1) / 2).floor().clamp(-1, w - 1)
    first = torch.where(lo > hi, float(w), first).to(torch.int32).to(device)
    last = last.to(torch.int32).to(device)
    j = torch.arange(w, dtype=torch.int32, device=device)
    # first <= j <= last  <=>  (j - first) | (last - j) has no sign bit; |values| <= w, no overflow.
    # One arithmetic pass and one cast instead of two broadcast comparisons: 0.41 vs 1.02 ms at
    # 8x192x640 (Zen 3, 2 threads).
    signs = (j - first).bitwise_or_(last - j).bitwise_right_shift_(31)  # -1 outside, 0 inside
    return signs.add_(1).to(torch.bool).unsqueeze(1)


def affine_grid(theta: torch.Tensor, size: tuple[int, int], dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Separable equivalent of ``F.affine_grid(theta, (B,C,h,w), align_corners=False)``.

    Each plane is written contiguously into a (2,B,h,w) buffer and the grid is its (B,h,w,2)
    view: ``grid_sample`` reads the strided view as fast as a packed grid, and the planes are written
    without a stride (one more grid + ``grid_sample`` of 8x1x192x640 in 2.72 against 3.15 ms, Zen 3,
    2 threads; the same numbers bit for bit).

    Args:
        theta: (B,2,3) or (B,3,3) map from output to input normalised coordinates.
        size: (h, w) of the grid.

    Returns:
        (B,h,w,2) grid of ``dtype`` on ``device`` (a permuted view, not contiguous).
    """
    h, w = size
    planes = torch.empty(2, theta.shape[0], h, w, device=device, dtype=dtype)
    for k, (row, col) in enumerate(_grid_terms(theta, size, dtype, device)):
        torch.add(row, col, out=planes[k])
    return planes.permute(1, 2, 3, 0)


def _flip(x: torch.Tensor, key: str) -> torch.Tensor:
    if key == "hflip":
        return x.flip(-1)
    if key == "vflip":
        return x.flip(-2)
    if key == "hvflip":
        return x.flip(-2, -1)
    return x


WHOLE_FRACTION = 0.75  # measured: warping an exact sample costs about three gathers + scatters of one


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
                _put(out, idx, _flip(_take(x, idx), key))
        return out, torch.ones(b, 1, h, w, dtype=torch.bool, device=dev) if need_valid else None
    # General samples need grid_sample. When at least WHOLE_FRACTION of the batch is general, the
    # whole batch is warped and the few exact samples overwritten; otherwise only the general
    # samples are gathered and warped.
    whole = len(general) >= WHOLE_FRACTION * b
    sub = x if whole else _take(x, general)
    th = theta if whole else theta[general]
    grid = affine_grid(th, (h, w), x.dtype, dev)
    inside = inside_mask(th, (h, w), dev) if need_valid else None
    warped = F.grid_sample(sub, grid, mode=mode, padding_mode=padding_mode, align_corners=False)
    if whole:
        out, valid = warped, inside
    else:
        out = _put(x.new_empty(x.shape), general, warped)
        valid = None
        if need_valid:
            valid = _put(torch.ones(b, 1, h, w, dtype=torch.bool, device=dev), general, inside)
    for key, idx in exact:  # in place on fresh tensors; grid_sample's backward does not need its output
        _put(out, idx, _flip(_take(x, idx), key))
        if valid is not None:
            for start, stop in runs(idx):
                valid[start:stop] = True
    return out, valid


def runs(indices: list[int]) -> list[tuple[int, int]]:
    """Sorted indices as half-open runs of consecutive values: [0, 2, 3, 5] -> [(0,1), (2,4), (5,6)]."""
    out: list[tuple[int, int]] = []
    for i in indices:
        if out and out[-1][1] == i:
            out[-1] = (out[-1][0], i + 1)
        else:
            out.append((i, i + 1))
    return out


def _take(x: torch.Tensor, idx: list[int]) -> torch.Tensor:
    """``x[idx]`` along the batch: a view when ``idx`` is one run, else one ``index_select``."""
    r = runs(idx)
    if len(r) == 1:
        return x[r[0][0]:r[0][1]]
    return x.index_select(0, torch.as_tensor(idx, device=x.device))


def _put(out: torch.Tensor, idx: list[int], src: torch.Tensor) -> torch.Tensor:
    """``out[idx] = src`` along the batch, one slice copy per run (memcpy speed; index_copy_ on the
    CPU is several times slower)."""
    k = 0
    for start, stop in runs(idx):
        out[start:stop].copy_(src[k:k + stop - start])
        k += stop - start
    return out


def warp(
    x: torch.Tensor,
    theta: torch.Tensor,
    groups: ExactGroups,
    mode: str = "bilinear",
    padding_mode: str = "zeros",
) -> torch.Tensor:
    """:func:`warp_with_valid` without the mask."""
    return warp_with_valid(x, theta, groups, mode, padding_mode, need_valid=False)[0]


_SIGNED_VIEW = {torch.uint32: torch.int32, torch.uint64: torch.int64}  # (narrower labels go through float32)


def warp_nearest_exact(x: torch.Tensor, theta: torch.Tensor, groups: ExactGroups) -> torch.Tensor:
    """Nearest resampling of an integer tensor of any width, value for value (zero outside).

    Each output pixel's source pixel comes from warping a map of pixel numbers (1 .. h*w, 0 for
    outside; float32 holds them exactly below 2**24 pixels, float64 above), so every sample takes
    the same pixel as a float map would; the values are then gathered bit for bit (unsigned dtypes,
    which ``gather`` does not take on the CPU, through their signed views). A cast to float would
    round values above 2**24 (float32) or 2**53 (float64).

    Args:
        x: (B,C,h,w) tensor of an integer dtype.
        theta, groups: as for :func:`warp_with_valid`.
    """
    b, c, h, w = x.shape
    n = h * w
    kind = torch.float32 if n < 2 ** 24 else torch.float64
    numbers = torch.arange(1, n + 1, dtype=kind, device=x.device).view(1, 1, h, w).expand(b, 1, h, w).contiguous()
    src = warp(numbers, theta, groups, mode="nearest", padding_mode="zeros").to(torch.int64).view(b, 1, n)
    bits = x.view(_SIGNED_VIEW[x.dtype]) if x.dtype in _SIGNED_VIEW else x
    picked = torch.gather(bits.reshape(b, c, n), 2, (src - 1).clamp_(min=0).expand(b, c, n))
    picked = torch.where(src == 0, torch.zeros((), dtype=picked.dtype, device=picked.device), picked)
    return picked.view(b, c, h, w).view(x.dtype)


# --------------------------------------------------------------------------- colour
#
# Each colour op is torchvision's definition (``torchvision.transforms.functional.adjust_*`` on a
# float image), applied in sequence and clamped to [0, 1] after every op, batched with one value
# per sample. Every kernel writes into ``image`` (the caller owns it) and returns it.


def per_sample(value: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(B,) CPU float64 -> (B,1,1,1) in ``like``'s dtype on its device (cast on the CPU first, so
    devices without float64 never see it)."""
    return value.to(like.dtype).to(like.device)[:, None, None, None]


def gray_weights(dtype: torch.dtype = torch.float64) -> torch.Tensor:
    return torch.tensor(GRAY_WEIGHTS, dtype=dtype)


def _clamp_(image: torch.Tensor, factor: torch.Tensor, low: bool = True) -> torch.Tensor:
    """Clamp to [0, 1] unless no value can leave it: a blend of values in [0, 1] with weight
    ``factor <= 1`` stays in [0, 1] (and a product with ``f <= 1`` below 1), so skipping the
    clamp then gives the same numbers for one pass less."""
    if bool((factor <= 1.0).all()):
        return image
    return image.clamp_(0.0, 1.0) if low else image.clamp_(max=1.0)  # (tracked: on a kernel's new tensor)


def tracked(image: torch.Tensor) -> bool:
    """Does autograd record ops on ``image``? Then the colour kernels work out of place (autograd
    refuses ``out=``, and the hue's max and min save their input) and return a new tensor, and
    :class:`~augundo.transforms.ColourTransform` gathers and scatters out of place: slower, the same
    formulas (float rounding)."""
    return image.requires_grad and torch.is_grad_enabled()


def _blend_(image: torch.Tensor, target: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """``clamp(lerp(target, image, factor), 0, 1)`` into ``image``: one fused ``lerp`` pass."""
    weight = per_sample(factor, image)
    blend = torch.lerp(target, image, weight) if tracked(image) else torch.lerp(target, image, weight, out=image)
    return _clamp_(blend, factor)


def brightness_(image: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """``clamp(f x, 0, 1)`` (adjust_brightness). ``factor`` (B,) >= 0; image in [0, 1], so only the
    upper bound can be crossed."""
    f = per_sample(factor, image)
    return _clamp_(image * f if tracked(image) else image.mul_(f), factor, low=False)


def contrast_(image: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """``clamp(c x + (1 - c) mean(gray(x)), 0, 1)`` (adjust_contrast): the mean luma of each image
    as it is at this point of the chain. ``factor`` (B,) >= 0. One fused ``lerp`` pass."""
    mean = image.mean(dim=(2, 3)) @ gray_weights(image.dtype).to(image.device)  # (B,) = mean of gray
    target = mean[:, None, None, None].expand_as(image)
    return _blend_(image, target, factor)


def saturation_(image: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """``clamp(s x + (1 - s) gray(x), 0, 1)`` (adjust_saturation). ``factor`` (B,) >= 0; 0 gives grey."""
    r, g, b = image.unbind(1)
    gray = (r * GRAY_WEIGHTS[0]).add_(g, alpha=GRAY_WEIGHTS[1]).add_(b, alpha=GRAY_WEIGHTS[2])  # rgb_to_grayscale
    target = gray.unsqueeze(1).expand_as(image)
    return _blend_(image, target, factor)


# Elements per plane in one block of the hue kernel (all samples of the block together): its ~45
# elementwise passes then run on data that stays in the CPU caches, and every pass writes into one
# of seven work buffers allocated once per call (no allocation per pass). 262144 was the fastest of
# 32768 ... 524288 on a 2-core AMD EPYC (Zen 3): 2.4 ms for 4x3x192x640 at 2 threads, against
# 4.0-4.5 ms for 65536 blocks with a fresh tensor per pass (the kernel before 2026-12-17).
HUE_BLOCK = 262144


def hue_(image: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """Shift the HSV hue by ``shift`` (B,) of the circle, in [-0.5, 0.5] (adjust_hue).

    Value (max) and saturation (hence min) are kept. The hue in sextants, ``h6 in [-1, 5]``, is
    torchvision's piecewise formula with its tie order (red, then green, then blue); the shifted
    hue is turned back into RGB with the closed form of ``hsv_to_rgb``:
    ``out_c = min + (max - min) * clamp(|((h6 + 6 shift + n_c) mod 6) - 3| - 1, 0, 1)`` with
    ``n = 0, 4, 2`` for R, G, B. Only arithmetic, no ``where``/``gather`` (slow on CPU), in
    cache-sized blocks (:data:`HUE_BLOCK`) on the CPU, each pass into a preallocated buffer.
    Agrees with ``kornia.enhance.adjust_hue(x, 2*pi*shift)`` to about 1e-6.
    """
    b, c, h, w = image.shape
    six_shift = per_sample(6 * shift, image)[:, 0]  # (B,1,1)
    if tracked(image):
        return _hue_tracked(image, six_shift)
    n = h * w
    step = n if image.device.type != "cpu" else min(n, max(1024, HUE_BLOCK // b))  # pixels per block
    work = image if image.is_contiguous() else image.contiguous()  # blocks are slices of the flat planes
    flat = work.view(b, c, n, 1)
    buffers = torch.empty(7, b, step, 1, dtype=image.dtype, device=image.device)
    for start in range(0, n, step):
        stop = min(n, start + step)
        _hue_block(flat[:, :, start:stop], six_shift, buffers[:, :, :stop - start])
    if work is not image:
        image.copy_(work)
    return image


def _hue_tracked(image: torch.Tensor, six_shift: torch.Tensor) -> torch.Tensor:
    """:func:`_hue_block` out of place, for an image that autograd watches: the same operators on the
    same operands in the same order (``addcmul``, ``add``/``sub`` with ``alpha``), so the same bits."""
    r, g, b = image.unbind(1)
    high, low = image.amax(1), image.amin(1)
    delta = high - low
    is_r = (r == high).to(image.dtype)
    is_g = ((g == high).to(image.dtype) - is_r).clamp(min=0.0)
    hue = (g - b).mul(is_r)
    hue = hue.addcmul((b - r).add(delta, alpha=2.0), is_g)
    is_b = (is_r + is_g).neg().add(1.0)
    hue = hue.addcmul((r - g).add(delta, alpha=4.0), is_b)
    hue = (hue / delta.clamp(min=torch.finfo(image.dtype).tiny)).add(six_shift)
    out = []
    for n in (0.0, 4.0, 2.0):
        k = hue.add(n)
        k = k.sub(torch.mul(k, 1.0 / 6.0).floor(), alpha=6.0).sub(3.0).abs().sub(1.0).clamp(0.0, 1.0)
        out.append(torch.addcmul(low, delta, k))
    return torch.stack(out, 1)


def _hue_block(image: torch.Tensor, six_shift: torch.Tensor, buffers: torch.Tensor) -> None:
    """:func:`hue_` on a (B,3,n,1) view, in place; ``buffers`` (7,B,n,1) is work space."""
    r, g, b = image.unbind(1)
    high, low, delta, is_r, is_g, hue, tmp = buffers.unbind(0)
    torch.amax(image, 1, out=high)
    torch.amin(image, 1, out=low)
    torch.sub(high, low, out=delta)
    torch.eq(r, high, out=is_r)  # 1.0 / 0.0, written as floats directly
    torch.eq(g, high, out=is_g).sub_(is_r).clamp_(min=0.0)  # green is max, red is not
    torch.sub(g, b, out=hue).mul_(is_r)
    hue.addcmul_(torch.sub(b, r, out=tmp).add_(delta, alpha=2.0), is_g)
    is_b = is_r.add_(is_g).neg_().add_(1.0)
    hue.addcmul_(torch.sub(r, g, out=tmp).add_(delta, alpha=4.0), is_b)
    hue.div_(torch.clamp(delta, min=torch.finfo(image.dtype).tiny, out=tmp))  # grey pixels: 0 / tiny = 0
    hue.add_(six_shift)
    sextant = is_g  # free again
    for ch, n in enumerate((0.0, 4.0, 2.0)):
        k = torch.add(hue, n, out=tmp)
        k.sub_(torch.mul(k, 1.0 / 6.0, out=sextant).floor_(), alpha=6.0).sub_(3.0).abs_().sub_(1.0).clamp_(0.0, 1.0)
        torch.addcmul(low, delta, k, out=image[:, ch])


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


_SAME_SIZE_INT = {2: torch.int16, 4: torch.int32, 8: torch.int64}  # by element size: a float's bits as an integer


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
        plane = sparse[:, 0]
        # nonzero() on the float bits as integers is the same test (a float is 0 iff its bits are,
        # but for -0.0, removed below) and runs faster on the CPU: 0.8 against 1.3 ms for 8x192x640
        bij = plane.view(_SAME_SIZE_INT[plane.element_size()]).nonzero()  # (N,3): sample, row, column
        b, i, j = bij.unbind(1)
        flat = (b * h + i) * w + j
        z = sparse.reshape(-1).index_select(0, flat)
        real = z != 0  # -0.0 has a sign bit: not a point
        if not bool(real.all()):
            flat, b, i, j, z = flat[real], b[real], i[real], j[real], z[real]
        return Points(flat, b, i, j, z)


def scatter_points(
    points: Points,
    matrix: torch.Tensor,
    shape: tuple[int, int, int, int],
    value_scale: torch.Tensor | None = None,
    keep: torch.Tensor | None = None,
    collisions: str = "neighbour",
) -> torch.Tensor:
    """Move sparse points through ``A`` without interpolation; values are never changed.

    Each point goes to the pixel containing ``A (j + 0.5, i + 0.5)``; points leaving the view
    (or not kept) are dropped. When several land on one pixel the nearest (smallest depth) keeps
    it (one ``scatter_reduce`` over keys ordered by depth; equal depths, and float64 depths
    closer than float32 resolution, go by raster order). With
    ``collisions="neighbour"`` the displaced points then go, nearest depth first, each to the free
    pixel of its pixel's 3x3 neighbourhood whose centre is nearest to its exact destination; a
    point with no free neighbour left is dropped (:func:`_place_displaced`).
    ``"drop"`` drops every displaced point.

    Args:
        points: the points to move.
        matrix: (B,3,3) original -> augmented map, in this map's pixel coordinates.
        shape: (B,1,H,W) of the output.
        value_scale: optional (B,) divisor of the values (depth scaling under a zoom).
        keep: optional (N,) bool, the points to keep (point removal).
        collisions: ``"neighbour"`` (default) or ``"drop"``.

    Returns:
        (B,1,H,W) map, 0 where no point; same dtype and device as ``points.z``.
    """
    b, c, h, w = shape
    dev = points.z.device
    # float32 is exact for flips (x + 0.5 and W - x are representable) and ample otherwise
    coef = matrix[:, :2, :].reshape(b, 6).to(torch.float32).to(dev).index_select(0, points.b)  # (N,6)
    x = points.j.to(torch.float32).add_(0.5)
    y = points.i.to(torch.float32).add_(0.5)
    xd = torch.addcmul(coef[:, 2], coef[:, 0], x).addcmul_(coef[:, 1], y)
    yd = torch.addcmul(coef[:, 5], coef[:, 3], x).addcmul_(coef[:, 4], y)
    inside = (xd >= 0) & (xd < w) & (yd >= 0) & (yd < h)
    if keep is not None:
        inside &= keep
    # points that leave the view (or are removed) go to one extra dump slot: no compaction pass
    dump = b * c * h * w
    px, py = xd.long(), yd.long()  # coords >= 0 where inside: trunc == floor
    dest = torch.where(inside, points.b * (h * w) + py * w + px, dump)
    z = points.z if value_scale is None else points.z / value_scale.to(points.z.dtype).to(dev).index_select(0, points.b)
    # One z-buffer pass decides every pixel: the key (float32 bits of z, point index) is ordered
    # like z (positive floats order like their bit patterns), ties broken by raster order, so
    # exactly one point wins each pixel and the winners are known without a second pass.
    # (Stored inverted, so that the buffer starts at zero and "amin" becomes "amax".)
    order = z.to(torch.float32).view(torch.int32).to(torch.int64) << 32
    key = torch.iinfo(torch.int64).max - (order | torch.arange(z.numel(), device=dev))
    best = torch.zeros(dump + 1, dtype=torch.int64, device=dev)
    best.scatter_reduce_(0, dest, key, reduce="amax", include_self=True)
    won = inside & (best.index_select(0, dest) == key)
    out = torch.zeros(dump + 1, dtype=points.z.dtype, device=dev)
    out.scatter_(0, torch.where(won, dest, dump), z)  # winners are unique per pixel; the rest to the dump
    out[dump] = 0
    if collisions == "neighbour":
        lost = (inside & ~won).nonzero().squeeze(1)
        if lost.numel():
            best.zero_()  # the z-buffer, zeroed, is the displaced points' rounds buffer (no second allocation)
            _place_displaced(out, best, lost, z, key, xd, yd, px, py, points.b, (h, w))
    return out[:dump].view(b, c, h, w)


# the 8 neighbours of a pixel, as (dx, dy)
_NEIGHBOURS = ((-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1))


def _place_displaced(out, best, lost, z, key, xd, yd, px, py, sample, size) -> None:
    """Give each point that lost its pixel (``lost``: indices) the nearest free pixel of its 3x3
    neighbourhood, in place in ``out`` (``best``: a zeroed buffer the size of ``out``; ``key``: the
    points' inverted depth keys of :func:`scatter_points`): the displaced points in order of depth, nearest first, each
    taking the free neighbour whose centre is nearest to its exact destination (equal depths: raster
    order); a point with no free neighbour left is dropped.

    That order is sequential, but it is computed in rounds: every unplaced point asks for its nearest
    free neighbour, and the ask is granted when no nearer unplaced point has that pixel among its own
    free neighbours (so no nearer point could take it first). The nearest unplaced point is always
    granted, so each round places or drops at least one point; conflicts are local, so a few rounds
    place them all."""
    h, w = size
    dump = out.numel() - 1
    d = torch.tensor(_NEIGHBOURS, device=out.device)  # (8,2)
    cx, cy = px[lost, None] + d[:, 0], py[lost, None] + d[:, 1]  # (M,8) candidate pixels
    ok = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
    dist = (cx + 0.5 - xd[lost, None]) ** 2 + (cy + 0.5 - yd[lost, None]) ** 2
    dist = dist.masked_fill(~ok, torch.inf)
    order = torch.argsort(dist, dim=1, stable=True)  # ties: raster order of the neighbourhood
    keys = (sample[lost, None] * (h * w) + cy * w + cx).masked_fill(~ok, dump).gather(1, order)  # nearest first
    usable = ok.gather(1, order)
    zl, rank = z[lost], key[lost]  # rank: the z-buffer's key, larger = nearer (ties: raster order)
    # index_select / scatter with the dump slot instead of boolean indexing: no compaction but one per round
    while keys.shape[0]:
        free = usable & (out.index_select(0, keys.flatten()).view_as(keys) == 0)  # (R,8)
        has = free.any(1)
        pick = keys.gather(1, free.to(torch.uint8).argmax(1, keepdim=True)).squeeze(1)  # the nearest free one
        asked = torch.where(free, keys, dump)
        best.scatter_reduce_(0, asked.flatten(), rank[:, None].expand_as(keys).flatten(), reduce="amax",
                             include_self=True)
        granted = has & (best.index_select(0, pick) == rank)
        out.scatter_(0, torch.where(granted, pick, dump), zl)
        best.index_fill_(0, asked.flatten(), 0)  # zero again for the next round (only these were written)
        left = (has & ~granted).nonzero().squeeze(1)
        keys, usable, zl, rank = (t.index_select(0, left) for t in (keys, usable, zl, rank))
    out[dump] = 0

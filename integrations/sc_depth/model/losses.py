"""SC-Depth v1 losses as released (SC-SfMLearner-Release ``loss_functions.py``), thesis Eq. 3.1-3.8.

- :func:`photo_and_geometry_loss` = ``compute_photo_and_geometry_loss``: for every reference frame
  and scale, a pairwise term target <- ref (warp ``ref`` with ``poses[k]``) and ref <- target (warp
  the target with ``poses_inv[k]``), summed (4 pairwise terms for 2 refs and 1 scale).
- :func:`smooth_loss` = ``compute_smooth_loss``; :func:`total_loss` = Eq. 3.8 with :class:`LossWeights`.

Images: the release computes every loss on *normalised* images ``(x - 0.45) / 0.225`` (its data
transform normalises). The clamp of the L1 term at 1, SSIM's constants and the edge weights of the
smoothness term all depend on that scale, so here images are taken in [0, 1] and normalised first
(``normalize=True``, the faithful default); pass ``normalize=False`` for already-normalised tensors.

AugUndo validity (not in the release). ``valid`` (B, 1, H, W) bool marks target pixels whose
(undone) depth is meaningful; ``ref_valids`` optionally does the same per reference frame.
Each pairwise term warps a source frame into a "target" frame of the pair (the target itself for
target <- ref, the ref for ref <- target) with the *target's* depth; only what is unknown is masked:
- An invalid target pixel has no trustworthy depth, so it is dropped from the photometric and
  geometry means. Because SSIM reads a 3x3 window of the warped image (whose every pixel moved with
  its own depth), the photometric term also drops target pixels with an invalid 3x3 neighbour (the
  mask is eroded once when ``with_ssim``).
- The photometric residual uses the target depth, the pose and the *original* source image, which
  is known everywhere. The source frame's depth enters only through M = 1 - D_diff and the geometry
  term, so where its bilinear sample touches an invalid source pixel, that pixel keeps M = 1 and is
  left out of the geometry mean only (:func:`.geometry.sample_validity`).
- A frame's own validity is ``valid`` for the target and ``ref_valids`` for the refs (all valid when
  ``None``).
- Smoothness: only neighbour pairs with both pixels valid count, and the depth is normalised by its
  mean over valid pixels.
With every pixel valid each loss equals its released value (to float rounding when an all-valid mask is
passed: the masked means sum over a count; docs/sc_depth_model.md).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .geometry import check_shape, sample_validity, warp_with_grid
from .networks import normalize_image

__all__ = ["LossWeights", "PairMasks", "SSIM", "ssim", "mean_on_mask", "pairwise_loss", "photo_and_geometry_loss",
           "smooth_loss", "total_loss"]

DepthScales = Tensor | Sequence[Tensor]
"""A depth map (B, 1, H, W), or the list of its scales, finest first (the depth net's training output)."""


@dataclass(frozen=True)
class LossWeights:
    """Weights of Eq. 3.8 (alpha, beta, gamma); the release's defaults ``-p 1 -s 0.1 -c 0.5``."""

    photo: float = 1.0
    smooth: float = 0.1
    geometry: float = 0.5


def ssim(x: Tensor, y: Tensor) -> Tensor:
    """SC-Depth's SSIM *dissimilarity* ``clamp((1 - SSIM) / 2, 0, 1)`` (the lambda_s term of Eq. 3.2).

    3x3 box window (``avg_pool2d(3, 1)``) on reflection-padded inputs, C1 = 0.01^2, C2 = 0.03^2
    (constants meant for [0, 1] images, applied by the release to normalised ones).

    Shape:
        - x, y: (B, C, H, W).
        - Output: (B, C, H, W) in [0, 1]; 0 where x == y.
    """
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x ** 2, 3, 1) - mu_x ** 2
    sigma_y = F.avg_pool2d(y ** 2, 3, 1) - mu_y ** 2
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)
    den = (mu_x ** 2 + mu_y ** 2 + c1) * (sigma_x + sigma_y + c2)
    return torch.clamp((1 - num / den) / 2, 0, 1)


class SSIM(nn.Module):
    """Module form of :func:`ssim` (the release's ``SSIM`` layer; no parameters)."""

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        return ssim(x, y)


def mean_on_mask(diff: Tensor, mask: Tensor, min_valid: int = 10000) -> Tensor:
    """The release's ``mean_on_mask``: mean of ``diff`` over ``mask``, or 0 if the mask is too small.

    The count is taken on the mask *expanded* to ``diff``'s shape (as released), so a 3-channel
    photometric map needs > min_valid / 3 valid pixels while a 1-channel depth map needs > min_valid.
    At small sizes (e.g. 2 x 64 x 64 = 8192 pixels) the geometry term is therefore always 0 with
    the released threshold: lower ``min_valid`` there.

    Args:
        diff: (B, C, H, W) per-pixel loss.
        mask: (B, 1, H, W) float 0/1.
        min_valid: the release's threshold (``mask.sum() > 10000``).

    Returns:
        A scalar tensor (a constant 0 below the threshold, as released).
    """
    m = mask.expand_as(diff)
    count = m.sum()
    if count > min_valid:
        return torch.where(m > 0, diff, torch.zeros_like(diff)).sum() / count
    return torch.zeros((), dtype=diff.dtype, device=diff.device)


def _erode3(valid: Tensor) -> Tensor:
    """3x3 erosion of a bool mask; pixels outside the image count as valid."""
    return ~F.max_pool2d((~valid).to(torch.float32), 3, 1, 1).bool()


@dataclass(frozen=True)
class PairMasks:
    """Pixel fractions of one pairwise term (detached scalars, for logging).

    photo: target pixels that reach the photometric mean (in view, valid, kept by the auto-mask,
    3x3-eroded validity for SSIM). geometry: those that reach the geometry mean (also needs a valid
    sampled reference depth). auto: the fraction of the target's valid pixels that the auto-mask keeps
    (1 without it).
    """

    photo: Tensor
    geometry: Tensor
    auto: Tensor


def _pairwise(
    tgt_img: Tensor, ref_img: Tensor, tgt_depth: Tensor, ref_depth: Tensor, pose: Tensor, K: Tensor, *,
    tgt_valid: Tensor | None, ref_valid: Tensor | None, with_ssim: bool, with_mask: bool,
    with_auto_mask: bool, padding_mode: str, align_corners: bool, min_valid: int,
) -> tuple[Tensor, Tensor, PairMasks]:
    """:func:`pairwise_loss` that also returns the mask fractions."""
    warped, in_view, projected, computed, grid = warp_with_grid(
        ref_img, tgt_depth, ref_depth, pose, K, padding_mode, align_corners=align_corners)
    diff_img = (tgt_img - warped).abs().clamp(0, 1)  # L1 of Eq. 3.1 (clamped as released)
    diff_depth = ((computed - projected).abs() / (computed + projected)).clamp(0, 1)  # D_diff, Eq. 3.4
    valid = in_view
    if tgt_valid is not None:
        valid = valid * tgt_valid.to(valid.dtype)
    auto = torch.ones((), dtype=valid.dtype, device=valid.device)
    if with_auto_mask:  # keep pixels the warp explains better than no motion (release: replaces valid)
        identity = (tgt_img - ref_img).abs().mean(dim=1, keepdim=True)
        keep = (diff_img.mean(dim=1, keepdim=True) < identity).to(valid.dtype)
        own = torch.ones_like(keep) if tgt_valid is None else tgt_valid.to(keep.dtype)
        auto = ((keep * own).sum() / own.sum().clamp(min=1)).detach()
        valid = keep * valid
    valid_photo = valid
    if tgt_valid is not None and with_ssim:  # SSIM reads a 3x3 window
        valid_photo = valid * _erode3(tgt_valid).to(valid.dtype)
    # The photometric residual needs only the target depth, the pose and the original reference
    # image; the reference depth enters through M = 1 - D_diff and the geometry term alone. So an
    # unknown (invalid) sampled reference depth drops the pixel from the geometry mean and leaves
    # M = 1 there, and the photometric mask is in view AND target validity AND auto-mask.
    valid_geometry, weight = valid, 1 - diff_depth
    if ref_valid is not None:
        ref_ok = sample_validity(ref_valid, grid, align_corners=align_corners)
        valid_geometry = valid * ref_ok.to(valid.dtype)
        weight = torch.where(ref_ok, weight, torch.ones_like(weight))
    if with_ssim:
        diff_img = 0.15 * diff_img + 0.85 * ssim(tgt_img, warped)  # Eq. 3.2, lambda_i = 0.15, lambda_s = 0.85
    if with_mask:
        diff_img = diff_img * weight  # self-discovered mask M = 1 - D_diff, Eq. 3.6-3.7 (not detached)
    photo = mean_on_mask(diff_img, valid_photo, min_valid)  # Eq. 3.7: mean over V
    geometry = mean_on_mask(diff_depth, valid_geometry, min_valid)  # Eq. 3.5
    masks = PairMasks(valid_photo.mean().detach(), valid_geometry.mean().detach(), auto)
    return photo, geometry, masks


def pairwise_loss(
    tgt_img: Tensor, ref_img: Tensor, tgt_depth: Tensor, ref_depth: Tensor, pose: Tensor, K: Tensor, *,
    tgt_valid: Tensor | None = None, ref_valid: Tensor | None = None, with_ssim: bool = True,
    with_mask: bool = True, with_auto_mask: bool = True, padding_mode: str = "zeros",
    align_corners: bool = False, min_valid: int = 10000,
) -> tuple[Tensor, Tensor]:
    """One released ``compute_pairwise_loss``: warp ``ref`` into ``tgt``, photometric + geometry terms.

    Images are used as given (already normalised, see the module doc).

    Args:
        tgt_img, ref_img: (B, 3, H, W).
        tgt_depth, ref_depth: (B, 1, H, W).
        pose: (B, 6) tgt -> ref pose vector.
        K: (B, 3, 3).
        tgt_valid, ref_valid: optional (B, 1, H, W) bool validity (module doc).
        with_ssim, with_mask, with_auto_mask, padding_mode, align_corners, min_valid: as in
            :func:`photo_and_geometry_loss`.

    Returns:
        (photo, geometry) scalars: Eq. 3.7 and Eq. 3.5.
    """
    photo, geometry, _ = _pairwise(
        tgt_img, ref_img, tgt_depth, ref_depth, pose, K, tgt_valid=tgt_valid, ref_valid=ref_valid,
        with_ssim=with_ssim, with_mask=with_mask, with_auto_mask=with_auto_mask, padding_mode=padding_mode,
        align_corners=align_corners, min_valid=min_valid)
    return photo, geometry


def _scales(depth: DepthScales, name: str) -> list[Tensor]:
    scales = [depth] if isinstance(depth, Tensor) else list(depth)
    if not scales:
        raise ValueError(f"`{name}` must be a depth tensor or a non-empty list of scales")
    for s, d in enumerate(scales):
        check_shape(d, f"{name}[{s}]", (None, 1, None, None), "losses")
    return scales


def _check_valid(valid: Tensor | None, name: str, shape: tuple[int, ...]) -> None:
    if valid is None:
        return
    check_shape(valid, name, (shape[0], 1, shape[2], shape[3]), "losses")
    if valid.dtype != torch.bool:
        raise TypeError(f"losses: `{name}` must be a bool tensor, got {valid.dtype}")


def _per_ref(**lists: object) -> None:
    """One entry per reference frame means a list or tuple: a stacked (B, N, ...) tensor would be
    iterated over its batch axis, and at B = N every shape check passed with samples and frames mixed."""
    for name, value in lists.items():
        if value is not None and not isinstance(value, (list, tuple)):
            raise TypeError(f"losses: `{name}` must be a list (or tuple) with one entry per reference frame, got a "
                            f"{type(value).__name__}" + (f" of shape {tuple(value.shape)}; pass list(x.unbind(1)) "
                                                          "for a (B, N, ...) stack" if isinstance(value, Tensor) else ""))


def _check_frames(tgt_img: Tensor, ref_imgs: Sequence[Tensor], ref_valids: Sequence[Tensor | None] | None) -> None:
    _per_ref(ref_imgs=ref_imgs, ref_valids=ref_valids)
    check_shape(tgt_img, "tgt_img", (None, 3, None, None), "losses")
    if len(ref_imgs) == 0:
        raise ValueError("losses: `ref_imgs` must hold at least one reference frame")
    for k, r in enumerate(ref_imgs):
        check_shape(r, f"ref_imgs[{k}]", tuple(tgt_img.shape), "losses")
    if ref_valids is not None and len(ref_valids) != len(ref_imgs):
        raise ValueError(f"losses: `ref_valids` must have one entry per ref frame ({len(ref_imgs)}), got {len(ref_valids)}")


def photo_and_geometry_loss(
    tgt_img: Tensor, ref_imgs: Sequence[Tensor], tgt_depth: DepthScales, ref_depths: Sequence[DepthScales],
    poses: Sequence[Tensor], poses_inv: Sequence[Tensor], K: Tensor, valid: Tensor | None = None, *,
    ref_valids: Sequence[Tensor | None] | None = None, max_scales: int = 1, with_ssim: bool = True,
    with_mask: bool = True, with_auto_mask: bool = True, padding_mode: str = "zeros",
    align_corners: bool = False, min_valid: int = 10000, normalize: bool = True,
) -> tuple[Tensor, Tensor]:
    """Photometric (Eq. 3.7) and geometry consistency (Eq. 3.5) losses, summed over refs, directions, scales.

    Defaults are the release's training scripts: ``--num-scales 1 --with-ssim 1 --with-mask 1
    --with-auto-mask 1 --padding-mode zeros``. Scales s > 0 are nearest-upsampled to full resolution
    (images and K are not rescaled), as released.

    Args:
        tgt_img: (B, 3, H, W) target frame, in [0, 1] (``normalize=True``).
        ref_imgs: reference frames, each (B, 3, H, W).
        tgt_depth: target depth (B, 1, H, W) or its scales, finest first.
        ref_depths: one depth (or list of scales) per ref frame.
        poses: per ref, (B, 6) target -> ref (``pose_net(tgt, ref)``).
        poses_inv: per ref, (B, 6) ref -> target (``pose_net(ref, tgt)``).
        K: (B, 3, 3) intrinsics at full resolution.
        valid: optional (B, 1, H, W) bool validity of the target frame (AugUndo; module doc).
        ref_valids: optional per-ref (B, 1, H, W) bool validity (``None`` entries = all valid).
        max_scales: number of depth scales used (the release's ``--num-scales``).
        with_ssim: 0.15 L1 + 0.85 SSIM (else L1 only).
        with_mask: weight the photometric error by M = 1 - D_diff.
        with_auto_mask: Monodepth2-style auto-mask (warped error < identity error).
        padding_mode: ``"zeros"`` or ``"border"`` (warp padding).
        align_corners: ``False`` = the release's half-pixel quirk; ``True`` fixes it (``geometry.inverse_warp``).
        min_valid: ``mean_on_mask`` threshold (the release's 10000; see :func:`mean_on_mask`).
        normalize: normalise the [0, 1] images with (x - 0.45) / 0.225 first, as the release's losses see them.

    Returns:
        (photo_loss, geometry_loss) scalar tensors (sums of the pairwise means, not averages).
    """
    photo, geometry, _ = _photo_and_geometry(
        tgt_img, ref_imgs, tgt_depth, ref_depths, poses, poses_inv, K, valid, ref_valids=ref_valids,
        max_scales=max_scales, with_ssim=with_ssim, with_mask=with_mask, with_auto_mask=with_auto_mask,
        padding_mode=padding_mode, align_corners=align_corners, min_valid=min_valid, normalize=normalize)
    return photo, geometry


def _photo_and_geometry(
    tgt_img: Tensor, ref_imgs: Sequence[Tensor], tgt_depth: DepthScales, ref_depths: Sequence[DepthScales],
    poses: Sequence[Tensor], poses_inv: Sequence[Tensor], K: Tensor, valid: Tensor | None = None, *,
    ref_valids: Sequence[Tensor | None] | None, max_scales: int, with_ssim: bool, with_mask: bool,
    with_auto_mask: bool, padding_mode: str, align_corners: bool, min_valid: int, normalize: bool,
) -> tuple[Tensor, Tensor, list[PairMasks]]:
    """:func:`photo_and_geometry_loss`, also returning the masks of the target <- ref terms at scale 0."""
    _check_frames(tgt_img, ref_imgs, ref_valids)
    shape = tuple(tgt_img.shape)
    n = len(ref_imgs)
    tgt_scales = _scales(tgt_depth, "tgt_depth")
    _per_ref(ref_depths=ref_depths, poses=poses, poses_inv=poses_inv)
    if not (len(ref_depths) == len(poses) == len(poses_inv) == n):
        raise ValueError(f"losses: `ref_depths`, `poses`, `poses_inv` need one entry per ref frame ({n}), "
                         f"got {len(ref_depths)}, {len(poses)}, {len(poses_inv)}")
    ref_scales = [_scales(d, f"ref_depths[{k}]") for k, d in enumerate(ref_depths)]
    ref_valids = list(ref_valids) if ref_valids is not None else [None] * n
    _check_valid(valid, "valid", shape)
    for k, rv in enumerate(ref_valids):
        _check_valid(rv, f"ref_valids[{k}]", shape)
    if max_scales < 1:
        raise ValueError(f"losses: `max_scales` must be >= 1, got {max_scales}")
    tgt = normalize_image(tgt_img) if normalize else tgt_img
    refs = [normalize_image(r) if normalize else r for r in ref_imgs]
    opts = dict(with_ssim=with_ssim, with_mask=with_mask, with_auto_mask=with_auto_mask,
                padding_mode=padding_mode, align_corners=align_corners, min_valid=min_valid)
    h, w = shape[2], shape[3]
    photo = torch.zeros((), dtype=tgt.dtype, device=tgt.device)
    geometry = torch.zeros((), dtype=tgt.dtype, device=tgt.device)
    num_scales = min(len(tgt_scales), max_scales)
    masks = []
    for ref, ref_depth, pose, pose_inv, ref_valid in zip(refs, ref_scales, poses, poses_inv, ref_valids):
        for s in range(min(num_scales, len(ref_depth))):
            td, rd = tgt_scales[s], ref_depth[s]
            if s > 0:
                td, rd = F.interpolate(td, (h, w), mode="nearest"), F.interpolate(rd, (h, w), mode="nearest")
            p1, g1, m1 = _pairwise(tgt, ref, td, rd, pose, K, tgt_valid=valid, ref_valid=ref_valid, **opts)
            p2, g2, _ = _pairwise(ref, tgt, rd, td, pose_inv, K, tgt_valid=ref_valid, ref_valid=valid, **opts)
            photo = photo + (p1 + p2)
            geometry = geometry + (g1 + g2)
            if s == 0:
                masks.append(m1)
    return photo, geometry, masks


def _masked_mean(x: Tensor, mask: Tensor | None) -> Tensor:
    if mask is None:
        return x.mean()
    return torch.where(mask, x, torch.zeros_like(x)).sum() / mask.sum().clamp(min=1)


def _edge_aware_smoothness(depth: Tensor, img: Tensor, valid: Tensor | None) -> Tensor:
    """The release's ``get_smooth_loss`` on one frame, optionally restricted to valid pixel pairs."""
    if valid is None:
        mean = depth.mean(2, True).mean(3, True)
    else:
        v = valid.to(depth.dtype)
        mean = (torch.where(valid, depth, torch.zeros_like(depth)).sum((2, 3), keepdim=True)
                / v.sum((2, 3), keepdim=True).clamp(min=1))
    d = depth / (mean + 1e-7)
    grad_d_x = (d[:, :, :, :-1] - d[:, :, :, 1:]).abs()
    grad_d_y = (d[:, :, :-1, :] - d[:, :, 1:, :]).abs()
    grad_i_x = (img[:, :, :, :-1] - img[:, :, :, 1:]).abs().mean(1, keepdim=True)
    grad_i_y = (img[:, :, :-1, :] - img[:, :, 1:, :]).abs().mean(1, keepdim=True)
    vx = None if valid is None else valid[:, :, :, :-1] & valid[:, :, :, 1:]
    vy = None if valid is None else valid[:, :, :-1, :] & valid[:, :, 1:, :]
    return (_masked_mean(grad_d_x * torch.exp(-grad_i_x), vx)
            + _masked_mean(grad_d_y * torch.exp(-grad_i_y), vy))


def smooth_loss(
    tgt_depth: DepthScales, tgt_img: Tensor, ref_depths: Sequence[DepthScales] = (),
    ref_imgs: Sequence[Tensor] = (), valid: Tensor | None = None, *,
    ref_valids: Sequence[Tensor | None] | None = None, normalize: bool = True,
) -> Tensor:
    """Edge-aware smoothness (Eq. 3.3) as released: on the finest scale of target and refs, summed.

    Per frame: ``d = D / mean_HW(D)``; ``mean|d_x| exp(-mean_c|I_x|) + mean|d_y| exp(-mean_c|I_y|)``.
    As released this is first order and un-squared (Eq. 3.3 writes a square) and is applied to the
    mean-normalised **depth** (the release passes ``1 / disp``; the variable is called ``disp`` there).
    Pass disparities instead for the Monodepth2 variant.

    Args:
        tgt_depth: (B, 1, H, W) target depth, or its scales (only the finest is used).
        tgt_img: (B, 3, H, W) target image in [0, 1] (``normalize=True``).
        ref_depths, ref_imgs: the same for the reference frames (the release includes them).
        valid: optional (B, 1, H, W) bool; only pairs of valid neighbours count and the mean is over valid pixels.
        ref_valids: optional per-ref validity.
        normalize: normalise the images with (x - 0.45) / 0.225 first (the release's edge weights).

    Returns:
        Scalar tensor.
    """
    check_shape(tgt_img, "tgt_img", (None, 3, None, None), "smooth_loss")
    if len(ref_depths) != len(ref_imgs):
        raise ValueError(f"smooth_loss: `ref_depths` ({len(ref_depths)}) and `ref_imgs` ({len(ref_imgs)}) differ in length")
    ref_valids = list(ref_valids) if ref_valids is not None else [None] * len(ref_imgs)
    if len(ref_valids) != len(ref_imgs):
        raise ValueError(f"smooth_loss: `ref_valids` must have one entry per ref frame ({len(ref_imgs)})")
    frames = [(tgt_depth, tgt_img, valid, "tgt")] + [
        (d, im, v, f"ref{k}") for k, (d, im, v) in enumerate(zip(ref_depths, ref_imgs, ref_valids))]
    loss = torch.zeros((), dtype=tgt_img.dtype, device=tgt_img.device)
    for depth, img, v, name in frames:
        d = _scales(depth, f"{name}_depth")[0]
        check_shape(img, f"{name}_img", (d.shape[0], 3, d.shape[2], d.shape[3]), "smooth_loss")
        _check_valid(v, f"{name}_valid", tuple(img.shape))
        loss = loss + _edge_aware_smoothness(d, normalize_image(img) if normalize else img, v)
    return loss


def total_loss(
    tgt_img: Tensor, ref_imgs: Sequence[Tensor], tgt_depth: DepthScales, ref_depths: Sequence[DepthScales],
    poses: Sequence[Tensor], poses_inv: Sequence[Tensor], K: Tensor, valid: Tensor | None = None, *,
    ref_valids: Sequence[Tensor | None] | None = None, weights: LossWeights = LossWeights(),
    max_scales: int = 1, with_ssim: bool = True, with_mask: bool = True, with_auto_mask: bool = True,
    padding_mode: str = "zeros", align_corners: bool = False, min_valid: int = 10000, normalize: bool = True,
) -> tuple[Tensor, dict[str, Tensor]]:
    """SC-Depth's total loss, Eq. 3.8: ``photo * L_P^M + smooth * L_s + geometry * L_GC``.

    Arguments are those of :func:`photo_and_geometry_loss` (the smoothness term uses the target and
    reference depths, images and validities, as released) plus ``weights``.

    Returns:
        loss: scalar tensor to back-propagate.
        terms: ``{"photo", "smooth", "geometry"}`` unweighted scalars, detached (for logging), and
        ``photo_frac`` / ``auto_frac``: the fraction of target pixels that reach the photometric mean
        / that the auto-mask keeps, in the target <- ref terms at scale 0, averaged over the refs.
    """
    photo, geometry, masks = _photo_and_geometry(
        tgt_img, ref_imgs, tgt_depth, ref_depths, poses, poses_inv, K, valid, ref_valids=ref_valids,
        max_scales=max_scales, with_ssim=with_ssim, with_mask=with_mask, with_auto_mask=with_auto_mask,
        padding_mode=padding_mode, align_corners=align_corners, min_valid=min_valid, normalize=normalize)
    smooth = smooth_loss(tgt_depth, tgt_img, ref_depths, ref_imgs, valid, ref_valids=ref_valids, normalize=normalize)
    loss = weights.photo * photo + weights.smooth * smooth + weights.geometry * geometry
    photo_frac = torch.stack([m.photo for m in masks]).mean()
    auto_frac = torch.stack([m.auto for m in masks]).mean()
    return loss, {"photo": photo.detach(), "smooth": smooth.detach(), "geometry": geometry.detach(),
                  "photo_frac": photo_frac, "auto_frac": auto_frac}

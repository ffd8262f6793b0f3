"""SC-Depth's view synthesis: pose vectors to matrices and ``inverse_warp`` (the release's ``inverse_warp2``).

Conventions, as in SC-SfMLearner-Release ``inverse_warp.py``:

- A pose vector is ``[tx, ty, tz, rx, ry, rz]``; ``pose_vec2mat`` gives ``[R | t]`` with
  ``R = Rx(rx) @ Ry(ry) @ Rz(rz)`` (right-handed elementary rotations, radians; not axis-angle).
  The pose passed to ``inverse_warp`` maps points of the target camera to the source (ref)
  camera: ``X_ref = R X_tgt + t``.
- The pixel grid is integer pixel indices ``(u, v) = (j, i)`` (OpenCV: integer = pixel centre),
  back-projected with ``K^-1`` and the target depth.
- Projected pixels are normalised with ``2 u / (W - 1) - 1`` (so -1 / +1 are the centres of the
  first / last pixel: the ``align_corners=True`` convention), **but** ``grid_sample`` is called with
  ``align_corners=False`` (the release passes it explicitly, so every torch >= 1.3 behaves the same).
  The two disagree by up to half a pixel: target pixel u is sampled at ``u' W / (W - 1) - 1/2`` where
  u' is its true projection, so even the identity pose resamples (blurs) the image slightly, and
  in-view points within half a pixel of the border blend with the zero padding. This is the
  default (faithful); ``align_corners=True`` makes the normalisation and the sampling agree.
- With ``padding_mode="zeros"`` every coordinate outside [-1, 1] is replaced by 2 (mask detached)
  so an out-of-view pixel samples pure padding rather than a blend (release issue #70).
- The projected depth ``Z`` is clamped to at least 1e-3; it is returned as ``computed_depth``.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["check_shape", "euler2mat", "pose_vec2mat", "pixel_grid", "pixel2cam", "cam2pixel", "inverse_warp",
           "warp_with_grid", "sample_validity"]

_MIN_Z = 1e-3  # the release's clamp on the projected depth
_SRC_VALID_MIN = 0.999  # a bilinear sample of the source validity above this touches only valid pixels


def check_shape(x: object, name: str, shape: tuple[int | None, ...], where: str) -> None:
    """Raise ValueError naming ``name`` unless ``x`` is a tensor of ``shape`` (None = any size)."""
    spec = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
    if not isinstance(x, Tensor):
        raise ValueError(f"{where}: `{name}` must be a tensor of shape {spec}, got {type(x).__name__}")
    if x.dim() != len(shape) or any(s is not None and s != d for s, d in zip(shape, x.shape)):
        raise ValueError(f"{where}: `{name}` must have shape {spec}, got {tuple(x.shape)}")


def euler2mat(angle: Tensor) -> Tensor:
    """Rotation matrices ``R = Rx(x) @ Ry(y) @ Rz(z)`` from Euler angles (SC-Depth / SfMLearner convention).

    Args:
        angle: (B, 3) float, ``[rx, ry, rz]`` in radians.

    Returns:
        (B, 3, 3) rotation matrices.

    Example:
        >>> euler2mat(torch.zeros(1, 3))[0]
        tensor([[1., 0., 0.],
                [0., 1., 0.],
                [0., 0., 1.]])
    """
    check_shape(angle, "angle", (None, 3), "euler2mat")
    x, y, z = angle[:, 0], angle[:, 1], angle[:, 2]
    zeros, ones = torch.zeros_like(x), torch.ones_like(x)

    def mat(*rows: Tensor) -> Tensor:
        return torch.stack(rows, dim=1).reshape(-1, 3, 3)

    cx, sx, cy, sy, cz, sz = x.cos(), x.sin(), y.cos(), y.sin(), z.cos(), z.sin()
    rx = mat(ones, zeros, zeros, zeros, cx, -sx, zeros, sx, cx)
    ry = mat(cy, zeros, sy, zeros, ones, zeros, -sy, zeros, cy)
    rz = mat(cz, -sz, zeros, sz, cz, zeros, zeros, zeros, ones)
    return rx @ ry @ rz


def pose_vec2mat(vec: Tensor) -> Tensor:
    """``[R | t]`` from ``[tx, ty, tz, rx, ry, rz]`` with R from :func:`euler2mat`.

    Args:
        vec: (B, 6) float pose vectors (the pose net's output).

    Returns:
        (B, 3, 4) transforms; ``X' = T[:, :, :3] @ X + T[:, :, 3:]``.

    Example:
        >>> pose_vec2mat(torch.tensor([[1.0, 2.0, 3.0, 0.0, 0.0, 0.0]]))[0, :, 3]
        tensor([1., 2., 3.])
    """
    check_shape(vec, "vec", (None, 6), "pose_vec2mat")
    return torch.cat([euler2mat(vec[:, 3:]), vec[:, :3].unsqueeze(-1)], dim=2)


def pixel_grid(height: int, width: int, *, dtype: torch.dtype = torch.float32,
               device: torch.device | str | None = None) -> Tensor:
    """Homogeneous integer pixel coordinates ``(u, v, 1) = (j, i, 1)``.

    Returns:
        (1, 3, H, W) tensor.
    """
    v, u = torch.meshgrid(torch.arange(height, dtype=dtype, device=device),
                          torch.arange(width, dtype=dtype, device=device), indexing="ij")
    return torch.stack([u, v, torch.ones_like(u)], dim=0).unsqueeze(0)


def pixel2cam(depth: Tensor, intrinsics_inv: Tensor) -> Tensor:
    """Back-project every pixel: ``X = depth * K^-1 (u, v, 1)``.

    Args:
        depth: (B, 1, H, W) depth of the frame.
        intrinsics_inv: (B, 3, 3) inverse intrinsics.

    Returns:
        (B, 3, H, W) camera coordinates.
    """
    b, _, h, w = depth.shape
    pix = pixel_grid(h, w, dtype=depth.dtype, device=depth.device).expand(b, 3, h, w).reshape(b, 3, -1)
    return (intrinsics_inv @ pix).reshape(b, 3, h, w) * depth


def cam2pixel(cam_coords: Tensor, proj_rot: Tensor, proj_tr: Tensor, padding_mode: str = "zeros") -> tuple[Tensor, Tensor]:
    """Project camera points with ``P = [proj_rot | proj_tr]`` to the release's normalised sampling grid.

    Args:
        cam_coords: (B, 3, H, W) points in the target camera.
        proj_rot: (B, 3, 3) ``K @ R``.
        proj_tr: (B, 3, 1) ``K @ t``.
        padding_mode: ``"zeros"`` replaces out-of-range coordinates by 2 (see module doc); ``"border"`` does not.

    Returns:
        grid: (B, H, W, 2) ``(x, y)`` with ``x = 2 (X/Z) / (W - 1) - 1``, ``y = 2 (Y/Z) / (H - 1) - 1``.
        computed_depth: (B, 1, H, W) the points' depth ``Z`` in the projecting camera, clamped >= 1e-3.
    """
    b, _, h, w = cam_coords.shape
    p = proj_rot @ cam_coords.reshape(b, 3, -1) + proj_tr  # (B, 3, H*W)
    z = p[:, 2].clamp(min=_MIN_Z)
    x_norm = 2 * (p[:, 0] / z) / (w - 1) - 1
    y_norm = 2 * (p[:, 1] / z) / (h - 1) - 1
    if padding_mode == "zeros":
        two = torch.full_like(x_norm, 2.0)
        x_norm = torch.where(((x_norm > 1) | (x_norm < -1)).detach(), two, x_norm)
        y_norm = torch.where(((y_norm > 1) | (y_norm < -1)).detach(), two, y_norm)
    grid = torch.stack([x_norm, y_norm], dim=2).reshape(b, h, w, 2)
    return grid, z.reshape(b, 1, h, w)


def warp_with_grid(
    img: Tensor, depth: Tensor, ref_depth: Tensor, pose: Tensor, K: Tensor, padding_mode: str = "zeros",
    *, align_corners: bool = False,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """:func:`inverse_warp` without a source validity, also returning the sampling grid.

    Returns:
        warped_img, valid_mask (float 0/1, in view), projected_depth, computed_depth as in
        :func:`inverse_warp`, and grid: (B, H, W, 2) the normalised sampling coordinates (for
        :func:`sample_validity`).
    """
    where = "inverse_warp"
    check_shape(img, "img", (None, None, None, None), where)
    b, _, h, w = img.shape
    check_shape(depth, "depth", (b, 1, h, w), where)
    check_shape(ref_depth, "ref_depth", (b, 1, h, w), where)
    check_shape(pose, "pose", (b, 6), where)
    check_shape(K, "K", (b, 3, 3), where)
    if padding_mode not in ("zeros", "border"):
        raise ValueError(f"{where}: `padding_mode` must be 'zeros' or 'border', got {padding_mode!r}")

    cam_coords = pixel2cam(depth, torch.linalg.inv(K))
    proj = K @ pose_vec2mat(pose)  # target camera -> source pixels, (B, 3, 4)
    grid, computed_depth = cam2pixel(cam_coords, proj[:, :, :3], proj[:, :, 3:], padding_mode)
    warped = F.grid_sample(img, grid, padding_mode=padding_mode, align_corners=align_corners)
    projected_depth = F.grid_sample(ref_depth, grid, padding_mode=padding_mode, align_corners=align_corners)
    valid = (grid.abs().max(dim=-1)[0] <= 1).unsqueeze(1).to(img.dtype)
    return warped, valid, projected_depth, computed_depth, grid


def sample_validity(src_valid: Tensor, grid: Tensor, *, align_corners: bool = False) -> Tensor:
    """Target pixels whose bilinear sample at ``grid`` touches only valid source pixels.

    Args:
        src_valid: (B, 1, H, W) bool validity of the source frame (e.g. AugUndo's undo validity).
        grid: (B, H, W, 2) sampling grid from :func:`warp_with_grid`.
        align_corners: as the warp was sampled.

    Returns:
        (B, 1, H, W) bool. Out-of-view samples read the border (they are excluded by the in-view
        mask anyway), so validity never blends with the outside.
    """
    b, h, w = grid.shape[0], grid.shape[1], grid.shape[2]
    check_shape(src_valid, "src_valid", (b, 1, h, w), "inverse_warp")
    if src_valid.dtype != torch.bool:
        raise TypeError(f"inverse_warp: `src_valid` must be a bool tensor, got {src_valid.dtype}")
    touched = F.grid_sample(src_valid.to(grid.dtype), grid.detach(), padding_mode="border", align_corners=align_corners)
    return touched > _SRC_VALID_MIN


def inverse_warp(
    img: Tensor, depth: Tensor, ref_depth: Tensor, pose: Tensor, K: Tensor, padding_mode: str = "zeros",
    *, align_corners: bool = False, src_valid: Tensor | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Warp a source (ref) frame into the target view (SC-Depth's ``inverse_warp2``).

    Every target pixel is back-projected with the target depth, moved by ``pose`` into the source
    camera and projected with K; the source image and depth are sampled bilinearly there.

    Args:
        img: (B, C, H, W) source image to sample (C = 3 in SC-Depth).
        depth: (B, 1, H, W) target depth (> 0).
        ref_depth: (B, 1, H, W) source depth, to sample.
        pose: (B, 6) target -> source pose vector ``[t, euler]``.
        K: (B, 3, 3) intrinsics (shared by both frames).
        padding_mode: ``"zeros"`` (released default) or ``"border"``.
        align_corners: ``False`` = as released (half-pixel inconsistency, see module doc);
            ``True`` = sample where the normalisation means (exact identity warp).
        src_valid: optional (B, 1, H, W) bool validity of the *source* frame (e.g. AugUndo's undo
            validity of its depth). Target pixels whose bilinear sample touches an invalid source
            pixel are marked invalid. Not part of the release; ``None`` = release behaviour.

    Returns:
        warped_img: (B, C, H, W) source image seen from the target view.
        valid_mask: (B, 1, H, W) float 0/1, projection inside the source image (both coordinates in
            [-1, 1]) and, with ``src_valid``, a sample of valid source pixels only.
        projected_depth: (B, 1, H, W) source depth sampled at the projection.
        computed_depth: (B, 1, H, W) target points' depth in the source camera (>= 1e-3).
    """
    warped, valid, projected_depth, computed_depth, grid = warp_with_grid(
        img, depth, ref_depth, pose, K, padding_mode, align_corners=align_corners)
    if src_valid is not None:
        valid = valid * sample_validity(src_valid, grid, align_corners=align_corners).to(valid.dtype)
    return warped, valid, projected_depth, computed_depth

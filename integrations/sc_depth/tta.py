"""Test-time augmentation for SC-Depth's depth network (``eval --tta N``), with ``augundo.tta``.

Each frame is predicted on N copies: the frame itself and N - 1 copies drawn from a horizontal
flip (p = 0.5) and, for ``flip+zoom``, a zoom-in by 1.0-1.1 (p = 0.5); the predictions are undone
into the frame and averaged per pixel over the copies that saw it. With N = 2 and ``flip`` the
second copy is always the mirror image (the classic flip TTA). Depth, not disparity, is merged,
and a zoom is modelled as camera motion (``scale_depth``: a zoom-in by s shows the scene s times
closer, so the undone depth is multiplied by s), as a monocular network infers distance from
apparent size.
"""
from __future__ import annotations

import torch

import augundo

TTA_AUGS = ("flip", "flip+zoom")


def tta_pipeline(n: int, aug: str = "flip+zoom") -> augundo.Pipeline:
    """The augmentation of the extra copies."""
    if aug not in TTA_AUGS:
        raise ValueError(f"tta augmentation must be one of {TTA_AUGS}, got {aug!r}")
    flip = augundo.HorizontalFlip(p=1.0 if (n == 2 and aug == "flip") else 0.5)
    ops: list[augundo.Transform] = [flip]
    if aug == "flip+zoom":
        ops.append(augundo.Resize((1.0, 1.1), p=0.5))
    return augundo.Pipeline(ops, scale_depth=True)


def predict_depth(depth_net: torch.nn.Module, images: torch.Tensor, n: int = 0, aug: str = "flip+zoom",
                  generator: torch.Generator | None = None) -> torch.Tensor:
    """(B,H,W) depth of ``images`` (B,3,H,W); ``n`` <= 1: one plain forward pass."""
    if n <= 1:
        return 1.0 / depth_net(images)[0][:, 0]
    res = augundo.tta(lambda b: 1.0 / depth_net(b["image"])[0], {"image": images}, tta_pipeline(n, aug), n=n,
                      generator=generator)
    return res.pred[:, 0]

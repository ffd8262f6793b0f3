"""augundo: batched augmentations for self-supervised depth that can be undone (AugUndo).

The network sees augmented inputs; ``record.undo`` warps its prediction back to the original
frame before the loss, so the loss uses the original images, sparse depth and intrinsics.

    >>> import torch, augundo
    >>> pipe = augundo.preset("kitti-mono")
    >>> batch = {"image": torch.rand(2, 3, 64, 224), "intrinsics": torch.eye(3).repeat(2, 1, 1)}
    >>> out, record = pipe(batch, generator=torch.Generator().manual_seed(0))
    >>> pred, valid = record.undo(torch.rand(2, 1, 32, 112))   # half-resolution output
    >>> pred.shape, valid.shape, valid.dtype
    (torch.Size([2, 1, 32, 112]), torch.Size([2, 1, 32, 112]), torch.bool)
"""
from . import geometry
from .loader import wrap
from .pipeline import Pipeline, apply_matrix
from .presets import PRESETS, preset
from .record import OpRecord, Record
from .transforms import (
    CODES,
    Brightness,
    ColourTransform,
    Contrast,
    Gamma,
    GaussianNoise,
    GeometricTransform,
    HorizontalFlip,
    Hue,
    ImageTransform,
    PatchRemoval,
    PointRemoval,
    PointTransform,
    Resize,
    ResizeDown,
    ResizeUp,
    Rotate,
    Saturation,
    Transform,
    Translate,
    VerticalFlip,
)
from .tta import TTAResult, tta

__version__ = "0.2.0"

__all__ = [
    "CODES", "PRESETS", "Brightness", "ColourTransform", "Contrast", "Gamma", "GaussianNoise",
    "GeometricTransform", "HorizontalFlip", "Hue", "ImageTransform", "OpRecord", "PatchRemoval",
    "Pipeline", "PointRemoval", "PointTransform", "Record", "Resize", "ResizeDown", "ResizeUp", "Rotate",
    "Saturation", "TTAResult", "Transform", "Translate", "VerticalFlip", "apply_matrix", "geometry", "preset",
    "tta", "wrap",
]

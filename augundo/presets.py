"""The AugUndo supplement's augmentation schemes by name (Sec. B, Sec. K), and ablation by code (Table 2).

Each preset below stands beside the sentence it comes from. Choices the text leaves open:

* "All augmentations are applied with a 50% probability." (Sec. B): every transform has
  ``p = 0.5``, drawn per sample. A resize range such as "resizing factors between 0.8 to 1.2" is
  ONE resize decision: half the samples are resized, by a factor uniform over the whole range
  (:class:`~augundo.Resize`). For the ablation codes it stands for both RZD (factors below 1)
  and RZU (above 1); disabling one keeps the other side of the range with the same
  ``p = 0.5``: with RZD disabled, half the samples are zoomed in (factor uniform over 1-1.2),
  where the full preset zooms a quarter of them in. We keep ``p`` so that each ablation row
  still applies its remaining ops "with a 50% probability".
* The colour ops run in the order the supplement lists them (brightness, contrast, saturation,
  hue), each clamped to [0, 1] as torchvision applies them. (The released AugUndo code applies
  hue before saturation; the orders differ, since a hue shift changes the luma that saturation
  blends with.)
* Geometric ops compose into one matrix per sample, the first listed acting first, and every
  preset lists them in one order: flips, then translation, then resize and rotation. That is the
  released code's order (flips, translation, rotation; its separate zoom-in runs before the
  translation), not always a sentence's: kitti-mono's sentence names rotation, translation, flip.
  What the order changes: a flip commutes with the other ops in distribution (their ranges are
  symmetric), and a resize and a rotation about the image centre commute exactly, but a
  translation followed by a rotation is a rotated translation: with kitti-mono's ranges at
  128x416 the shift along x can reach ((0.3 W)^2 + (0.3 H)^2)^0.5 = 1.05 x 0.3 W (rotation 17 deg).
* "FLP stands for horizontal and vertical flip" (Table 2): disabling FLP removes both flips.
"""
from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable

from .pipeline import Pipeline
from .transforms import (
    CODES,
    Brightness,
    Contrast,
    HorizontalFlip,
    Hue,
    PatchRemoval,
    PointRemoval,
    Resize,
    Rotate,
    Saturation,
    Transform,
    Translate,
    VerticalFlip,
)


def _colour() -> list[Transform]:
    # "random brightness, contrast, saturation from 0.5 to 1.5 and random hue from -0.1 to 0.1"
    return [Brightness((0.5, 1.5)), Contrast((0.5, 1.5)), Saturation((0.5, 1.5)), Hue((-0.1, 0.1))]


def _occlusion(points: tuple[float, float] = (0.6, 0.7)) -> list[Transform]:
    # "image patch removal by selecting between 0.1% to 0.5% of the pixels and removing 5x5 patches
    # centered on them" and "random sparse depth point removal at a rate between 60% and 70%"
    return [PatchRemoval(density=(0.001, 0.005), size=5), PointRemoval(rate=points)]


def _void_completion(resize: tuple[float, float], points: tuple[float, float] = (0.6, 0.7)) -> list[Transform]:
    # VOID: "geometric transformations of random horizontal and vertical flips, up to 10% of
    # translation and between -25 to 25 degrees of rotation", then the method's resize range.
    return _colour() + _occlusion(points) + [
        HorizontalFlip(), VerticalFlip(), Translate(0.1), Rotate((-25.0, 25.0)), Resize(resize)]


PRESETS: dict[str, Callable[[], list[Transform]]] = {
    # KITTI, monocular: "We applied a random rotation between -30 to 30 degrees and a random
    # translation of up to 30% of the image. We further apply horizontal flip to the image."
    "kitti-mono": lambda: _colour() + [HorizontalFlip(), Translate(0.3), Rotate((-30.0, 30.0))],
    # VOID, monocular: "random rotation between -10 to 10 degrees and random horizontal flipping.
    # We further applied random resize factor between 0.8 to 1."
    "void-mono": lambda: _colour() + [HorizontalFlip(), Rotate((-10.0, 10.0)), Resize((0.8, 1.0))],
    # KITTI, completion: "random horizontal flips, up to 10% of translation, resizing factors
    # between 0.8 to 1.2, and between -20 to 20 degrees of rotation" (no vertical flip: "We found
    # that vertical flips are detrimental to performance").
    "kitti-completion": lambda: _colour() + _occlusion() + [
        HorizontalFlip(), Translate(0.1), Resize((0.8, 1.2)), Rotate((-20.0, 20.0))],
    # VOID, completion: "For KBNNet and FusionNet, we applied random resize factor between 0.6 to 1.1"
    "void-completion": lambda: _void_completion((0.6, 1.1)),
    # "while for VOICED, we used 0.7 to 1.1 because the scaffolding step of VOICED requires at
    # least 3 points"
    "voiced-completion": lambda: _void_completion((0.7, 1.1)),
    # Sec. K, MonDi and DesNet on VOID: "random sparse depth point removal at a rate between 60%
    # and 95% of all sparse points ... random resize factor between 0.6 to 1.1"
    "void-completion-mondi": lambda: _void_completion((0.6, 1.1), points=(0.6, 0.95)),
    # The conventional scheme: colour jitter + horizontal flip (KITTI methods' own pipelines).
    "standard": lambda: _colour() + [HorizontalFlip()],
    # Table 2's italicised "standard augmentation protocol" on VOID: BRI CON SAT HUE and FLP,
    # where "FLP stands for horizontal and vertical flip".
    "void-standard": lambda: _colour() + [HorizontalFlip(), VerticalFlip()],
}


def preset(name: str, disable: Iterable[str] = (), **pipeline_options) -> Pipeline:
    """A :class:`Pipeline` with the paper's ranges, minus the transforms whose codes are disabled.

    Args:
        name: one of :data:`PRESETS` (``"kitti-mono"``, ``"void-mono"``, ``"kitti-completion"``,
            ``"void-completion"``, ``"voiced-completion"``, ``"void-completion-mondi"``,
            ``"standard"``, ``"void-standard"``).
        disable: paper codes to leave out (BRI CON SAT HUE FLP TRN ROT RZD RZU RMP RMI, and
            GAM NOI), as a list or a comma/space separated string. ``"FLP"`` removes both flips;
            ``"RZD"`` keeps only the zoom-in side of a resize range, ``"RZU"`` only the zoom-out side.
            A known code the preset does not have disables nothing, with a warning.
        **pipeline_options: passed to :class:`Pipeline` (``image_padding``, ``scale_depth``,
            ``extra``, ``sparse_collisions``).

    Example:
        >>> import augundo
        >>> augundo.preset("void-completion", disable=["ROT", "RZU"]).codes
        ['BRI', 'CON', 'SAT', 'HUE', 'RMI', 'RMP', 'FLP', 'FLP', 'TRN', 'RZD']
        >>> augundo.preset("kitti-completion", disable="RZD").transforms[-2]
        Resize(scale=(1.0, 1.2), p=0.5)
    """
    if not isinstance(name, str):
        raise TypeError(f"preset name must be a string like 'kitti-mono', got {type(name).__name__} {name!r}")
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    if isinstance(disable, str):
        disable = [c for c in disable.replace(",", " ").split() if c]
    try:
        off = frozenset(c.upper() for c in disable)
    except (TypeError, AttributeError):
        raise TypeError(f"disable must be an iterable of code strings like ['ROT', 'RZU'], got {disable!r}") from None
    unknown = off - CODES
    if unknown:
        raise ValueError(f"unknown augmentation code(s) {sorted(unknown)} in disable; known codes: {sorted(CODES)}")
    transforms = PRESETS[name]()
    absent = sorted(off - {c for t in transforms for c in t.codes})
    if absent:  # allowed (one disable list for several presets), but never silent
        warnings.warn(f"preset {name!r} has no {', '.join(absent)}: nothing disabled for it "
                      f"(its codes: {', '.join(dict.fromkeys(c for t in transforms for c in t.codes))})", stacklevel=2)
    kept = (t.without(off) for t in transforms)
    return Pipeline([t for t in kept if t is not None], **pipeline_options)

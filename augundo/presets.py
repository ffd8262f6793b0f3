"""The AugUndo supplement's augmentation schemes by name (Sec. B), and ablation by code (Table 2).

Every augmentation is applied with probability 0.5 per sample ("All augmentations are applied
with a 50% probability", Sec. B). The supplement gives one resize range per scheme (e.g.
0.8-1.2); it is split at 1 into ``ResizeDown`` (RZD) and ``ResizeUp`` (RZU), the two codes of
its ablation, each drawn independently (both applied compose into one zoom).
"""
from __future__ import annotations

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
    ResizeDown,
    ResizeUp,
    Rotate,
    Saturation,
    Transform,
    Translate,
    VerticalFlip,
)


def _colour() -> list[Transform]:
    return [Brightness((0.5, 1.5)), Contrast((0.5, 1.5)), Saturation((0.5, 1.5)), Hue((-0.1, 0.1))]


def _occlusion() -> list[Transform]:
    return [PatchRemoval(density=(0.001, 0.005), size=5), PointRemoval(rate=(0.6, 0.7))]


PRESETS: dict[str, Callable[[], list[Transform]]] = {
    # KITTI monocular: colour jitter, rotation +-30 deg, translation up to 30%, horizontal flip.
    "kitti-mono": lambda: _colour() + [HorizontalFlip(), Translate(0.3), Rotate((-30.0, 30.0))],
    # VOID monocular: colour jitter, rotation +-10 deg, horizontal flip, resize 0.8-1.
    "void-mono": lambda: _colour() + [HorizontalFlip(), Rotate((-10.0, 10.0)), ResizeDown((0.8, 1.0))],
    # KITTI completion: colour, 5x5 patches on 0.1-0.5% of pixels, 60-70% point removal,
    # horizontal flip, translation up to 10%, resize 0.8-1.2, rotation +-20 deg.
    "kitti-completion": lambda: _colour() + _occlusion() + [
        HorizontalFlip(), Translate(0.1), ResizeDown((0.8, 1.0)), ResizeUp((1.0, 1.2)), Rotate((-20.0, 20.0))],
    # VOID completion (KBNet/FusionNet): colour, occlusion, h+v flips, translation 10%,
    # rotation +-25 deg, resize 0.6-1.1.
    "void-completion": lambda: _colour() + _occlusion() + [
        HorizontalFlip(), VerticalFlip(), Translate(0.1), Rotate((-25.0, 25.0)),
        ResizeDown((0.6, 1.0)), ResizeUp((1.0, 1.1))],
    # The conventional scheme (Table 2, italic row): colour jitter + horizontal flip.
    "standard": lambda: _colour() + [HorizontalFlip()],
}


def preset(name: str, disable: Iterable[str] = (), **pipeline_options) -> Pipeline:
    """A :class:`Pipeline` with the paper's ranges, minus the transforms whose codes are disabled.

    Args:
        name: one of ``"kitti-mono"``, ``"void-mono"``, ``"kitti-completion"``,
            ``"void-completion"``, ``"standard"``.
        disable: paper codes to leave out (BRI CON SAT HUE FLP TRN ROT RZD RZU RMP RMI, and
            GAM NOI); ``"FLP"`` removes both flips.
        **pipeline_options: passed to :class:`Pipeline` (``image_padding``, ``scale_depth``).

    Example:
        >>> import augundo
        >>> augundo.preset("void-completion", disable=["ROT", "RZU"]).codes
        ['BRI', 'CON', 'SAT', 'HUE', 'RMI', 'RMP', 'FLP', 'FLP', 'TRN', 'RZD']
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    if isinstance(disable, str):
        disable = [c for c in disable.replace(",", " ").split() if c]
    try:
        off = {c.upper() for c in disable}
    except (TypeError, AttributeError):
        raise TypeError(f"disable must be an iterable of code strings like ['ROT', 'RZU'], got {disable!r}") from None
    unknown = off - CODES
    if unknown:
        raise ValueError(f"unknown augmentation code(s) {sorted(unknown)} in disable; known codes: {sorted(CODES)}")
    return Pipeline([t for t in PRESETS[name]() if t.code not in off], **pipeline_options)

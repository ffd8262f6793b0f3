"""The transforms: each holds its range and per-sample probability ``p`` and can

* ``sample(batch, generator)`` -> a dict of per-sample CPU tensors (shape (B,)), always with
  an ``"applied"`` bool entry; samples that are not applied get the identity value;
* turn those parameters into what the :class:`~augundo.Pipeline` fuses:
  a colour matrix and offset (:class:`ColourTransform`), a pixel op (:class:`ImageTransform`),
  a point-keep mask (:class:`PointTransform`) or a (B,3,3) geometric matrix
  (:class:`GeometricTransform`).

A transform never touches a tensor it was not given and keeps no state between calls: the
parameters it drew live in the :class:`~augundo.Record`, which is enough to replay it.
Each class carries the augmentation code of the AugUndo supplement (Table 2) in ``.code``.

Parameters are drawn in float64 on the CPU from an explicit ``torch.Generator``; the seeds of
the pixel-level randomness (noise, patch centres, dropped points) are drawn from it too and
stored, so a replay regenerates the same noise on the same device bit for bit.
"""
from __future__ import annotations

import math
from typing import ClassVar

import torch

from . import functional as Fn

Params = dict[str, torch.Tensor]

_SEED_HIGH = 2**62


def _check_p(p: float) -> float:
    if not isinstance(p, (int, float)) or isinstance(p, bool) or not 0.0 <= float(p) <= 1.0:
        raise ValueError(f"p must be a number in [0, 1], got {p!r}")
    return float(p)


def _check_range(name: str, value, low: float | None = None, high: float | None = None) -> tuple[float, float]:
    """Validate a ``(lo, hi)`` parameter range, naming the parameter in the error."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (lo, hi) of numbers, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if lo > hi:
        raise ValueError(f"{name} is reversed: lo={lo} > hi={hi}")
    if (low is not None and lo < low) or (high is not None and hi > high):
        raise ValueError(f"{name} must lie within [{low}, {high}], got ({lo}, {hi})")
    return lo, hi


def _seed(generator: torch.Generator) -> torch.Tensor:
    return torch.randint(0, _SEED_HIGH, (1,), generator=generator, dtype=torch.int64)


def device_generator(seed: torch.Tensor, device: torch.device) -> torch.Generator:
    """A generator on ``device`` seeded from a recorded seed (replays bit for bit there)."""
    return torch.Generator(device=device).manual_seed(int(seed.item()))


class Transform:
    """Base: a code, a probability ``p`` drawn per sample, and a uniform parameter range."""

    code: ClassVar[str] = ""
    param: ClassVar[str] = "value"  # name of the sampled value in the params dict
    identity: ClassVar[float] = 0.0  # its value where the transform is not applied
    seeded: ClassVar[bool] = False  # whether apply() needs pixel-level randomness

    def __init__(self, value_range: tuple[float, float], p: float) -> None:
        self.range = value_range
        self.p = _check_p(p)

    def sample(self, batch: int, generator: torch.Generator) -> Params:
        """Draw per-sample parameters: ``applied`` (B,) bool and the value (B,) float64."""
        applied = torch.rand(batch, generator=generator, dtype=torch.float64) < self.p
        lo, hi = self.range
        value = lo + (hi - lo) * torch.rand(batch, generator=generator, dtype=torch.float64)
        params = {"applied": applied, self.param: torch.where(applied, value, self.identity)}
        if self.seeded:
            params["seed"] = _seed(generator)
        return params

    def settings(self) -> dict:
        """Fixed settings that change what ``apply`` does (beyond the drawn parameters)."""
        return {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.param}={self.range}, p={self.p})"


# --------------------------------------------------------------------------- photometric


class ColourTransform(Transform):
    """A colour op that is affine in RGB: it composes into one 3x3 matrix + offset per sample."""

    def compose(self, params: Params, matrix: torch.Tensor, offset: torch.Tensor, mean: torch.Tensor | None):
        """Return ``(M', o')`` of ``this o (M x + o)``. ``mean`` (B,3) is the input image's mean RGB."""
        raise NotImplementedError


class Brightness(ColourTransform):
    """Multiply RGB by a per-sample factor (BRI). ``factor``: range, >= 0."""

    code, param, identity = "BRI", "factor", 1.0

    def __init__(self, factor: tuple[float, float] = (0.5, 1.5), p: float = 0.5) -> None:
        super().__init__(_check_range("factor", factor, 0.0), p)

    def compose(self, params, matrix, offset, mean):
        f = params["factor"]
        return f[:, None, None] * matrix, f[:, None] * offset


class Contrast(ColourTransform):
    """Blend with the image's mean luma (CON), as torchvision's adjust_contrast. ``factor`` >= 0."""

    code, param, identity = "CON", "factor", 1.0

    def __init__(self, factor: tuple[float, float] = (0.5, 1.5), p: float = 0.5) -> None:
        super().__init__(_check_range("factor", factor, 0.0), p)

    def compose(self, params, matrix, offset, mean):
        c = params["factor"]
        w = Fn.gray_weights()
        # mean luma of the image as it is at this point of the chain: w . (M mean + o)
        luma = ((matrix @ mean[:, :, None]).squeeze(-1) + offset) @ w
        return c[:, None, None] * matrix, c[:, None] * offset + ((1 - c) * luma)[:, None]


class Saturation(ColourTransform):
    """Blend each pixel with its luma (SAT). ``factor`` >= 0; 0 gives grey."""

    code, param, identity = "SAT", "factor", 1.0

    def __init__(self, factor: tuple[float, float] = (0.5, 1.5), p: float = 0.5) -> None:
        super().__init__(_check_range("factor", factor, 0.0), p)

    def compose(self, params, matrix, offset, mean):
        s = Fn.saturation_matrix(params["factor"])
        return s @ matrix, (s @ offset[:, :, None]).squeeze(-1)


class Hue(ColourTransform):
    """Rotate the hue (HUE) by ``shift`` of the hue circle, shift in [-0.5, 0.5] (a YIQ rotation)."""

    code, param, identity = "HUE", "shift", 0.0

    def __init__(self, shift: tuple[float, float] = (-0.1, 0.1), p: float = 0.5) -> None:
        super().__init__(_check_range("shift", shift, -0.5, 0.5), p)

    def compose(self, params, matrix, offset, mean):
        r = Fn.hue_matrix(params["shift"])
        return r @ matrix, (r @ offset[:, :, None]).squeeze(-1)


class ImageTransform(Transform):
    """A pixel op that is not affine in colour; applied where it stands in the chain."""

    def apply(self, image: torch.Tensor, params: Params, inplace: bool = False) -> torch.Tensor:
        """(B,3,H,W) float in [0,1] -> (B,3,H,W); a new tensor unless ``inplace`` (caller owns it)."""
        raise NotImplementedError


class Gamma(ImageTransform):
    """``x ** gamma`` per sample (GAM). ``gamma`` > 0."""

    code, param, identity = "GAM", "gamma", 1.0

    def __init__(self, gamma: tuple[float, float] = (0.8, 1.2), p: float = 0.5) -> None:
        lo, hi = _check_range("gamma", gamma, 0.0)
        if lo <= 0:
            raise ValueError(f"gamma must be > 0, got ({lo}, {hi})")
        super().__init__((lo, hi), p)

    def apply(self, image, params, inplace=False):
        g = params["gamma"].to(image.device, image.dtype)[:, None, None, None]
        return image.pow_(g) if inplace else image.pow(g)  # input is in [0, 1]: every op before clamps


class GaussianNoise(ImageTransform):
    """Add zero-mean Gaussian noise of per-sample ``std`` (NOI), then clamp to [0, 1]."""

    code, param, identity, seeded = "NOI", "std", 0.0, True

    def __init__(self, std: tuple[float, float] = (0.0, 0.05), p: float = 0.5) -> None:
        super().__init__(_check_range("std", std, 0.0), p)

    def apply(self, image, params, inplace=False):
        gen = device_generator(params["seed"], image.device)
        noise = torch.randn(image.shape, generator=gen, device=image.device, dtype=image.dtype)
        noise.mul_(params["std"].to(image.device, image.dtype)[:, None, None, None])
        out = image.add_(noise) if inplace else image + noise
        return out.clamp_(0.0, 1.0)


class PatchRemoval(ImageTransform):
    """Zero ``size x size`` patches centred on a ``density`` fraction of the pixels (RMI).

    The supplement's 0.1%-0.5% of pixels with 5x5 patches removes about 2.5%-12.5% of the image.
    Centres are drawn uniformly (with replacement) from a recorded seed.
    """

    code, param, identity, seeded = "RMI", "density", 0.0, True

    def __init__(self, density: tuple[float, float] = (0.001, 0.005), size: int = 5, p: float = 0.5) -> None:
        if not isinstance(size, int) or isinstance(size, bool) or size < 1 or size % 2 == 0:
            raise ValueError(f"size must be an odd positive int, got {size!r}")
        super().__init__(_check_range("density", density, 0.0, 1.0), p)
        self.size = size

    def pixels(self, params: Params, shape: torch.Size, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """The removed pixels: ``(sample (M,1), flat pixel (M,P*P))`` index tensors.

        Each sample draws exactly ``round(density * H * W)`` centres (uniform, with replacement).
        """
        b, _, h, w = shape
        count = (params["density"] * (h * w)).round().long()
        gen = device_generator(params["seed"], device)
        centres = torch.randint(0, h * w, (int(count.sum()),), generator=gen, device=device)
        sample = torch.repeat_interleave(torch.arange(b, device=device), count.to(device))
        return sample[:, None], Fn.patch_pixels(centres, (h, w), self.size)

    def apply(self, image, params, inplace=False):
        out = image if inplace and image.is_contiguous() else image.clone(memory_format=torch.contiguous_format)
        if bool(params["applied"].any()):
            b, c, h, w = out.shape
            sample, pixel = self.pixels(params, out.shape, out.device)
            out.view(b, c, h * w).permute(0, 2, 1)[sample, pixel] = 0.0  # touches only the patches
        return out

    def settings(self) -> dict:
        return {"size": self.size}

    def __repr__(self) -> str:
        return f"PatchRemoval(density={self.range}, size={self.size}, p={self.p})"


class PointTransform(Transform):
    """An op on the sparse points: returns which points to keep."""

    def keep(self, points: Fn.Points, params: Params) -> torch.Tensor:
        """(N,) bool over the points, True to keep the point."""
        raise NotImplementedError


class PointRemoval(PointTransform):
    """Drop a per-sample ``rate`` fraction of the sparse depth points (RMP).

    Each point's draw is a hash of (seed, its sample and pixel), so which points of a sample are
    dropped does not depend on the other samples' points.
    """

    code, param, identity, seeded = "RMP", "rate", 0.0, True

    def __init__(self, rate: tuple[float, float] = (0.6, 0.7), p: float = 0.5) -> None:
        super().__init__(_check_range("rate", rate, 0.0, 1.0), p)

    def keep(self, points, params):
        u = Fn.hash_uniform(points.flat, int(params["seed"].item()))
        return u >= params["rate"].to(u.device, u.dtype)[points.b]


# --------------------------------------------------------------------------- geometric


class GeometricTransform(Transform):
    """A spatial op expressed as a (B,3,3) map of continuous pixel coordinates, original -> augmented."""

    def matrix(self, params: Params, size: tuple[int, int]) -> torch.Tensor:
        raise NotImplementedError


class _Flip(GeometricTransform):
    axis: ClassVar[int] = 0  # 0: x (horizontal flip), 1: y (vertical flip)
    code = "FLP"

    def __init__(self, p: float = 0.5) -> None:
        super().__init__((0.0, 0.0), p)

    def sample(self, batch, generator):
        return {"applied": torch.rand(batch, generator=generator, dtype=torch.float64) < self.p}

    def matrix(self, params, size):
        applied = params["applied"]
        m = Fn.eye(applied.shape[0])
        extent = float(size[1] if self.axis == 0 else size[0])
        m[:, self.axis, self.axis] = torch.where(applied, -1.0, 1.0)
        m[:, self.axis, 2] = torch.where(applied, extent, 0.0)
        return m

    def __repr__(self) -> str:
        return f"{type(self).__name__}(p={self.p})"


class HorizontalFlip(_Flip):
    """``x -> W - x`` (FLP). Exact: applied and undone with index ops."""

    axis = 0


class VerticalFlip(_Flip):
    """``y -> H - y`` (FLP). Exact: applied and undone with index ops."""

    axis = 1


class Translate(GeometricTransform):
    """Shift by up to ``fraction`` of W in x and of H in y, independently per axis (TRN)."""

    code = "TRN"

    def __init__(self, fraction: float = 0.1, p: float = 0.5) -> None:
        if not isinstance(fraction, (int, float)) or isinstance(fraction, bool) or not 0.0 <= fraction < 1.0:
            raise ValueError(f"fraction must be a number in [0, 1), got {fraction!r}")
        super().__init__((-float(fraction), float(fraction)), p)
        self.fraction = float(fraction)

    def sample(self, batch, generator):
        applied = torch.rand(batch, generator=generator, dtype=torch.float64) < self.p
        lo, hi = self.range
        t = lo + (hi - lo) * torch.rand(batch, 2, generator=generator, dtype=torch.float64)
        t = torch.where(applied[:, None], t, 0.0)
        return {"applied": applied, "tx": t[:, 0], "ty": t[:, 1]}

    def matrix(self, params, size):
        h, w = size
        return Fn.translation(params["tx"] * w, params["ty"] * h)

    def __repr__(self) -> str:
        return f"Translate(fraction={self.fraction}, p={self.p})"


class Rotate(GeometricTransform):
    """Rotate about the image centre by ``degrees`` (ROT), counter-clockwise as displayed."""

    code, param, identity = "ROT", "angle", 0.0

    def __init__(self, degrees: tuple[float, float] = (-10.0, 10.0), p: float = 0.5) -> None:
        super().__init__(_check_range("degrees", degrees, -180.0, 180.0), p)

    def matrix(self, params, size):
        a = torch.deg2rad(params["angle"])
        c, s = torch.cos(a), torch.sin(a)
        lin = torch.stack([torch.stack([c, s], -1), torch.stack([-s, c], -1)], -2)
        return Fn.about_centre(lin, size)


class _Resize(GeometricTransform):
    param, identity = "scale", 1.0

    def matrix(self, params, size):
        s = params["scale"]
        return Fn.about_centre(s[:, None, None] * torch.eye(2, dtype=s.dtype), size)


class ResizeDown(_Resize):
    """Zoom out about the centre by ``scale`` <= 1 (RZD); the output keeps the input size."""

    code = "RZD"

    def __init__(self, scale: tuple[float, float] = (0.8, 1.0), p: float = 0.5) -> None:
        lo, hi = _check_range("scale", scale, None, 1.0)
        if lo <= 0:
            raise ValueError(f"scale must be > 0, got ({lo}, {hi})")
        super().__init__((lo, hi), p)


class ResizeUp(_Resize):
    """Zoom in about the centre by ``scale`` >= 1 (RZU); the output keeps the input size."""

    code = "RZU"

    def __init__(self, scale: tuple[float, float] = (1.0, 1.2), p: float = 0.5) -> None:
        super().__init__(_check_range("scale", scale, 1.0, None), p)


TRANSFORMS: dict[str, type[Transform]] = {
    cls.__name__: cls
    for cls in (
        Brightness, Contrast, Saturation, Hue, Gamma, GaussianNoise, PatchRemoval, PointRemoval,
        HorizontalFlip, VerticalFlip, Translate, Rotate, ResizeDown, ResizeUp,
    )
}
CODES = frozenset(cls.code for cls in TRANSFORMS.values())

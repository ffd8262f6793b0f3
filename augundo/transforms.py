"""The transforms: each holds its range and per-sample probability ``p`` and can

* ``sample(batch, generator)`` -> a dict of per-sample CPU tensors (shape (B,)), always with
  an ``"applied"`` bool entry, and for the seeded ops (noise, patch and point removal) a
  ``"seed"`` of shape (1,); samples that are not applied get the identity value;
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
import numbers
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import torch

from . import _functional as Fn
from . import geometry

Params = dict[str, torch.Tensor]

_SEED_HIGH = 2**62


def is_number(x: object) -> bool:
    """A real number that is not a bool: Python int/float and numpy scalars (np.float32, np.int64)."""
    return isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))


def is_integer(x: object) -> bool:
    """An integer that is not a bool: Python int and numpy integer scalars."""
    return isinstance(x, numbers.Integral) and not isinstance(x, (bool, np.bool_))


def is_flag(x: object) -> bool:
    """A bool: Python's and numpy's."""
    return isinstance(x, (bool, np.bool_))


def _odd_size_problem(size: object) -> str | None:
    """What is wrong with a patch size (an odd positive int), or None."""
    if not is_integer(size) or size < 1 or size % 2 == 0:
        return f"size must be an odd positive int, got {size!r}"
    return None


def _check_p(p: float) -> float:
    if not is_number(p) or not 0.0 <= float(p) <= 1.0:
        raise ValueError(f"p must be a number in [0, 1], got {p!r}")
    return float(p)


def _check_range(name: str, value) -> tuple[float, float]:
    """Validate a ``(lo, hi)`` parameter range of finite numbers, naming the parameter in the error."""
    try:
        lo, hi = (float(v) for v in value)
        if not all(is_number(v) for v in value):
            raise TypeError
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (lo, hi) of numbers, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if lo > hi:
        raise ValueError(f"{name} is reversed: lo={lo} > hi={hi}")
    return lo, hi


def _interval(lo: float, hi: float, open_low: bool) -> str:
    """``[0, 1]``, ``(0, 1]``, ``(0, inf)``: how an error message writes a domain."""
    return f"{'(' if open_low or math.isinf(lo) else '['}{lo:g}, {hi:g}{')' if math.isinf(hi) else ']'}"


def _seed(generator: torch.Generator) -> torch.Tensor:
    return torch.randint(0, _SEED_HIGH, (1,), generator=generator, dtype=torch.int64)


def device_generator(seed: torch.Tensor, device: torch.device) -> torch.Generator:
    """A generator on ``device`` seeded from a recorded seed (replays bit for bit there)."""
    return torch.Generator(device=device).manual_seed(int(seed.item()))


_OWN: dict[str, type] = {}  # transforms defined outside augundo, by class name (records name their ops so)


class Transform:
    """Base: a code, a probability ``p`` drawn per sample, and a uniform parameter range.

    A subclass defined outside augundo is registered by its class name when it is defined, so
    that its records copy, pickle and come back from :meth:`Record.from_dict` like augundo's own
    (the process that reads them must have defined the class, as for pickle). Its name must not
    be one of augundo's transforms' names; a later class of the same name replaces an earlier one.
    """

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if cls.__module__.split(".")[0] == "augundo":
            return
        if cls.__name__ in TRANSFORMS:
            raise TypeError(f"a transform of your own cannot be named {cls.__name__}, as augundo's is: records name "
                            f"their transforms by class name; give {cls.__module__}.{cls.__qualname__} another name")
        _OWN[cls.__name__] = cls

    code: ClassVar[str] = ""
    param: ClassVar[str] = "value"  # name of the sampled value in the params dict
    identity: ClassVar[float] = 0.0  # its value where the transform is not applied
    seeded: ClassVar[bool] = False  # whether apply() needs pixel-level randomness
    # values a recorded parameter may take (a record from elsewhere is checked against it)
    domain: ClassVar[tuple[float, float]] = (-math.inf, math.inf)
    domain_excludes_low: ClassVar[bool] = False  # e.g. gamma, scale: > 0, not >= 0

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

    @classmethod
    def record_codes(cls) -> tuple[str, ...]:
        """The codes a record of this transform may carry (:attr:`code`; a resize's depend on its range)."""
        return (cls.code,)

    @classmethod
    def param_keys(cls) -> tuple[str, ...]:
        """The entries ``sample`` returns, which a record of this transform must hold (and no others)."""
        return ("applied", cls.param) + (("seed",) if cls.seeded else ())

    @classmethod
    def _domain_range(cls, name: str, value) -> tuple[float, float]:
        """A constructor's ``(lo, hi)`` checked against :attr:`domain`, the same bounds a record's
        parameters are checked against (:meth:`check_params`)."""
        lo_d, hi_d = cls.domain
        lo, hi = _check_range(name, value)
        if lo < lo_d or (cls.domain_excludes_low and lo <= lo_d) or hi > hi_d:
            raise ValueError(f"{name} must lie within {_interval(lo_d, hi_d, cls.domain_excludes_low)}, got ({lo}, {hi})")
        return lo, hi

    @classmethod
    def check_params(cls, params: Params) -> str | None:
        """What is wrong with recorded ``params`` for this transform (non-finite or outside
        :attr:`domain`), or None. Shapes and dtypes are the record's concern."""
        lo, hi = cls.domain
        applied = params.get("applied")
        for key, v in params.items():
            if key in ("applied", "seed") or not v.is_floating_point():
                continue
            if not bool(torch.isfinite(v).all()):
                return f"param {key!r} is not finite: {v.tolist()}"
            if key == cls.param and bool(((v <= lo) if cls.domain_excludes_low else (v < lo)).any() | (v > hi).any()):
                bound = "(" if cls.domain_excludes_low else "["
                return f"param {key!r} must lie in {bound}{lo}, {hi}], got {v.tolist()}"
            if applied is not None and bool((v[~applied] != cls.identity).any()):
                # sample() writes the identity where a sample is not applied; anything else was edited
                return (f"param {key!r} must be the identity {cls.identity} where 'applied' is false, "
                        f"got {v.tolist()} with applied {applied.tolist()}")
        return None

    @classmethod
    def check_settings(cls, settings: Mapping[str, Any]) -> str | None:
        """What is wrong with recorded fixed ``settings`` (see :meth:`settings`), or None."""
        return f"takes no settings, got {dict(settings)!r}" if settings else None

    @property
    def codes(self) -> tuple[str, ...]:
        """The paper codes this transform stands for (one, except a resize spanning 1)."""
        return (self.code,)

    def without(self, codes: frozenset[str]) -> "Transform | None":
        """This transform with the given paper codes disabled: itself, or None when removed."""
        return None if self.code in codes else self

    def settings(self) -> dict:
        """Fixed settings that change what ``apply`` does (beyond the drawn parameters)."""
        return {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.param}={self.range}, p={self.p})"


# --------------------------------------------------------------------------- photometric


class ImageTransform(Transform):
    """A pixel op on the image, applied where it stands in the chain (original frame)."""

    def apply(self, image: torch.Tensor, params: Params, inplace: bool = False) -> torch.Tensor:
        """(B,3,H,W) float in [0,1] -> (B,3,H,W); a new tensor unless ``inplace`` (caller owns it)."""
        raise NotImplementedError


class ColourTransform(ImageTransform):
    """A colour op as torchvision defines it, applied in sequence and clamped to [0, 1].

    Only the applied samples are touched: on the CPU each run of consecutive applied samples is
    a view of the batch, worked on in place (no gather, no scatter); on other devices the applied
    samples are gathered once and written back. When every sample is applied the op runs on the
    whole batch at once. (The hue kernel used to gather on the CPU too; with its work buffers, one
    call per run is faster: 3.95 against 4.6 ms for 8x3x192x640 at p = 0.5, Zen 3, 2 threads.)
    """

    def kernel(self, image: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """In place on ``image`` (B,3,H,W), one value (B,) per sample; returns ``image`` (a new
        tensor instead when autograd watches ``image``: :func:`augundo._functional.tracked`)."""
        raise NotImplementedError

    def apply(self, image, params, inplace=False):
        applied, value = params["applied"], params[self.param]
        if Fn.tracked(image):  # autograd watches: the kernels return new tensors, nothing in place
            if bool(applied.all()):
                return self.kernel(image, value)
            idx = applied.nonzero().squeeze(1)
            ix = idx.to(image.device)
            return image.index_copy(0, ix, self.kernel(image.index_select(0, ix), value[idx]))
        out = image if inplace and image.is_contiguous() else image.clone(memory_format=torch.contiguous_format)
        if bool(applied.all()):
            return self.kernel(out, value)
        idx = applied.nonzero().squeeze(1)
        if idx.numel() == 0:
            return out
        runs = Fn.runs(idx.tolist())
        if out.device.type == "cpu":
            for start, stop in runs:
                self.kernel(out[start:stop], value[start:stop])
            return out
        ix = idx.to(out.device)
        out.index_copy_(0, ix, self.kernel(out.index_select(0, ix), value[idx]))
        return out


class Brightness(ColourTransform):
    """``clamp(f x, 0, 1)`` with a per-sample factor (BRI), as torchvision's adjust_brightness.
    ``factor``: range, >= 0."""

    code, param, identity = "BRI", "factor", 1.0
    domain = (0.0, math.inf)

    def __init__(self, factor: tuple[float, float] = (0.5, 1.5), p: float = 0.5) -> None:
        super().__init__(self._domain_range("factor", factor), p)

    def kernel(self, image, value):
        return Fn.brightness_(image, value)


class Contrast(ColourTransform):
    """``clamp(c x + (1 - c) m, 0, 1)`` with ``m`` the mean luma of the image at this point of the
    chain (CON), as torchvision's adjust_contrast. ``factor`` >= 0."""

    code, param, identity = "CON", "factor", 1.0
    domain = (0.0, math.inf)

    def __init__(self, factor: tuple[float, float] = (0.5, 1.5), p: float = 0.5) -> None:
        super().__init__(self._domain_range("factor", factor), p)

    def kernel(self, image, value):
        return Fn.contrast_(image, value)


class Saturation(ColourTransform):
    """``clamp(s x + (1 - s) gray(x), 0, 1)`` per pixel (SAT), as torchvision's adjust_saturation.
    ``factor`` >= 0; 0 gives grey."""

    code, param, identity = "SAT", "factor", 1.0
    domain = (0.0, math.inf)

    def __init__(self, factor: tuple[float, float] = (0.5, 1.5), p: float = 0.5) -> None:
        super().__init__(self._domain_range("factor", factor), p)

    def kernel(self, image, value):
        return Fn.saturation_(image, value)


class Hue(ColourTransform):
    """Shift the HSV hue by ``shift`` of the hue circle (HUE), shift in [-0.5, 0.5], as
    torchvision's adjust_hue (and ``kornia.enhance.adjust_hue`` with ``2*pi*shift``): value and
    saturation are kept, a pure red shifted by 0.1 becomes (1.0, 0.6, 0.0)."""

    code, param, identity = "HUE", "shift", 0.0
    domain = (-0.5, 0.5)

    def __init__(self, shift: tuple[float, float] = (-0.1, 0.1), p: float = 0.5) -> None:
        super().__init__(self._domain_range("shift", shift), p)

    def kernel(self, image, value):
        return Fn.hue_(image, value)


class Gamma(ImageTransform):
    """``x ** gamma`` per sample (GAM). ``gamma`` > 0.

    When autograd records the image, a black pixel's gradient is 0: ``x ** g`` has no finite
    derivative at 0 for g < 1, and an inf there would make the whole backward pass NaN.
    """

    code, param, identity = "GAM", "gamma", 1.0
    domain, domain_excludes_low = (0.0, math.inf), True

    def __init__(self, gamma: tuple[float, float] = (0.8, 1.2), p: float = 0.5) -> None:
        super().__init__(self._domain_range("gamma", gamma), p)

    def apply(self, image, params, inplace=False):
        g = Fn.per_sample(params["gamma"], image)
        if image.requires_grad:  # the same values; 0 ** g's derivative (inf for g < 1) becomes 0
            lit = image > 0
            return torch.where(lit, torch.where(lit, image, 1.0).pow(g), 0.0)
        return image.pow_(g) if inplace else image.pow(g)  # input is in [0, 1]: every op before clamps


class GaussianNoise(ImageTransform):
    """Add zero-mean Gaussian noise of per-sample ``std`` (NOI), then clamp to [0, 1]."""

    code, param, identity, seeded = "NOI", "std", 0.0, True
    domain = (0.0, math.inf)

    def __init__(self, std: tuple[float, float] = (0.0, 0.05), p: float = 0.5) -> None:
        super().__init__(self._domain_range("std", std), p)

    def apply(self, image, params, inplace=False):
        gen = device_generator(params["seed"], image.device)
        noise = torch.randn(image.shape, generator=gen, device=image.device, dtype=image.dtype)
        noise.mul_(Fn.per_sample(params["std"], image))
        out = image.add_(noise) if inplace else image + noise
        return out.clamp_(0.0, 1.0)


class PatchRemoval(ImageTransform):
    """Zero ``size x size`` patches centred on a ``density`` fraction of the pixels (RMI).

    The supplement's 0.1%-0.5% of pixels with 5x5 patches removes about 2.4%-11.6% of the image
    (25 pixels a centre, less where patches overlap: 0.0244 and 0.1158 measured at 128x416).
    Centres are drawn uniformly (with replacement) from a recorded seed.
    """

    code, param, identity, seeded = "RMI", "density", 0.0, True
    domain = (0.0, 1.0)

    def __init__(self, density: tuple[float, float] = (0.001, 0.005), size: int = 5, p: float = 0.5) -> None:
        problem = _odd_size_problem(size)
        if problem:
            raise ValueError(problem)
        super().__init__(self._domain_range("density", density), p)
        self.size = int(size)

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
            first = (sample * (c * h * w) + pixel).reshape(-1)  # flat indices of channel 0's removed pixels
            flat = out.view(-1)
            for k in range(c):  # index_fill_ of a 1-d view: touches only the patches, 1.6x faster than an
                flat.index_fill_(0, first + k * (h * w), 0.0)  # index_put on the (B, HW, C) permuted view
        return out

    def settings(self) -> dict:
        return {"size": self.size}

    @classmethod
    def check_settings(cls, settings: Mapping[str, Any]) -> str | None:
        if set(settings) != {"size"} or _odd_size_problem(settings["size"]):
            return f"settings must be {{'size': an odd positive int}}, got {dict(settings)!r}"
        return None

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
    domain = (0.0, 1.0)

    def __init__(self, rate: tuple[float, float] = (0.6, 0.7), p: float = 0.5) -> None:
        super().__init__(self._domain_range("rate", rate), p)

    def keep(self, points, params):
        u = Fn.hash_uniform(points.flat, int(params["seed"].item()))
        return u >= params["rate"].to(u.dtype).to(u.device)[points.b]


# --------------------------------------------------------------------------- geometric


class GeometricTransform(Transform):
    """A spatial op expressed as a (B,3,3) map of continuous pixel coordinates, original -> augmented.

    ``matrix`` is a classmethod: the map depends only on the drawn parameters and the image
    size, so a record can be checked against its parameters without the transform's settings.
    """

    @classmethod
    def matrix(cls, params: Params, size: tuple[int, int]) -> torch.Tensor:
        raise NotImplementedError


class _Flip(GeometricTransform):
    axis: ClassVar[int] = 0  # 0: x (horizontal flip), 1: y (vertical flip)
    code = "FLP"

    def __init__(self, p: float = 0.5) -> None:
        super().__init__((0.0, 0.0), p)

    def sample(self, batch, generator):
        return {"applied": torch.rand(batch, generator=generator, dtype=torch.float64) < self.p}

    @classmethod
    def param_keys(cls):
        return ("applied",)

    @classmethod
    def matrix(cls, params, size):
        h, w = size
        return geometry.hflip(params["applied"], w) if cls.axis == 0 else geometry.vflip(params["applied"], h)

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
        if not is_number(fraction) or not 0.0 <= float(fraction) < 1.0:
            raise ValueError(f"fraction must be a number in [0, 1), got {fraction!r}")
        super().__init__((-float(fraction), float(fraction)), p)
        self.fraction = float(fraction)

    def sample(self, batch, generator):
        applied = torch.rand(batch, generator=generator, dtype=torch.float64) < self.p
        lo, hi = self.range
        t = lo + (hi - lo) * torch.rand(batch, 2, generator=generator, dtype=torch.float64)
        t = torch.where(applied[:, None], t, 0.0)
        return {"applied": applied, "tx": t[:, 0], "ty": t[:, 1]}

    @classmethod
    def param_keys(cls):
        return ("applied", "tx", "ty")

    @classmethod
    def matrix(cls, params, size):
        h, w = size
        return geometry.translation(params["tx"] * w, params["ty"] * h)

    def __repr__(self) -> str:
        return f"Translate(fraction={self.fraction}, p={self.p})"


class Rotate(GeometricTransform):
    """Rotate about the image centre by ``degrees`` (ROT), counter-clockwise as displayed."""

    code, param, identity = "ROT", "angle", 0.0
    domain = (-180.0, 180.0)

    def __init__(self, degrees: tuple[float, float] = (-10.0, 10.0), p: float = 0.5) -> None:
        super().__init__(self._domain_range("degrees", degrees), p)

    @classmethod
    def matrix(cls, params, size):
        return geometry.rotation(params["angle"], size)

    def __repr__(self) -> str:  # the constructor's keyword (the drawn parameter is "angle")
        return f"Rotate(degrees={self.range}, p={self.p})"


class Resize(GeometricTransform):
    """Zoom about the image centre by one factor ``scale`` drawn uniformly over the whole range,
    applied with probability ``p``; the output keeps the input size.

    A range that spans 1 (the supplement's "resize factor between 0.8 to 1.2") is ONE decision:
    with ``p = 0.5`` half the samples are resized, by a factor uniform over 0.8-1.2. It stands
    for both ablation codes: RZD (the factors below 1, a zoom-out) and RZU (above 1, a zoom-in);
    disabling one keeps the other side of the range (``without``). A range on one side of 1 has
    that side's code.
    """

    param, identity = "scale", 1.0
    domain, domain_excludes_low = (0.0, math.inf), True

    def __init__(self, scale: tuple[float, float] = (0.8, 1.2), p: float = 0.5) -> None:
        lo, hi = self._domain_range("scale", scale)
        super().__init__((lo, hi), p)
        self.code = "RZU" if lo >= 1.0 else "RZD" if hi <= 1.0 else "RZD+RZU"

    @property
    def codes(self) -> tuple[str, ...]:
        return tuple(self.code.split("+"))

    @classmethod
    def record_codes(cls) -> tuple[str, ...]:
        return ("RZD", "RZU", "RZD+RZU")

    def without(self, codes):
        if not set(self.codes) & set(codes):
            return self
        lo, hi = self.range
        if lo < 1.0 and "RZD" not in codes:  # keep the zoom-out side
            return Resize((lo, min(hi, 1.0)), self.p)
        if hi > 1.0 and "RZU" not in codes:  # keep the zoom-in side
            return Resize((max(lo, 1.0), hi), self.p)
        return None

    @classmethod
    def matrix(cls, params, size):
        return geometry.scaling(params["scale"], size)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(scale={self.range}, p={self.p})"


class ResizeDown(Resize):
    """Zoom out about the centre by ``scale`` <= 1 (RZD); the output keeps the input size."""

    domain = (0.0, 1.0)  # with Resize's open low bound: (0, 1]

    def __init__(self, scale: tuple[float, float] = (0.8, 1.0), p: float = 0.5) -> None:
        super().__init__(scale, p)


class ResizeUp(Resize):
    """Zoom in about the centre by ``scale`` >= 1 (RZU); the output keeps the input size."""

    domain, domain_excludes_low = (1.0, math.inf), False

    def __init__(self, scale: tuple[float, float] = (1.0, 1.2), p: float = 0.5) -> None:
        super().__init__(scale, p)


def transform_class(name: str) -> type[Transform] | None:
    """The transform a record's op names: augundo's own, or one defined outside it (None if unknown)."""
    return TRANSFORMS.get(name) or _OWN.get(name)


TRANSFORMS: dict[str, type[Transform]] = {
    cls.__name__: cls
    for cls in (
        Brightness, Contrast, Saturation, Hue, Gamma, GaussianNoise, PatchRemoval, PointRemoval,
        HorizontalFlip, VerticalFlip, Translate, Rotate, Resize, ResizeDown, ResizeUp,
    )
}
# The supplement's ablation codes (Table 2), plus GAM and NOI for the two extra pixel ops.
CODES = frozenset(("BRI", "CON", "SAT", "HUE", "FLP", "TRN", "ROT", "RZD", "RZU", "RMP", "RMI", "GAM", "NOI"))

"""Pipeline: draws every transform's parameters, composes them, applies them once; replays.

Order of work (supplement Algorithm 1): photometric and occlusion ops act on the image in the
original frame, in the order they are listed (each colour op as torchvision defines it, clamped
to [0, 1] after every op); point removal acts on the sparse points; then all geometric ops of a
sample, composed into one matrix ``A = A_n ... A_1``, move everything once: the image by one
bilinear ``grid_sample`` (index ops for identity/flips), sparse points by a scatter that never
interpolates, dense depth and labels by nearest sampling, intrinsics by
``K' = T(-1/2) A T(1/2) K``. :func:`apply_matrix` does the geometric part with a matrix you
already have.
"""
from __future__ import annotations

import secrets
from collections.abc import Mapping, Sequence

import torch

from ._checks import check_batch, check_extra
from ._functional import Points, no_autocast, tracked
from .record import COLLISIONS, KINDS, PADDINGS, OpRecord, Record
from .transforms import (
    GeometricTransform,
    ImageTransform,
    Params,
    PointTransform,
    Transform,
    is_flag,
    is_integer,
)

_PADDINGS = PADDINGS


def make_generator(generator: torch.Generator | int | None) -> torch.Generator:
    """A CPU generator from a generator (returned as is), an int seed, or None (fresh entropy)."""
    if isinstance(generator, torch.Generator):
        if generator.device.type != "cpu":
            raise ValueError("generator must be a CPU torch.Generator (parameters are drawn on the CPU)")
        return generator
    if generator is None:
        generator = secrets.randbits(62)  # fresh entropy, no global RNG state touched
    if not is_integer(generator):
        raise TypeError(f"generator must be a torch.Generator, an int seed or None, got {type(generator).__name__}")
    if not 0 <= generator < 2**63:
        raise ValueError(f"generator seed must be in [0, 2**63), got {generator}")
    return torch.Generator().manual_seed(int(generator))


def _check_options(image_padding: str, scale_depth: bool, extra: Mapping[str, str] | None,
                   sparse_collisions: str) -> dict[str, str]:
    if image_padding not in _PADDINGS:
        raise ValueError(f"image_padding must be one of {_PADDINGS}, got {image_padding!r}")
    if not is_flag(scale_depth):
        raise TypeError(f"scale_depth must be True or False, got {scale_depth!r}")
    if sparse_collisions not in COLLISIONS:
        raise ValueError(f"sparse_collisions must be one of {COLLISIONS}, got {sparse_collisions!r}")
    if extra is None:
        return {}
    if not isinstance(extra, Mapping):
        raise TypeError(f"extra must map batch keys to kinds, e.g. {{'valid': 'label'}}, got {type(extra).__name__}")
    for key, kind in extra.items():
        if key in ("image", "sparse_depth", "depth", "intrinsics"):
            raise ValueError(f"extra key {key!r} is handled by the pipeline already; name only other keys")
        if kind not in KINDS:
            raise ValueError(f"extra[{key!r}] must be one of {KINDS}, got {kind!r}")
    return dict(extra)


class Pipeline:
    """A list of transforms applied as one batched, recorded augmentation.

    Args:
        transforms: the transforms, in order (see :mod:`augundo.transforms`).
        image_padding: how the image is filled outside the original view:
            ``"border"`` (default, the released AugUndo scripts' ``edge``), ``"zeros"`` or
            ``"reflection"``. Sparse and dense depth are always filled with 0 (no point).
        scale_depth: the camera-motion model of the zoom (supplement Table 7): depth is divided
            by the zoom ``s`` and the intrinsics keep their focal length (see
            :meth:`Record.intrinsics`). Default False (a zoom is a change of intrinsics).
        extra: other keys of the batch that go through the same geometry, with their kind:
            ``"image"``, ``"depth"``, ``"label"`` or ``"sparse"`` (see :meth:`Record.apply`),
            e.g. ``{"valid_map": "label", "ref_images": "image"}``. Tensors are (B,C,H,W) or
            (B,T,C,H,W) at the image's size ((B,1,H,W) for ``"sparse"``; for other sizes use
            :meth:`Record.apply`).
            Geometry only: colour and occlusion ops act on ``"image"`` alone. Keys not named
            pass through untouched.
        sparse_collisions: what happens to a sparse point whose pixel is taken by a nearer
            one: ``"neighbour"`` (default: the nearest free pixel of its 3x3 neighbourhood)
            or ``"drop"``. Recorded in every record's options.

    Example:
        >>> import torch, augundo
        >>> pipe = augundo.Pipeline([augundo.HorizontalFlip(p=1.0)])
        >>> batch = {"image": torch.rand(2, 3, 32, 64)}
        >>> out, record = pipe(batch, generator=0)
        >>> torch.equal(out["image"], batch["image"].flip(-1))
        True
        >>> pred, valid = record.undo(out["image"][:, :1])
        >>> torch.equal(pred, batch["image"][:, :1]), bool(valid.all())
        (True, True)
    """

    def __init__(
        self, transforms: Sequence[Transform], image_padding: str = "border", scale_depth: bool = False,
        extra: Mapping[str, str] | None = None, sparse_collisions: str = "neighbour",
    ) -> None:
        if isinstance(transforms, Transform) or not isinstance(transforms, Sequence):
            raise TypeError(f"transforms must be a list of augundo transforms, got {type(transforms).__name__}")
        transforms = list(transforms)
        for t in transforms:
            if not isinstance(t, Transform):
                raise TypeError(f"transforms must be augundo transforms, got {type(t).__name__}")
        self.extra = _check_options(image_padding, scale_depth, extra, sparse_collisions)
        self.transforms = transforms
        self.image_padding = image_padding
        self.scale_depth = bool(scale_depth)
        self.sparse_collisions = sparse_collisions

    def __repr__(self) -> str:
        """Every transform and every option that is not its default, so that it rebuilds this pipeline."""
        inner = ",\n  ".join(repr(t) for t in self.transforms)
        body = f"[\n  {inner}\n]" if self.transforms else "[]"
        options = [f"image_padding={self.image_padding!r}"]
        if self.scale_depth:
            options.append("scale_depth=True")
        if self.extra:
            options.append(f"extra={self.extra!r}")
        if self.sparse_collisions != "neighbour":
            options.append(f"sparse_collisions={self.sparse_collisions!r}")
        return f"Pipeline({body}, {', '.join(options)})"

    def __len__(self) -> int:
        return len(self.transforms)

    @property
    def options(self) -> dict:
        """The options that shape the output, as stored in each record."""
        return {"image_padding": self.image_padding, "scale_depth": self.scale_depth,
                "sparse_collisions": self.sparse_collisions}

    @property
    def codes(self) -> list[str]:
        return [t.code for t in self.transforms]

    # ------------------------------------------------------------------ public API

    @no_autocast
    def __call__(
        self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | int | None = None
    ) -> tuple[dict[str, torch.Tensor], Record]:
        """Augment a batch.

        Args:
            batch: ``"image"`` (B,3,H,W) float in [0,1] (values within 1e-6 outside are clamped);
                optional ``"sparse_depth"`` (B,1,H,W) (0 = no point), ``"depth"`` (B,1,H,W)
                (0 = invalid), ``"intrinsics"`` (B,3,3) OpenCV convention, and the ``extra``
                keys. Other keys pass through untouched. Nothing is modified in place.
            generator: a CPU ``torch.Generator``, an int seed, or None for fresh entropy.

        Returns:
            ``(out, record)``: a new dict with the same keys and shapes, and the :class:`Record`.
        """
        batch, (b, h, w) = check_batch(batch)
        check_extra(batch, self.extra, b, (h, w))
        g = make_generator(generator)
        params = [t.sample(b, g) for t in self.transforms]
        return self._apply(batch, params, (h, w))

    @no_autocast
    def replay(self, batch: Mapping[str, torch.Tensor], record: Record) -> dict[str, torch.Tensor]:
        """Apply exactly what ``record`` says to ``batch`` (bit for bit on the same device). The
        geometry is the record's matrix, so a record of :func:`apply_matrix` (no ops) replays on an
        empty pipeline with the same options."""
        batch, (b, h, w) = check_batch(batch)
        check_extra(batch, self.extra, b, (h, w))
        if not isinstance(record, Record):
            raise TypeError(f"record must be an augundo.Record, got {type(record).__name__}")
        names = [type(t).__name__ for t in self.transforms]
        if [op.name for op in record.ops] != names:
            raise ValueError(f"record was made by transforms {[op.name for op in record.ops]}, not {names}")
        mine = [t.settings() for t in self.transforms]
        if [op.settings for op in record.ops] != mine or dict(record.options) != self.options:
            raise ValueError(f"record was made by a pipeline configured differently: settings "
                             f"{[op.settings for op in record.ops]}, options {dict(record.options)}; this one has "
                             f"{mine}, {self.options}")
        if record.batch_size != b or record.size != (h, w):
            raise ValueError(
                f"batch is {b}x{h}x{w} but the record is for {record.batch_size}x{record.size[0]}x{record.size[1]}"
            )
        return self._run(batch, [op.params for op in record.ops], record)  # the record's own matrix, as undo uses

    # ------------------------------------------------------------------ the work

    def _apply(
        self, batch: Mapping[str, torch.Tensor], params: list[Params], size: tuple[int, int]
    ) -> tuple[dict[str, torch.Tensor], Record]:
        b = batch["image"].shape[0]
        ops = tuple(OpRecord(type(t).__name__, t.code, p, t.settings()) for t, p in zip(self.transforms, params))
        matrix = torch.eye(3, dtype=torch.float64).repeat(b, 1, 1)
        for t, p in zip(self.transforms, params):
            if isinstance(t, GeometricTransform):
                matrix = t.matrix(p, size) @ matrix
        record = Record(size, matrix, ops, self.options, _trusted=True)
        return self._run(batch, params, record), record

    def _run(self, batch: Mapping[str, torch.Tensor], params: list[Params], record: Record) -> dict[str, torch.Tensor]:
        """The ops' work on a checked batch: colour and pixel ops with ``params``, then the geometry of
        ``record`` (whose matrix agrees with the params) and the point removals."""
        image = self._photometric(batch["image"], params)
        removals = [(t, p) for t, p in zip(self.transforms, params)
                    if isinstance(t, PointTransform) and bool(p["applied"].any())]
        return _move(batch, image, image is not batch["image"], record, removals, self.extra)

    def _photometric(self, image: torch.Tensor, params: list[Params]) -> torch.Tensor:
        """Colour and pixel ops in order, each on the whole batch (or its applied samples)."""
        work = image if image.dtype in (torch.float32, torch.float64) else image.float()
        owned = work is not image  # may we write into `work`? never into the caller's tensor
        for t, p in zip(self.transforms, params):
            if isinstance(t, ImageTransform) and bool(p["applied"].any()):
                # where autograd watches the image, no op writes into another's output (Gamma's pow
                # saves its result for the backward pass, which a later in-place op would change)
                work, owned = t.apply(work, p, inplace=owned and not tracked(work)), True
        return work if work.dtype == image.dtype else work.to(image.dtype)


def _move(
    batch: Mapping[str, torch.Tensor],
    image: torch.Tensor,
    owned: bool,
    record: Record,
    removals: list[tuple[Transform, Params]],
    extra: Mapping[str, str],
) -> dict[str, torch.Tensor]:
    """The geometric stage: every spatial tensor of the batch through the record's geometry."""
    out = dict(batch)
    out["image"] = record._apply(image, "image", owned=owned)  # noqa: SLF001 - same package
    if "depth" in batch:
        out["depth"] = record._apply(batch["depth"], "depth")  # noqa: SLF001
    if "sparse_depth" in batch:
        keep = None
        if removals:
            points = Points.from_map(batch["sparse_depth"])  # one point list shared by every removal
            for t, p in removals:
                k = t.keep(points, p)
                keep = k if keep is None else keep & k
            out["sparse_depth"] = record._scatter(points, batch["sparse_depth"].shape, keep)  # noqa: SLF001
        else:
            out["sparse_depth"] = record._apply(batch["sparse_depth"], "sparse")  # noqa: SLF001
    if "intrinsics" in batch:
        out["intrinsics"] = record.intrinsics(batch["intrinsics"])
    for key, kind in extra.items():
        x = batch[key]
        flat = x.reshape(x.shape[0], -1, *x.shape[-2:]) if x.ndim == 5 else x
        out[key] = record._apply(flat, kind).reshape(x.shape)  # noqa: SLF001
    return out


@no_autocast
def apply_matrix(
    batch: Mapping[str, torch.Tensor],
    matrix: torch.Tensor,
    image_padding: str = "border",
    scale_depth: bool = False,
    extra: Mapping[str, str] | None = None,
    sparse_collisions: str = "neighbour",
) -> tuple[dict[str, torch.Tensor], Record]:
    """Apply a geometry you already have, with a pipeline's exactness; returns ``(out, record)``.

    The image is resampled once (index ops where ``matrix`` is an identity or a flip), sparse
    depth is scattered (never interpolated), dense depth warped nearest, intrinsics become
    ``K' = T(-1/2) A T(1/2) K``, the ``extra`` keys follow their kind; the record undoes it.

    Args:
        batch: as for :meth:`Pipeline.__call__`.
        matrix: (B,3,3) original -> augmented map in continuous pixel coordinates (pixel (i, j)
            spans ``[j, j+1) x [i, i+1)``); see :mod:`augundo.geometry` for builders.
        image_padding, scale_depth, extra, sparse_collisions: as for :class:`Pipeline`.

    Example:
        >>> import torch, augundo
        >>> batch = {"image": torch.rand(2, 3, 8, 16), "intrinsics": torch.eye(3).repeat(2, 1, 1)}
        >>> shift = augundo.geometry.translation(torch.tensor([2.0, 0.0]), torch.tensor([0.0, 1.0]))
        >>> out, record = augundo.apply_matrix(batch, shift)
        >>> torch.equal(out["image"][0, :, :, 2:], batch["image"][0, :, :, :-2])
        True
        >>> out["intrinsics"][1, :2, 2]
        tensor([0., 1.])
    """
    extra = _check_options(image_padding, scale_depth, extra, sparse_collisions)
    batch, (b, h, w) = check_batch(batch)
    check_extra(batch, extra, b, (h, w))
    if not isinstance(matrix, torch.Tensor) or matrix.shape != (b, 3, 3):
        raise ValueError(f"matrix must be a (B,3,3) tensor with B = {b}, got {getattr(matrix, 'shape', matrix)!r}")
    options = {"image_padding": image_padding, "scale_depth": bool(scale_depth), "sparse_collisions": sparse_collisions}
    record = Record((h, w), matrix, (), options)  # checks it: finite, affine, invertible (naming the sample)
    return _move(batch, batch["image"], False, record, [], extra), record

"""Pipeline: draws every transform's parameters, composes them, applies them once; replays.

Order of work (supplement Algorithm 1): photometric and occlusion ops act on the image in the
original frame, in the order they are listed (consecutive colour ops are fused into one 3x3
matrix + offset per sample and clamped once); point removal acts on the sparse points; then
all geometric ops of a sample, composed into one matrix ``A = A_n ... A_1``, move everything
once: the image by one bilinear ``grid_sample`` (index ops for identity/flips), sparse points
by a nearest-wins scatter, dense depth by nearest sampling, intrinsics by
``K' = T(-1/2) A T(1/2) K``.
"""
from __future__ import annotations

import secrets
from collections.abc import Mapping, Sequence

import torch

from . import functional as Fn
from ._checks import check_batch
from .record import OpRecord, Record
from .transforms import (
    ColourTransform,
    Contrast,
    GeometricTransform,
    ImageTransform,
    Params,
    PointTransform,
    Transform,
)

_PADDINGS = ("zeros", "border", "reflection")


def make_generator(generator: torch.Generator | int | None) -> torch.Generator:
    """A CPU generator from a generator (returned as is), an int seed, or None (fresh entropy)."""
    if isinstance(generator, torch.Generator):
        if generator.device.type != "cpu":
            raise ValueError("generator must be a CPU torch.Generator (parameters are drawn on the CPU)")
        return generator
    if generator is None:
        generator = secrets.randbits(62)  # fresh entropy, no global RNG state touched
    if isinstance(generator, bool) or not isinstance(generator, int):
        raise TypeError(f"generator must be a torch.Generator, an int seed or None, got {type(generator).__name__}")
    if not 0 <= generator < 2**63:
        raise ValueError(f"generator seed must be in [0, 2**63), got {generator}")
    return torch.Generator().manual_seed(generator)


class Pipeline:
    """A list of transforms applied as one fused, batched, recorded augmentation.

    Args:
        transforms: the transforms, in order (see :mod:`augundo.transforms`).
        image_padding: how the image is filled outside the original view:
            ``"border"`` (default, the released AugUndo scripts' ``edge``), ``"zeros"`` or
            ``"reflection"``. Sparse and dense depth are always filled with 0 (no point).
        scale_depth: also divide sparse/dense input depth by the zoom ``s`` (camera-pose
            modelling, supplement Table 7). Default False (a zoom is a change of intrinsics).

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
        self, transforms: Sequence[Transform], image_padding: str = "border", scale_depth: bool = False
    ) -> None:
        if isinstance(transforms, Transform) or not isinstance(transforms, Sequence):
            raise TypeError(f"transforms must be a list of augundo transforms, got {type(transforms).__name__}")
        transforms = list(transforms)
        for t in transforms:
            if not isinstance(t, Transform):
                raise TypeError(f"transforms must be augundo transforms, got {type(t).__name__}")
        if image_padding not in _PADDINGS:
            raise ValueError(f"image_padding must be one of {_PADDINGS}, got {image_padding!r}")
        self.transforms = transforms
        self.image_padding = image_padding
        self.scale_depth = bool(scale_depth)

    def __repr__(self) -> str:
        inner = ",\n  ".join(repr(t) for t in self.transforms)
        return f"Pipeline([\n  {inner}\n], image_padding={self.image_padding!r})"

    def __len__(self) -> int:
        return len(self.transforms)

    @property
    def options(self) -> dict:
        """The options that shape the output, as stored in each record."""
        return {"image_padding": self.image_padding, "scale_depth": self.scale_depth}

    @property
    def codes(self) -> list[str]:
        return [t.code for t in self.transforms]

    # ------------------------------------------------------------------ public API

    def __call__(
        self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | int | None = None
    ) -> tuple[dict[str, torch.Tensor], Record]:
        """Augment a batch.

        Args:
            batch: ``"image"`` (B,3,H,W) float in [0,1]; optional ``"sparse_depth"`` (B,1,H,W)
                (0 = no point), ``"depth"`` (B,1,H,W) (0 = invalid), ``"intrinsics"`` (B,3,3)
                OpenCV convention. Other keys pass through untouched. Nothing is modified in place.
            generator: a CPU ``torch.Generator``, an int seed, or None for fresh entropy.

        Returns:
            ``(out, record)``: a new dict with the same keys and shapes, and the :class:`Record`.
        """
        b, h, w = check_batch(batch)
        g = make_generator(generator)
        params = [t.sample(b, g) for t in self.transforms]
        return self._apply(batch, params, (h, w))

    def replay(self, batch: Mapping[str, torch.Tensor], record: Record) -> dict[str, torch.Tensor]:
        """Apply exactly what ``record`` says to ``batch`` (bit for bit on the same device)."""
        b, h, w = check_batch(batch)
        if not isinstance(record, Record):
            raise TypeError(f"record must be an augundo.Record, got {type(record).__name__}")
        names = [type(t).__name__ for t in self.transforms]
        if [op.name for op in record.ops] != names:
            raise ValueError(f"record was made by transforms {[op.name for op in record.ops]}, not {names}")
        mine = [t.settings() for t in self.transforms]
        if [op.settings for op in record.ops] != mine or record.options != self.options:
            raise ValueError(f"record was made by a pipeline configured differently: settings "
                             f"{[op.settings for op in record.ops]}, options {record.options}; this one has {mine}, "
                             f"{self.options}")
        if record.batch_size != b or record.size != (h, w):
            raise ValueError(
                f"batch is {b}x{h}x{w} but the record is for {record.batch_size}x{record.size[0]}x{record.size[1]}"
            )
        return self._apply(batch, [op.params for op in record.ops], (h, w))[0]

    # ------------------------------------------------------------------ the work

    def _apply(
        self, batch: Mapping[str, torch.Tensor], params: list[Params], size: tuple[int, int]
    ) -> tuple[dict[str, torch.Tensor], Record]:
        b = batch["image"].shape[0]
        matrix = Fn.eye(b)
        for t, p in zip(self.transforms, params):
            if isinstance(t, GeometricTransform):
                matrix = t.matrix(p, size) @ matrix
        ops = tuple(OpRecord(type(t).__name__, t.code, p, t.settings()) for t, p in zip(self.transforms, params))
        record = Record(size, matrix, ops, self.options)
        groups = record._groups  # noqa: SLF001 - computed once, shared with the undo
        theta_inv = torch.linalg.inv(record._theta)  # noqa: SLF001 - augmented -> original
        zoom = record.zoom if self.scale_depth else None

        out = dict(batch)
        image = self._photometric(batch["image"], params)
        owned = image is not batch["image"]
        out["image"] = self._geometric(image, theta_inv, groups, "bilinear", self.image_padding, owned)
        if "depth" in batch:
            depth = self._geometric(batch["depth"], theta_inv, groups, "nearest", "zeros")
            out["depth"] = depth / zoom.to(depth)[:, None, None, None] if zoom is not None else depth
        if "sparse_depth" in batch:
            out["sparse_depth"] = self._sparse(batch["sparse_depth"], params, matrix, theta_inv, groups, zoom)
        if "intrinsics" in batch:
            out["intrinsics"] = Fn.intrinsics_after(matrix, batch["intrinsics"])
        return out, record

    def _photometric(self, image: torch.Tensor, params: list[Params]) -> torch.Tensor:
        """Colour ops fused per run of consecutive affine ops; pixel ops where they stand."""
        work = image if image.dtype in (torch.float32, torch.float64) else image.float()
        owned = work is not image  # may we write into `work`? never into the caller's tensor
        b = image.shape[0]
        matrix, offset, pending = Fn.eye(b), torch.zeros(b, 3, dtype=torch.float64), False
        mean = None
        for t, p in zip(self.transforms, params):
            if isinstance(t, ColourTransform) and bool(p["applied"].any()):
                if isinstance(t, Contrast) and mean is None:
                    mean = work.detach().mean(dim=(2, 3)).to("cpu", torch.float64)
                matrix, offset = t.compose(p, matrix, offset, mean)
                pending = True
            elif isinstance(t, ImageTransform) and bool(p["applied"].any()):
                if pending:
                    work, owned = Fn.apply_colour(work, matrix, offset), True
                    matrix, offset, pending = Fn.eye(b), torch.zeros(b, 3, dtype=torch.float64), False
                work, owned, mean = t.apply(work, p, inplace=owned), True, None
        if pending:
            work = Fn.apply_colour(work, matrix, offset)
        return work if work.dtype == image.dtype else work.to(image.dtype)

    @staticmethod
    def _geometric(
        x: torch.Tensor, theta_inv: torch.Tensor, groups: Fn.ExactGroups, mode: str, padding: str, owned: bool = False
    ) -> torch.Tensor:
        """One resampling of ``x``; ``owned``: x is ours already (no copy needed for the identity)."""
        if groups.all_identity:
            return x if owned else x.clone()
        work = x if x.dtype in (torch.float32, torch.float64) else x.float()
        return Fn.warp(work, theta_inv, groups, mode=mode, padding_mode=padding).to(x.dtype)

    def _sparse(
        self,
        sparse: torch.Tensor,
        params: list[Params],
        matrix: torch.Tensor,
        theta_inv: torch.Tensor,
        groups: Fn.ExactGroups,
        zoom: torch.Tensor | None,
    ) -> torch.Tensor:
        """Point removal, then each point moved once through ``A`` (never interpolated)."""
        removals = [(t, p) for t, p in zip(self.transforms, params)
                    if isinstance(t, PointTransform) and bool(p["applied"].any())]
        exact = not groups.general and zoom is None
        if not removals and exact:  # identity / flips: exact index ops, no scatter needed
            return self._geometric(sparse, theta_inv, groups, "nearest", "zeros")
        points = Fn.Points.from_map(sparse)
        keep = None
        for t, p in removals:
            k = t.keep(points, p)
            keep = k if keep is None else keep & k
        return Fn.scatter_points(points, matrix, tuple(sparse.shape), zoom, keep)

"""Record: the whole truth of what a :class:`~augundo.Pipeline` call did, and its undo.

A record holds the size of the images, the composed geometric matrix of every sample, the
parameters every transform drew (seeds of the pixel-level randomness included, not the masks)
and the options that shaped the output. That is enough to undo the geometry on a prediction, to
apply the same geometry to any other tensor (:meth:`Record.apply`) and to replay the call bit
for bit. A record cannot be edited: its parameters and matrix are handed out as copies.
"""
from __future__ import annotations

import math
import types
from collections.abc import Mapping
from dataclasses import InitVar, dataclass, field
from typing import Any

import numpy as np
import torch

from . import _functional as Fn
from ._checks import check_intrinsics, check_values
from .transforms import TRANSFORMS, GeometricTransform, is_flag, is_integer, transform_class

KINDS = ("image", "depth", "label", "sparse")
_EXACT_IN_FLOAT32 = (torch.bool, torch.uint8, torch.int8, torch.int16, torch.uint16)
"""Integer dtypes whose every value float32 holds exactly: their labels are warped as float32 maps;
wider ones by :func:`augundo._functional.warp_nearest_exact`."""
COLLISIONS = ("neighbour", "drop")
DEFAULT_OPTIONS: dict[str, Any] = {"image_padding": "border", "scale_depth": False, "sparse_collisions": "neighbour"}


class OpRecord:
    """One transform's drawn parameters: its class name, code, per-sample tensors (CPU) and the
    fixed settings that shaped its output (e.g. PatchRemoval's patch size).

    Immutable: ``params`` and ``settings`` return copies, so editing them cannot make the
    record's replay disagree with its matrix and undo.
    """

    __slots__ = ("name", "code", "_params", "_settings")

    def __init__(self, name: str, code: str, params: Mapping[str, torch.Tensor], settings: Mapping | None = None):
        for key, value in params.items():
            if not isinstance(value, torch.Tensor):
                raise TypeError(f"op {name}: param {key!r} must be a tensor, got {type(value).__name__}")
        object.__setattr__(self, "name", str(name))
        object.__setattr__(self, "code", str(code))
        object.__setattr__(self, "_params", {k: v.detach().to("cpu").clone() for k, v in params.items()})
        # numpy scalars as Python numbers, so that to_dict() stays JSON (np.int64 is no JSON number)
        object.__setattr__(self, "_settings", {k: v.item() if isinstance(v, np.generic) else v
                                               for k, v in dict(settings or {}).items()})

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"OpRecord is immutable (tried to set {name!r})")

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"OpRecord is immutable (tried to delete {name!r})")

    @property
    def params(self) -> dict[str, torch.Tensor]:
        """A copy of the drawn parameters (per-sample CPU tensors)."""
        return {k: v.clone() for k, v in self._params.items()}

    @property
    def settings(self) -> dict[str, Any]:
        """A copy of the fixed settings."""
        return dict(self._settings)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, OpRecord):
            return NotImplemented
        return (self.name, self.code, self._settings) == (other.name, other.code, other._settings) and \
            self._params.keys() == other._params.keys() and \
            all(torch.equal(v, other._params[k]) for k, v in self._params.items())

    __hash__ = None  # type: ignore[assignment]

    def __reduce__(self) -> tuple:  # pickle and deepcopy rebuild through __init__ (setattr is refused)
        return (OpRecord, (self.name, self.code, self._params, self._settings))

    def __repr__(self) -> str:
        return f"OpRecord(name={self.name!r}, code={self.code!r}, params={sorted(self._params)}, settings={self._settings})"


def _tensor_to_json(t: torch.Tensor) -> dict[str, Any]:
    return {"dtype": str(t.dtype).removeprefix("torch."), "shape": list(t.shape), "data": t.flatten().tolist()}


def _tensor_from_json(d: dict[str, Any]) -> torch.Tensor:
    dtype = getattr(torch, d["dtype"])
    if not isinstance(dtype, torch.dtype):
        raise TypeError(f"unknown dtype {d['dtype']!r}")
    return torch.tensor(d["data"], dtype=dtype).reshape(d["shape"])


PADDINGS = ("zeros", "border", "reflection")


def _check_options(options: Mapping[str, Any]) -> None:
    unknown = set(options) - set(DEFAULT_OPTIONS)
    if unknown:
        raise ValueError(f"record options {sorted(unknown)} are unknown; known: {sorted(DEFAULT_OPTIONS)}")
    if options["image_padding"] not in PADDINGS:
        raise ValueError(f"record option image_padding must be one of {PADDINGS}, got {options['image_padding']!r}")
    if not is_flag(options["scale_depth"]):
        raise ValueError(f"record option scale_depth must be true or false, got {options['scale_depth']!r}")
    options["scale_depth"] = bool(options["scale_depth"])
    if options["sparse_collisions"] not in COLLISIONS:
        raise ValueError(f"record option sparse_collisions must be one of {COLLISIONS}, "
                         f"got {options['sparse_collisions']!r}")


def compose(ops: tuple[OpRecord, ...], batch: int, size: tuple[int, int]) -> torch.Tensor:
    """``A = A_n ... A_1`` (B,3,3) float64 of the geometric ops among ``ops``."""
    matrix = Fn.eye(batch)
    for op in ops:
        cls = transform_class(op.name)
        if issubclass(cls, GeometricTransform):
            matrix = cls.matrix(op._params, size) @ matrix  # noqa: SLF001 - read only
    return matrix


def size_matches(h: int, w: int, big_h: int, big_w: int) -> bool:
    """Whether an (h, w) map covers the same view as an (H, W) image: exactly proportional, or
    both sides rounded from one integer down-sampling factor k (``|h - H/k| < 1`` and
    ``|w - W/k| < 1``), as strided decoders produce (375x1242 at k = 2: 187 or 188 x 621)."""
    if h < 1 or w < 1:
        return False
    if h * big_w == w * big_h:
        return True
    # |n - N/k| < 1  <=>  N/(n+1) < k < N/(n-1): scan the integers in both intervals
    lo = max(big_h / (h + 1), big_w / (w + 1))
    hi = min(big_h / (h - 1) if h > 1 else float("inf"), big_w / (w - 1) if w > 1 else float("inf"))
    k = max(1, math.floor(lo))
    while k <= hi and k <= max(big_h, big_w):
        if abs(h - big_h / k) < 1 and abs(w - big_w / k) < 1:
            return True
        k += 1
    return False


def _check_matrix(m: torch.Tensor) -> None:
    """ValueError unless the (B,3,3) float64 matrix is finite, invertible and affine."""
    if not bool(torch.isfinite(m).all()):
        raise ValueError("record matrix contains NaN or inf")
    singular = torch.linalg.det(m) == 0  # the 3x3 determinant: that of the 2x2 part for an affine map
    if bool(singular.any()):
        raise ValueError(f"record matrix must be invertible; sample {int(singular.nonzero()[0])} is singular")
    last = (m[:, 2] - torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)).abs().amax(1)
    if bool((last > 1e-12).any()):
        i = int(last.argmax())
        raise ValueError(f"record matrix must be affine (last row [0, 0, 1]); sample {i} has {m[i, 2].tolist()}")


@dataclass(frozen=True)
class Record:
    """What was done to a batch; ``undo`` brings predictions back to the original frame.

    Attributes:
        size: (H, W) of the original and of the augmented images (they are equal).
        ops: one :class:`OpRecord` per transform of the pipeline, in order (empty for
            :func:`augundo.apply_matrix`).
        options: the options that shaped the output (``image_padding``, ``scale_depth``,
            ``sparse_collisions``), read-only.

    Use :attr:`matrix` for the (B,3,3) map of continuous pixel coordinates (original ->
    augmented): pixel (i, j) spans ``[j, j+1) x [i, i+1)``; a horizontal flip is ``x -> W - x``.
    """

    size: tuple[int, int]
    _matrix: torch.Tensor = field(repr=False)
    ops: tuple[OpRecord, ...] = ()
    options: Mapping[str, Any] = field(default_factory=dict)
    _theta: torch.Tensor = field(init=False, repr=False, compare=False)
    _theta_inv: torch.Tensor = field(init=False, repr=False, compare=False)
    _groups: Fn.ExactGroups = field(init=False, repr=False, compare=False)
    _trusted: InitVar[bool] = False  # a pipeline's own record: its matrix was composed from its ops

    def __post_init__(self, _trusted: bool = False) -> None:
        m = self._matrix
        if not isinstance(m, torch.Tensor) or m.ndim != 3 or m.shape[1:] != (3, 3):
            raise ValueError(f"record matrix must be a (B,3,3) tensor, got {getattr(m, 'shape', m)!r}")
        if (not isinstance(self.size, (tuple, list)) or len(self.size) != 2
                or not all(is_integer(v) and v >= 1 for v in self.size)):
            raise ValueError(f"record size must be (H, W) with two positive integers, got {self.size!r}")
        m = m.detach().to("cpu", torch.float64).clone()
        if not _trusted:  # a pipeline's matrix is composed from checked params: finite, affine, invertible
            _check_matrix(m)
        size = (int(self.size[0]), int(self.size[1]))
        options = {**DEFAULT_OPTIONS, **dict(self.options)}
        _check_options(options)
        object.__setattr__(self, "_matrix", m)
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "ops", tuple(self.ops))
        object.__setattr__(self, "options", types.MappingProxyType(options))
        theta = Fn.normalise_matrix(m, size)
        object.__setattr__(self, "_theta", theta)
        object.__setattr__(self, "_theta_inv", torch.linalg.inv(theta))
        object.__setattr__(self, "_groups", Fn.ExactGroups.from_matrix(m, size))
        if not _trusted:
            self._check_ops()

    @property
    def batch_size(self) -> int:
        return self._matrix.shape[0]

    @property
    def matrix(self) -> torch.Tensor:
        """(B,3,3) float64 copy of the original -> augmented map in continuous pixel coordinates."""
        return self._matrix.clone()

    @property
    def zoom(self) -> torch.Tensor:
        """(B,) float64 isotropic zoom ``s = sqrt(|det A|)`` of each sample (1 for flips/rotations)."""
        return torch.linalg.det(self._matrix[:, :2, :2]).abs().sqrt()

    # ------------------------------------------------------------------ undo

    @Fn.no_autocast
    def undo(
        self, pred: torch.Tensor, scale_depth: bool | None = None, mode: str = "bilinear"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Warp a prediction made on the augmented view back to the original frame.

        Every original pixel ``x`` reads the prediction at ``A x`` (one ``grid_sample``, border
        padding inside so a valid pixel never blends with padding; index ops for identity and
        flips, which are exact). The map is used in normalised coordinates, so predictions at
        other sizes (multi-scale decoder outputs) undo with this record: each axis is mapped by
        its own ratio. A size is accepted when it is proportional to (H, W), or when both sides
        are within 1 of ``H/k`` and ``W/k`` for one integer factor k (375x1242 at k = 2 gives
        187x621 or 188x621).

        Args:
            pred: (B,C,h,w) float. Gradients flow through.
            scale_depth: the camera-motion model of the zoom (supplement Table 7): a zoom-in by
                ``s`` is modelled as the camera moving closer, so depth on the augmented view is
                the original divided by ``s`` and the undone depth is multiplied by ``s``.
                Default (None): as the pipeline's ``scale_depth``; False leaves values alone.
            mode: ``"bilinear"`` (default) or ``"nearest"``.

        Returns:
            ``(pred_original, valid)``: (B,C,h,w) in ``pred``'s dtype, and (B,1,h,w) bool, True
            where that original pixel was seen in the augmented view.

        Shape:
            - pred: (B, C, h, w), see above for h and w
            - output: (B, C, h, w), (B, 1, h, w)
        """
        self._check_spatial("pred", pred)
        if mode not in ("bilinear", "nearest"):
            raise ValueError(f"mode must be 'bilinear' or 'nearest', got {mode!r}")
        scale_depth = self._scale_depth_flag(scale_depth)
        work = pred if pred.dtype in (torch.float32, torch.float64) else pred.float()
        out, valid = Fn.warp_with_valid(work, self._theta, self._groups, mode=mode, padding_mode="border")
        if scale_depth:
            out = out * Fn.per_sample(self.zoom, out)
        return out.to(pred.dtype), valid

    def _scale_depth_flag(self, scale_depth: object) -> bool:
        if scale_depth is None:
            return bool(self.options["scale_depth"])
        if not is_flag(scale_depth):
            raise TypeError(f"scale_depth must be True, False or None, got {scale_depth!r}")
        return bool(scale_depth)

    def _check_spatial(self, name: str, x: object, floating: bool = True) -> None:
        if not isinstance(x, torch.Tensor) or (floating and not x.is_floating_point()):
            raise TypeError(f"{name} must be a {'floating-point ' if floating else ''}torch.Tensor, got {type(x).__name__}"
                            + (f" of {x.dtype}" if isinstance(x, torch.Tensor) else ""))
        if x.ndim != 4:
            raise ValueError(f"{name} must be (B,C,h,w), got shape {tuple(x.shape)}")
        if x.shape[0] != self.batch_size:
            raise ValueError(f"{name} has batch size {x.shape[0]} but the record has {self.batch_size}")
        h, w = x.shape[-2:]
        big_h, big_w = self.size
        if not size_matches(h, w, big_h, big_w):
            raise ValueError(f"size of {name} ({h}x{w}) does not match the augmented size ({big_h}x{big_w}): it must be "
                             f"proportional, or each side within 1 of H/k and W/k for one integer factor k")

    # ------------------------------------------------------------------ the same geometry on other tensors

    @Fn.no_autocast
    def apply(self, tensor: torch.Tensor, kind: str) -> torch.Tensor:
        """Apply this record's geometry (not its colour or occlusion ops) to another tensor.

        Args:
            tensor: (B,C,h,w) at the record's size or any size :meth:`undo` accepts.
            kind: ``"image"`` (bilinear, the pipeline's ``image_padding``), ``"depth"`` (nearest,
                zero fill, divided by the zoom under ``scale_depth``), ``"label"`` (nearest, zero
                fill, any dtype) or ``"sparse"`` (points moved one by one, never interpolated,
                with the record's ``sparse_collisions`` rule; (B,1,h,w), 0 = no point).

        Returns:
            A new (B,C,h,w) tensor of the same dtype and device.

        Example:
            >>> import torch, augundo
            >>> pipe = augundo.Pipeline([augundo.HorizontalFlip(p=1.0)])
            >>> out, record = pipe({"image": torch.rand(2, 3, 8, 16)}, generator=0)
            >>> valid = torch.zeros(2, 1, 8, 16, dtype=torch.bool); valid[..., :4] = True
            >>> bool(record.apply(valid, "label")[..., -4:].all())
            True
        """
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        if isinstance(tensor, torch.Tensor) and tensor.is_floating_point():  # labels may hold anything
            check_values(f"{kind} map" if kind in ("depth", "sparse") else kind, tensor, kind)  # as for extra keys
        return self._apply(tensor, kind)

    def _apply(self, x: torch.Tensor, kind: str, owned: bool = False) -> torch.Tensor:
        self._check_spatial("tensor", x, floating=kind in ("image", "depth", "sparse"))
        scale = bool(self.options["scale_depth"]) and kind in ("depth", "sparse")
        if kind == "sparse":
            if x.shape[1] != 1:
                raise ValueError(f"a sparse map must be (B,1,h,w), got shape {tuple(x.shape)}")
            if self._groups.general or scale:  # identity / flips without scaling: exact index ops below
                return self._scatter(Fn.Points.from_map(x), x.shape)
        if self._groups.all_identity and not scale:
            return x if owned else x.clone()
        mode, padding = ("bilinear", self.options["image_padding"]) if kind == "image" else ("nearest", "zeros")
        if not x.is_floating_point() and x.dtype not in _EXACT_IN_FLOAT32:  # int32/64, uint32/64 labels
            return Fn.warp_nearest_exact(x, self._theta_inv, self._groups)
        work = x if x.dtype in (torch.float32, torch.float64) else x.float()
        out = Fn.warp(work, self._theta_inv, self._groups, mode=mode, padding_mode=padding).to(x.dtype)
        return out / Fn.per_sample(self.zoom, out) if scale else out

    def _scatter(self, points: Fn.Points, shape: torch.Size, keep: torch.Tensor | None = None) -> torch.Tensor:
        """Sparse points moved through the geometry (after point removal's ``keep``)."""
        scale = bool(self.options["scale_depth"])
        return Fn.scatter_points(points, self._pixel_matrix(shape[-2:]), tuple(shape), self.zoom if scale else None,
                                 keep, self.options["sparse_collisions"])

    def _pixel_matrix(self, size: tuple[int, int]) -> torch.Tensor:
        """The map in continuous pixel coordinates of a (h, w) tensor: ``S A S^-1``, S = diag(w/W, h/H)."""
        h, w = int(size[0]), int(size[1])
        if (h, w) == self.size:
            return self._matrix
        s = torch.diag(torch.tensor([w / self.size[1], h / self.size[0], 1.0], dtype=torch.float64))
        return s @ self._matrix @ torch.linalg.inv(s)

    @Fn.no_autocast
    def intrinsics(self, intrinsics: torch.Tensor, size: tuple[int, int] | None = None) -> torch.Tensor:
        """The intrinsics of the augmented view (OpenCV convention), as a new tensor.

        ``K' = T(-1/2) A T(1/2) K``. Under ``scale_depth`` the zoom is the camera's motion, not
        its focal length: ``A`` is factored as ``M Z`` with ``Z`` the zoom by ``s`` about the
        principal point, and ``K' = T(-1/2) M T(1/2) K``. Back-projecting an augmented pixel
        with ``K'`` and the depth divided by ``s`` then gives ``(X, Y, Z / s)`` of the original
        3D point, for any principal point (the shift between a zoom about the image centre and
        one about the principal point stays in ``K'``, as a principal-point change).

        Args:
            intrinsics: (B,3,3) float, pixel centres at integer coordinates, finite, last row
                ``(0, 0, non-zero)``.
            size: (h, w) of the image ``intrinsics`` describe, when not the record's (H, W), e.g.
                the K of a decoder scale; it must cover the same view, as for :meth:`undo`
                (each axis is mapped by its own ratio, as the undo maps it).
        """
        k = check_intrinsics(intrinsics, self.batch_size)
        if size is None:
            matrix = self._matrix
        else:
            if (not isinstance(size, (tuple, list)) or len(size) != 2
                    or not all(is_integer(v) and v >= 1 for v in size)):
                raise ValueError(f"size must be (h, w), two positive integers, got {size!r}")
            if not size_matches(int(size[0]), int(size[1]), *self.size):
                raise ValueError(f"size {size[0]}x{size[1]} does not cover the augmented view "
                                 f"({self.size[0]}x{self.size[1]}): it must be proportional, or each side within 1 "
                                 "of H/k and W/k for one integer factor k")
            matrix = self._pixel_matrix(size)
        if not self.options["scale_depth"]:
            return Fn.intrinsics_after(matrix, k)
        return Fn.intrinsics_after_camera_zoom(matrix, self.zoom, k)

    # ------------------------------------------------------------------ serialisation

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable data (floats are float64, so JSON round-trips them exactly)."""
        return {
            "version": 1,
            "size": list(self.size),
            "matrix": _tensor_to_json(self._matrix),
            "ops": [
                {"name": op.name, "code": op.code, "settings": op.settings,
                 "params": {k: _tensor_to_json(v) for k, v in op._params.items()}}  # noqa: SLF001
                for op in self.ops
            ],
            "options": dict(self.options),
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Record:
        """Inverse of :meth:`to_dict`; checks that every op has the parameters its transform needs
        and that the stored matrix is the one those parameters give (to float64 rounding)."""
        if not isinstance(d, dict) or d.get("version") != 1:
            raise ValueError("record dict must come from Record.to_dict() (version 1)")
        size = d.get("size")
        if not isinstance(size, list) or len(size) != 2 or not all(is_integer(v) and v >= 1 for v in size):
            raise ValueError(f"record dict has a bad size {size!r}: it must be [H, W], two positive integers")
        bad = (KeyError, TypeError, AttributeError, RuntimeError, ValueError)
        if not isinstance(d.get("ops"), list):
            raise ValueError(f"record dict's ops must be a list, got {type(d.get('ops')).__name__}; "
                             "it must come from Record.to_dict()")
        ops = []
        for i, o in enumerate(d["ops"]):
            name = o.get("name") if isinstance(o, dict) else None
            try:
                ops.append(OpRecord(o["name"], o["code"], {k: _tensor_from_json(v) for k, v in o["params"].items()},
                                    dict(o.get("settings", {}))))
            except bad as e:
                raise ValueError(f"record op {i} ({name!r}) is malformed ({type(e).__name__}: {e}); "
                                 "it must come from Record.to_dict()") from None
        try:
            matrix = _tensor_from_json(d["matrix"])
            options = dict(d.get("options", {}))
        except bad as e:
            raise ValueError(f"record dict is malformed ({type(e).__name__}: {e}); it must come from Record.to_dict()") from None
        return Record(tuple(size), matrix, tuple(ops), options)  # checks the ops against the matrix

    def _check_ops(self) -> None:
        b = self.batch_size
        for i, op in enumerate(self.ops):
            if not isinstance(op, OpRecord):
                raise TypeError(f"record op {i} must be an OpRecord, got {type(op).__name__}")
            cls = transform_class(op.name) if isinstance(op.name, str) else None
            if cls is None:
                raise ValueError(f"record op {i} ({op.name!r}) is not a known transform: augundo's are "
                                 f"{sorted(TRANSFORMS)}, and a transform of your own must be defined before its "
                                 "records are read")
            if op.code not in cls.record_codes():
                raise ValueError(f"record op {i} ({op.name}) has the code {op.code!r}; {op.name} records "
                                 f"{' or '.join(map(repr, cls.record_codes()))}")
            missing = [k for k in cls.param_keys() if k not in op._params]  # noqa: SLF001
            if missing:
                raise ValueError(f"record op {i} ({op.name}) lacks the params {missing} that {op.name} needs")
            unknown = [k for k in op._params if k not in cls.param_keys()]  # noqa: SLF001
            if unknown:
                raise ValueError(f"record op {i} ({op.name}) has the params {unknown}, which {op.name} does not "
                                 f"draw (it draws {list(cls.param_keys())})")
            for k, v in op._params.items():  # noqa: SLF001
                want = (1,) if k == "seed" else (b,)
                if tuple(v.shape) != want:
                    raise ValueError(f"record op {i} ({op.name}) param {k!r} has shape {tuple(v.shape)}, expected {want}")
                dtype = {"applied": torch.bool, "seed": torch.int64}.get(k, torch.float64)
                if v.dtype != dtype:
                    raise ValueError(f"record op {i} ({op.name}) param {k!r} is {v.dtype}, expected {dtype}")
            problem = cls.check_params(op._params) or cls.check_settings(op._settings)  # noqa: SLF001
            if problem:
                raise ValueError(f"record op {i} ({op.name}): {problem}")
        if not self.ops:
            return  # apply_matrix: the matrix is the whole geometry
        expect = compose(self.ops, b, self.size)
        tol = 1e-12 * (1.0 + max(self.size))
        err = float((expect - self._matrix).abs().max())
        if not err <= tol:  # params and matrix are finite here; an overflow to inf or NaN still fails
            raise ValueError(f"record matrix disagrees with its ops' params by {err!r} (> {tol!r}): "
                             f"the record was edited or is not from Record.to_dict()")

    def __reduce__(self) -> tuple:
        """Pickle, ``torch.save`` and deepcopy (a DataLoader worker's records): rebuilt through the
        constructor, so an unpickled record is checked like one from :meth:`from_dict`."""
        return (Record, (self.size, self._matrix, self.ops, dict(self.options)))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Record):
            return NotImplemented
        return self.to_dict() == other.to_dict()


# dataclass(frozen=True) writes a field-wise __hash__ over one set in the class body, and that one
# failed inside, on the ops ("unhashable type: 'OpRecord'"). A record compares by value (its
# to_dict), so it is unhashable, as its ops are.
Record.__hash__ = None  # type: ignore[assignment]

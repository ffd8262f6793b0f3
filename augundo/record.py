"""Record: the whole truth of what a :class:`~augundo.Pipeline` call did, and its undo.

A record holds the size of the images, the composed geometric matrix of every sample and the
parameters every transform drew (seeds of the pixel-level randomness included, not the masks).
That is enough to undo the geometry on a prediction and to replay the call bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from . import functional as Fn


@dataclass(frozen=True)
class OpRecord:
    """One transform's drawn parameters: its class name, code, per-sample tensors (CPU) and the
    fixed settings that shaped its output (e.g. PatchRemoval's patch size)."""

    name: str
    code: str
    params: dict[str, torch.Tensor]
    settings: dict[str, Any] = field(default_factory=dict)


def _tensor_to_json(t: torch.Tensor) -> dict[str, Any]:
    return {"dtype": str(t.dtype).removeprefix("torch."), "shape": list(t.shape), "data": t.flatten().tolist()}


def _tensor_from_json(d: dict[str, Any]) -> torch.Tensor:
    dtype = getattr(torch, d["dtype"])
    return torch.tensor(d["data"], dtype=dtype).reshape(d["shape"])


@dataclass(frozen=True)
class Record:
    """What was done to a batch; ``undo`` brings predictions back to the original frame.

    Attributes:
        size: (H, W) of the original and of the augmented images (they are equal).
        ops: one :class:`OpRecord` per transform of the pipeline, in order.
        options: the pipeline options that shaped the output (``image_padding``, ``scale_depth``).

    Use :attr:`matrix` for the (B,3,3) map of continuous pixel coordinates
    (original -> augmented); see :mod:`augundo.functional` for the convention.
    """

    size: tuple[int, int]
    _matrix: torch.Tensor = field(repr=False)
    ops: tuple[OpRecord, ...] = ()
    options: dict[str, Any] = field(default_factory=dict)
    _theta: torch.Tensor = field(init=False, repr=False, compare=False)
    _groups: Fn.ExactGroups = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self._matrix, torch.Tensor) or self._matrix.ndim != 3 or self._matrix.shape[1:] != (3, 3):
            raise ValueError(f"record matrix must be a (B,3,3) tensor, got {getattr(self._matrix, 'shape', self._matrix)!r}")
        if len(self.size) != 2 or min(int(v) for v in self.size) < 1:
            raise ValueError(f"record size must be (H, W) with positive sides, got {self.size!r}")
        m = self._matrix.detach().to("cpu", torch.float64).clone()
        object.__setattr__(self, "_matrix", m)
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))
        object.__setattr__(self, "_theta", Fn.normalise_matrix(m, self.size))
        object.__setattr__(self, "_groups", Fn.ExactGroups.from_matrix(m, self.size))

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

    def undo(
        self, pred: torch.Tensor, scale_depth: bool | None = None, mode: str = "bilinear"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Warp a prediction made on the augmented view back to the original frame.

        Every original pixel ``x`` reads the prediction at ``A x`` (one ``grid_sample``, border
        padding inside so a valid pixel never blends with padding; index ops for identity and
        flips, which are exact). The map is used in normalised coordinates, so predictions at
        any size proportional to the image (multi-scale decoder outputs) undo with this record.

        Args:
            pred: (B,C,h,w) float, ``h/H == w/W``. Gradients flow through.
            scale_depth: model the zoom as a change of camera pose rather than of intrinsics
                (supplement Table 7): a zoom-in by ``s`` shows the scene as if ``s`` times
                closer, so the undone depth is divided by the undo warp's own zoom ``1/s``,
                i.e. multiplied by ``s``. Default (None): as the pipeline's ``scale_depth`` (False
                unless set), so depth values are left alone.
            mode: ``"bilinear"`` (default) or ``"nearest"``.

        Returns:
            ``(pred_original, valid)``: (B,C,h,w) in ``pred``'s dtype, and (B,1,h,w) bool, True
            where that original pixel was seen in the augmented view.

        Shape:
            - pred: (B, C, h, w) with h * W == w * H
            - output: (B, C, h, w), (B, 1, h, w)
        """
        self._check_pred(pred, mode)
        work = pred if pred.dtype in (torch.float32, torch.float64) else pred.float()
        out, valid = Fn.warp_with_valid(work, self._theta, self._groups, mode=mode, padding_mode="border")
        if scale_depth is None:
            scale_depth = bool(self.options.get("scale_depth", False))
        if scale_depth:
            out = out * self.zoom.to(out.device, out.dtype)[:, None, None, None]
        return out.to(pred.dtype), valid

    def _check_pred(self, pred: torch.Tensor, mode: str) -> None:
        if not isinstance(pred, torch.Tensor) or not pred.is_floating_point():
            raise TypeError(f"pred must be a floating-point torch.Tensor, got {type(pred).__name__}"
                            + (f" of {pred.dtype}" if isinstance(pred, torch.Tensor) else ""))
        if pred.ndim != 4:
            raise ValueError(f"pred must be (B,C,h,w), got shape {tuple(pred.shape)}")
        if pred.shape[0] != self.batch_size:
            raise ValueError(f"pred has batch size {pred.shape[0]} but the record has {self.batch_size}")
        h, w = pred.shape[-2:]
        big_h, big_w = self.size
        if h < 1 or w < 1 or h * big_w != w * big_h:
            raise ValueError(f"size of pred ({h}x{w}) is not proportional to the augmented size ({big_h}x{big_w})")
        if mode not in ("bilinear", "nearest"):
            raise ValueError(f"mode must be 'bilinear' or 'nearest', got {mode!r}")

    # ------------------------------------------------------------------ serialisation

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable data (floats are float64, so JSON round-trips them exactly)."""
        return {
            "version": 1,
            "size": list(self.size),
            "matrix": _tensor_to_json(self._matrix),
            "ops": [
                {"name": op.name, "code": op.code, "settings": dict(op.settings),
                 "params": {k: _tensor_to_json(v) for k, v in op.params.items()}}
                for op in self.ops
            ],
            "options": dict(self.options),
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "Record":
        """Inverse of :meth:`to_dict`."""
        if not isinstance(d, dict) or d.get("version") != 1:
            raise ValueError("record dict must come from Record.to_dict() (version 1)")
        try:
            ops = tuple(
                OpRecord(o["name"], o["code"], {k: _tensor_from_json(v) for k, v in o["params"].items()},
                         dict(o.get("settings", {})))
                for o in d["ops"]
            )
            return Record(tuple(d["size"]), _tensor_from_json(d["matrix"]), ops, dict(d.get("options", {})))
        except (KeyError, TypeError, AttributeError, RuntimeError) as e:
            raise ValueError(f"record dict is malformed ({type(e).__name__}: {e}); it must come from Record.to_dict()") from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Record):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

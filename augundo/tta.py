"""Test-time augmentation with geometric undo and validity masks.

``tta`` runs a model on ``n`` copies of a batch (the original one and ``n - 1`` augmented by a
pipeline), undoes each prediction into the original frame, and merges the copies per pixel over
those in which that pixel was seen. The augmentation and the undo of all copies are one batched
call each; the model sees ``chunk`` copies per call. By default that is all ``n`` copies on a GPU
(one forward pass of n*B samples) and one copy per call on the CPU, where a convolutional
network is measured slower on one large batch than on several small ones (cache effects; see
BENCHMARKS.md).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import NamedTuple

import torch

from ._checks import check_batch
from .pipeline import Pipeline, make_generator
from .record import size_matches
from .transforms import is_integer

_MERGES = ("mean", "median")


class TTAResult(NamedTuple):
    """What :func:`tta` returns.

    Attributes:
        pred: (B,C,h,w) the merged prediction in the original frame.
        count: (B,1,h,w) int64, how many copies saw each pixel (>= 1: the original copy sees all).
        spread: (B,C,h,w) over those copies: the standard deviation (``merge="mean"``) or the
            median absolute deviation from the median (``merge="median"``; with an even count a
            median is the mean of the two middle values); 0 where count is 1.
    """

    pred: torch.Tensor
    count: torch.Tensor
    spread: torch.Tensor


def _repeat(batch: Mapping, b: int, n: int) -> tuple[dict, list[str]]:
    """Each per-sample tensor of the batch (first dimension B) stacked ``n`` times along the batch
    (copy-major), and the keys stacked; other values pass as they are."""
    keys = [k for k, v in batch.items() if isinstance(v, torch.Tensor) and v.ndim and v.shape[0] == b]
    return {k: v.repeat(n, *([1] * (v.ndim - 1))) if k in keys else v for k, v in batch.items()}, keys


def _chunks(batch: Mapping, out: Mapping, keys: list[str], b: int, n: int, chunk: int):
    """The model inputs of copies [i, i + chunk): copy 0 is ``batch``, the others come from ``out``
    (views of it; only a chunk that holds copy 0 and others is concatenated). Only the ``keys``
    that :func:`_repeat` stacked are sliced; every other value goes to each call whole."""
    for i in range(0, n, chunk):
        j = min(n, i + chunk)
        part = dict(out)
        for k in keys:
            rest = out[k][max(i - 1, 0) * b:(j - 1) * b]
            part[k] = (torch.cat([batch[k], rest]) if rest.shape[0] else batch[k]) if i == 0 else rest
        yield j - i, part


def _check_pred(pred: object, copies: int, b: int, size: tuple[int, int], first: torch.Tensor | None) -> torch.Tensor:
    """One ``predict`` call's output: a floating (copies*B, C, h, w) tensor at a size the undo
    accepts, like the first call's in C, h, w, dtype and device."""
    if not isinstance(pred, torch.Tensor) or not pred.is_floating_point():
        raise TypeError("predict must return a floating-point torch.Tensor, got "
                        + (f"a tensor of {pred.dtype}" if isinstance(pred, torch.Tensor) else type(pred).__name__))
    if pred.ndim != 4 or pred.shape[0] != copies * b:
        raise ValueError(f"predict must return (B',C,h,w) with B' = {copies} copies x B = {b}, got shape "
                         f"{tuple(pred.shape)}")
    h, w = pred.shape[-2:]
    if not size_matches(h, w, *size):
        raise ValueError(f"predict returned {h}x{w} maps for {size[0]}x{size[1]} images: the undo needs them "
                         "proportional, or each side within 1 of H/k and W/k for one integer factor k")
    if first is not None and (pred.shape[1:] != first.shape[1:] or pred.dtype != first.dtype
                              or pred.device != first.device):
        raise ValueError(f"predict returned {tuple(pred.shape[1:])} {pred.dtype} on {pred.device} for one call and "
                         f"{tuple(first.shape[1:])} {first.dtype} on {first.device} for the first")
    return pred


def tta(
    predict: Callable[[dict], torch.Tensor],
    batch: Mapping[str, torch.Tensor],
    pipe: Pipeline,
    n: int = 8,
    merge: str = "mean",
    generator: torch.Generator | int | None = None,
    chunk: int | None = None,
) -> TTAResult:
    """Predict on ``n`` copies (the original included), undo each, merge over valid copies.

    Args:
        predict: the model, ``predict(batch_dict) -> (B',C,h,w)``; it receives the augmented
            batch dict (``"image"``, and ``"sparse_depth"``/``"intrinsics"`` where given, already
            augmented) for ``B' = chunk * B`` samples (fewer in the last call when ``chunk``
            does not divide ``n``). The output may be at any size
            :meth:`Record.undo` accepts.
        batch: as for :meth:`Pipeline.__call__`.
        pipe: the augmentation of the ``n - 1`` extra copies (e.g. a flip and a small zoom).
            Under ``scale_depth`` the undone depth is rescaled, as :meth:`Record.undo` does.
        n: copies, >= 1 (1 is the plain prediction).
        merge: ``"mean"`` or ``"median"`` per pixel over the copies that saw it.
        generator: CPU generator or seed for the augmentation.
        chunk: copies per ``predict`` call. Default: all ``n`` in one call when the image is
            on a GPU, one copy per call on the CPU. Lower it when ``n * B`` samples do not fit
            in memory.

    Returns:
        :class:`TTAResult` ``(pred, count, spread)``.

    Example:
        >>> import torch, augundo
        >>> pipe = augundo.Pipeline([augundo.HorizontalFlip(p=0.5)])
        >>> batch = {"image": torch.rand(2, 3, 16, 32)}
        >>> res = augundo.tta(lambda b: b["image"][:, :1], batch, pipe, n=4, generator=0)
        >>> torch.allclose(res.pred, batch["image"][:, :1]), int(res.count.min())
        (True, 4)
    """
    if not isinstance(pipe, Pipeline):
        raise TypeError(f"pipe must be an augundo.Pipeline, got {type(pipe).__name__}")
    if not callable(predict):
        raise TypeError(f"predict must be callable (batch dict -> tensor), got {type(predict).__name__}")
    if not is_integer(n) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if merge not in _MERGES:
        raise ValueError(f"merge must be one of {_MERGES}, got {merge!r}")
    n = int(n)
    batch, (b, _, _) = check_batch(batch)
    if chunk is None:
        chunk = 1 if batch["image"].device.type == "cpu" else n
    if not is_integer(chunk) or chunk < 1:
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
    size = tuple(batch["image"].shape[-2:])
    if n == 1:
        pred = _check_pred(predict(dict(batch)), 1, b, size, None)
        ones = torch.ones(b, 1, *pred.shape[-2:], dtype=torch.int64, device=pred.device)
        return TTAResult(pred, ones, torch.zeros_like(pred))
    repeated, keys = _repeat(batch, b, n - 1)
    out, record = pipe(repeated, generator=make_generator(generator))
    preds: list[torch.Tensor] = []
    for copies, part in _chunks(batch, out, keys, b, n, int(chunk)):
        preds.append(_check_pred(predict(part), copies, b, size, preds[0] if preds else None))
    pred = torch.cat(preds)
    undone, valid = record.undo(pred[b:])
    stack = torch.cat([pred[:b], undone]).unflatten(0, (n, b))  # (n,B,C,h,w)
    seen = torch.cat([torch.ones_like(valid[:b]), valid]).unflatten(0, (n, b))  # (n,B,1,h,w)
    return _merge(stack, seen, merge)


def _merge(stack: torch.Tensor, seen: torch.Tensor, merge: str) -> TTAResult:
    """Per pixel over the copies that saw it. An unseen copy's value (the undo's edge fill, which
    may be inf or NaN) is left out by selection, not by a zero weight (0 * inf is NaN); float16 and
    bfloat16 are merged in float32 (their squared differences overflow) and returned in their dtype."""
    count = seen.sum(0)
    x = stack.to(torch.promote_types(stack.dtype, torch.float32))
    if merge == "mean":
        mean = torch.where(seen, x, 0.0).sum(0) / count
        spread = (torch.where(seen, (x - mean) ** 2, 0.0).sum(0) / count).sqrt()
    else:
        mean = _masked_median(x, seen, count)
        spread = _masked_median((x - mean).abs(), seen, count)
    return TTAResult(mean.to(stack.dtype), count, spread.to(stack.dtype))


def _masked_median(stack: torch.Tensor, seen: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
    """Per pixel, the median over the copies that saw it; with an even count, the mean of the two
    middle values (torch's median would take the lower one, biased low for depth)."""
    ordered = stack.masked_fill(~seen, float("inf")).sort(0).values  # unseen copies sort last
    lo = ((count - 1) // 2).unsqueeze(0).expand(1, *stack.shape[1:])
    hi = (count // 2).unsqueeze(0).expand(1, *stack.shape[1:])
    return (ordered.gather(0, lo) + ordered.gather(0, hi)).squeeze(0) / 2

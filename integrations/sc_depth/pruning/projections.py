"""The constraint sets of the pruning methods and their Euclidean projections, as pure tensor functions.

Each ``*_mask`` returns the binary mask of the projection onto its set: ``w * mask`` is the point of
the set nearest to ``w`` in the Frobenius norm (ADMM's ``Z = Proj_S(W + U)``, Zhang et al., "A
systematic DNN weight pruning framework using ADMM", ECCV 2018; PatDNN, Niu et al., ASPLOS 2020).
Masks are bool tensors of ``w``'s shape. Only 4-D convolution weights ``(out, in, kh, kw)`` are
pruned; pattern methods need 3x3 kernels.

- irregular: keep the ``n - round(s n)`` largest |w| of the layer (exactly ``round(s n)`` zeros).
- filter: keep the ``out - round(s out)`` output filters of largest L2 norm.
- pattern: every kernel keeps one pattern of a library (4 of 9 entries, centre included); the
  projection picks, per kernel, the pattern keeping the most energy sum(w^2).
- pattern+connectivity: the same, and additionally only the ``round((1 - c) out in)`` kernels whose
  best pattern keeps the most energy survive; this is the exact projection onto the intersection
  (a removed kernel loses all of its energy, a kept one the least its best pattern allows).
"""
from __future__ import annotations

import itertools

import torch
from torch import Tensor

__all__ = ["METHODS", "CENTRE", "irregular_mask", "filter_mask", "all_patterns", "pattern_codes", "pattern_library",
           "pattern_mask", "project_mask", "pattern_ok"]

METHODS = ("none", "irregular", "filter", "pattern", "pattern+connectivity")
CENTRE = 4  # index of the centre of a flattened 3x3 kernel


def _check(w: Tensor, name: str = "w", three: bool = False) -> None:
    if not isinstance(w, Tensor) or w.dim() != 4:
        raise ValueError(f"`{name}` must be a 4-D convolution weight (out, in, kh, kw), got "
                         f"{tuple(w.shape) if isinstance(w, Tensor) else type(w).__name__}")
    if three and tuple(w.shape[2:]) != (3, 3):
        raise ValueError(f"`{name}`: pattern pruning needs 3x3 kernels, got {tuple(w.shape[2:])}")


def _keep_largest(scores: Tensor, n_prune: int) -> Tensor:
    """Bool mask over a flat score vector keeping all but the ``n_prune`` smallest (exact count).

    Ties go by index: of equal scores, the lowest indices are kept (a stable descending sort;
    ``torch.topk`` alone gives no order among ties).
    """
    flat = scores.flatten()
    keep = torch.zeros(flat.numel(), dtype=torch.bool, device=flat.device)
    n_keep = flat.numel() - n_prune
    if n_keep > 0:
        keep[torch.sort(flat, descending=True, stable=True).indices[:n_keep]] = True
    return keep


def irregular_mask(w: Tensor, sparsity: float) -> Tensor:
    """Magnitude pruning of one layer to exactly ``round(sparsity * w.numel())`` zeros."""
    _check(w)
    n_prune = round(float(sparsity) * w.numel())
    return _keep_largest(w.detach().abs(), n_prune).view(w.shape)


def filter_mask(w: Tensor, sparsity: float) -> Tensor:
    """Whole output filters of smallest L2 norm, exactly ``round(sparsity * out)`` of them (Li et al., ICLR 2017),
    but never all of them: a layer keeps at least one filter."""
    _check(w)
    n_prune = min(round(float(sparsity) * w.shape[0]), w.shape[0] - 1)  # a layer keeps at least one filter
    keep = _keep_largest(w.detach().flatten(1).pow(2).sum(1), n_prune)
    return keep.view(-1, 1, 1, 1).expand(w.shape).clone()


def all_patterns() -> Tensor:
    """The 56 candidate patterns: the centre and 3 of the 8 other entries, as a (56, 9) bool tensor."""
    others = [i for i in range(9) if i != CENTRE]
    rows = []
    for pick in itertools.combinations(others, 3):
        row = torch.zeros(9, dtype=torch.bool)
        row[[CENTRE, *pick]] = True
        rows.append(row)
    return torch.stack(rows)


_BITS = 2 ** torch.arange(9)  # entry i of a flattened 3x3 kernel is bit i of its pattern's code


def pattern_codes(patterns: Tensor) -> Tensor:
    """Each (..., 9) or (..., 3, 3) bool pattern as one integer, bit ``i`` for entry ``i`` (0..511)."""
    if patterns.shape[-2:] == (3, 3):
        patterns = patterns.flatten(-2)
    return (patterns.long() * _BITS.to(patterns.device)).sum(-1)


def pattern_library(weights: list[Tensor], k: int) -> Tensor:
    """PatDNN's library: per kernel the centre + its 3 largest other |w|; the ``k`` most frequent patterns.

    Ties in frequency go to the earlier pattern of :func:`all_patterns`; if fewer than ``k`` distinct
    patterns occur, the library is filled with the remaining candidates in that order.

    Returns:
        (k, 9) bool, every row with exactly 4 True entries including index 4 (the centre).
    """
    if not 1 <= k <= 56:
        raise ValueError(f"the pattern library holds 1..56 patterns (C(8,3) with the centre), got {k}")
    cands = all_patterns()
    code = pattern_codes(cands)
    histogram = torch.zeros(512, dtype=torch.long)
    for w in weights:
        _check(w, three=True)
        a = w.detach().abs().flatten(2).flatten(0, 1).float().cpu()  # (kernels, 9)
        a[:, CENTRE] = float("inf")  # the centre is always kept
        top = torch.topk(a, 4, dim=1).indices
        histogram += torch.bincount(_BITS[top].sum(1), minlength=512)  # the code of centre + top 3
    counts = histogram[code]
    order = sorted(range(len(cands)), key=lambda i: (-int(counts[i]), i))
    return cands[order[:k]]


def pattern_mask(w: Tensor, library: Tensor, connectivity: float = 0.0) -> Tensor:
    """Each kernel keeps the library pattern with the most energy; ``connectivity``: fraction of kernels removed.

    Args:
        w: (out, in, 3, 3) weights.
        library: (k, 9) bool patterns from :func:`pattern_library`.
        connectivity: in [0, 1): remove the ``round(c * out * in)`` kernels whose best pattern keeps the
            least energy (PatDNN's connectivity pruning), which makes the projection exact for the
            intersection of both sets.
    """
    _check(w, three=True)
    if not 0.0 <= connectivity < 1.0:
        raise ValueError(f"connectivity must be in [0, 1), got {connectivity}")
    lib = library.to(device=w.device)
    e = w.detach().flatten(2).flatten(0, 1).pow(2)  # (kernels, 9) energies
    kept = e @ lib.to(e.dtype).T  # (kernels, k) energy each pattern keeps
    best_energy, best = kept.max(dim=1)
    mask = lib[best]  # (kernels, 9)
    if connectivity > 0:
        n_prune = round(connectivity * mask.shape[0])
        mask = mask & _keep_largest(best_energy, n_prune)[:, None]
    return mask.view(w.shape)


def project_mask(method: str, w: Tensor, sparsity: float, library: Tensor | None = None,
                 connectivity: float = 0.0) -> Tensor:
    """The mask of ``Proj_S(w)`` for ``method`` (one of :data:`METHODS` other than ``none``)."""
    if method == "irregular":
        return irregular_mask(w, sparsity)
    if method == "filter":
        return filter_mask(w, sparsity)
    if method in ("pattern", "pattern+connectivity"):
        if library is None:
            raise ValueError(f"{method}: needs a pattern library")
        return pattern_mask(w, library, connectivity if method == "pattern+connectivity" else 0.0)
    raise ValueError(f"unknown pruning method {method!r}; expected one of {', '.join(METHODS[1:])}")


def pattern_ok(kernel_mask: Tensor) -> bool:
    """Every kernel of a (out, in, 3, 3) mask keeps exactly 4 entries, the centre among them (or none at all)."""
    k = kernel_mask.flatten(2).flatten(0, 1)
    n = k.sum(1)
    return bool((((n == 4) & k[:, CENTRE]) | (n == 0)).all())

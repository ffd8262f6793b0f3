"""The four augmentation modes of the trainer: what each network sees and what the loss sees.

A :class:`Snippet` is a target frame t with its references (t-1, t+1). Each mode builds, from
the original snippet, the depth network's inputs, the pose network's inputs, the frames and
intrinsics the loss uses, and (augundo only) how to bring predicted depths back; the networks'
outputs, back in the loss frame, are :class:`Predictions`:

========  ====================  ==================  =====================================
mode      depth-net input       pose-net input      loss frames / K
========  ====================  ==================  =====================================
none      original              original            original
standard  SC-Depth flip+scale   same as depth net   augmented snippet, updated K
naive     preset, whole snippet same as depth net   geometric ops only, augmented K
augundo   preset, target (+refs) original            original (depth undone, masked)
========  ====================  ==================  =====================================

``standard`` and ``naive`` augment the whole snippet with one set of parameters and treat a
flipped snippet as a *mirrored world* (as SC-Depth's own flip does): the loss K keeps
``fx > 0`` with ``cx' = W - 1 - cx``, so the pose network is asked for the motion it sees in the
mirrored frames. (augundo's ``out["intrinsics"]`` are the exact intrinsics of the flipped image
of the *same* world, ``fx' = -fx``; composing with ``diag(-1, 1, 1)`` turns one into the other.)
All geometry goes through augundo's kernels and records: nothing here re-implements a warp.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

import augundo
from augundo import geometry


@dataclass
class Snippet:
    """Frames of one batch: ``tgt`` (B,3,H,W), ``refs`` list of (B,3,H,W), ``K`` (B,3,3)."""

    tgt: torch.Tensor
    refs: list[torch.Tensor]
    K: torch.Tensor

    @staticmethod
    def from_batch(batch: dict, device: torch.device, memory_format: torch.memory_format = torch.contiguous_format
                   ) -> Snippet:
        """The batch's frames on ``device`` (in ``memory_format``) and its intrinsics."""
        refs = [r.to(device).contiguous(memory_format=memory_format) for r in batch["ref_images"].unbind(1)]
        tgt = batch["image"].to(device).contiguous(memory_format=memory_format)
        return Snippet(tgt, refs, batch["intrinsics"].to(device))


@dataclass
class Views:
    """What a mode hands to the networks and to the loss."""

    depth_in: Snippet  # the depth network's inputs (K unused)
    pose_in: Snippet  # the pose network's inputs (K unused)
    loss: Snippet  # frames and K of the loss
    record: augundo.Record | None = None  # augundo: record of the stacked [tgt, *refs] (or [tgt]) augmentation
    augmented_frames: int = 0  # augundo: how many leading frames (tgt, then refs) the record covers

    def undo(self, depths: list[list[torch.Tensor]]) -> tuple[list[list[torch.Tensor]], list[torch.Tensor | None]]:
        """augundo: warp the augmented frames' depth scales back; returns (depths, validity per frame).

        The validity is the finest scale's, ANDed with each coarser scale's nearest-upsampled one
        (the loss reads the coarse scales upsampled the same way). Frames the record does not cover
        (the refs with ``--augment-refs no``) pass through with validity ``None`` (all valid).

        Args:
            depths: per frame (tgt first, then refs), the list of depth scales (B,1,h,w).
        """
        if self.record is None:
            return depths, [None] * len(depths)
        n = self.augmented_frames or len(depths)
        rest = [list(d) for d in depths[n:]]
        depths = depths[:n]
        undone_scales, valid = [], None
        for s in range(len(depths[0])):
            out, v = self.record.undo(torch.cat([d[s] for d in depths]))
            undone_scales.append(out.chunk(n))
            if valid is not None and v.shape[-2:] != valid.shape[-2:]:
                # the loss reads a coarse scale nearest-upsampled to the finest: a pixel is valid only
                # where every scale it reads was seen (else a coarse pixel outside the view reaches it)
                v = torch.nn.functional.interpolate(v.to(out.dtype), valid.shape[-2:], mode="nearest") > 0.5
            valid = v if valid is None else valid & v
        valid = valid.chunk(n)
        undone = [[undone_scales[s][f] for s in range(len(undone_scales))] for f in range(n)]
        return undone + rest, list(valid) + [None] * len(rest)


@dataclass(frozen=True)
class Predictions:
    """The networks' outputs of one step, in the loss frame.

    depths: per frame (target first, then refs), the depth scales (B,1,H,W), finest first, undone
    in augundo mode; valids: per frame, the (B,1,H,W) bool undo validity or None (all valid);
    poses / poses_inv: per ref, (B,6) target -> ref and ref -> target.
    """

    depths: list[list[torch.Tensor]]
    valids: list[torch.Tensor | None]
    poses: list[torch.Tensor]
    poses_inv: list[torch.Tensor]


def _mirror_world(k: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """Right-multiply by diag(-1,1,1) where the map flips handedness (det < 0)."""
    flip = torch.linalg.det(matrix[:, :2, :2]) < 0
    sign = torch.ones(k.shape[0], 3, dtype=k.dtype, device=k.device)
    sign[flip.to(k.device), 0] = -1
    return k * sign[:, None, :]


def sc_depth_standard_matrix(batch: int, size: tuple[int, int], generator: torch.Generator) -> torch.Tensor:
    """SC-Depth's RandomHorizontalFlip (p=0.5) + RandomScaleCrop as one (B,3,3) matrix per sample.

    Scale: independent ``sx, sy ~ U(1, 1.15)``; the frame is resized to
    ``(int(H sy), int(W sx))`` and cropped back to H x W at a random integer offset.
    """
    h, w = size
    flip = augundo.HorizontalFlip(p=0.5)
    flip_matrix = flip.matrix(flip.sample(batch, generator), size)  # the library's own flip
    s = 1 + 0.15 * torch.rand(batch, 2, generator=generator, dtype=torch.float64)
    sw, sh = (w * s[:, 0]).floor(), (h * s[:, 1]).floor()
    ox = (torch.rand(batch, generator=generator, dtype=torch.float64) * (sw - w + 1)).floor()
    oy = (torch.rand(batch, generator=generator, dtype=torch.float64) * (sh - h + 1)).floor()
    scale = geometry.identity(batch)
    scale[:, 0, 0], scale[:, 1, 1] = sw / w, sh / h
    return geometry.translation(-ox, -oy) @ scale @ flip_matrix  # resize, then crop at (ox, oy)


def _warp_snippet(snippet: Snippet, matrix: torch.Tensor) -> Snippet:
    """Warp every frame of the snippet once with the same per-sample matrix (``augundo.apply_matrix``:
    one bilinear resampling, flips as index ops, exact K')."""
    refs = torch.stack(snippet.refs, 1)  # (B,R,3,H,W): the references follow the target's geometry
    out, _ = augundo.apply_matrix({"image": snippet.tgt, "intrinsics": snippet.K, "refs": refs}, matrix,
                                  extra={"refs": "image"})
    return Snippet(out["image"], list(out["refs"].unbind(1)), _mirror_world(out["intrinsics"], matrix))


def split_pipeline(pipe: augundo.Pipeline) -> tuple[augundo.Pipeline, augundo.Pipeline]:
    """(geometric ops, every other op) of ``pipe``, each as a pipeline with ``pipe``'s options."""
    geo = [t for t in pipe.transforms if isinstance(t, augundo.GeometricTransform)]
    rest = [t for t in pipe.transforms if not isinstance(t, augundo.GeometricTransform)]
    return augundo.Pipeline(geo, **pipe.options), augundo.Pipeline(rest, **pipe.options)


def _naive_views(snippet: Snippet, pipe: augundo.Pipeline, generator: torch.Generator) -> Views:
    """Supplement Tables 8-9, "+ Naive Geo Aug": one geometric draw for the whole snippet, nothing undone.

    The geometric ops move every frame and K, and the loss compares those frames. The colour and
    occlusion ops change only the networks' inputs, as in every standard pipeline: they run on the
    snippet stacked into one tall image per sample (B, 3, n H, W), so contrast blends with one mean
    per snippet and each frame gets the same colours, then the geometric draw is replayed on them.
    An occlusion op is drawn once over that tall image, so its patches fall differently in each frame.
    """
    geo, colour = split_pipeline(pipe)
    n, h = 1 + len(snippet.refs), snippet.tgt.shape[-2]
    out, record = geo({"image": snippet.tgt, "intrinsics": snippet.K}, generator=generator)
    refs = [geo.replay({"image": r}, record)["image"] for r in snippet.refs]  # same draw, whole snippet
    loss = Snippet(out["image"], refs, _mirror_world(out["intrinsics"], record.matrix))
    if not colour.transforms:
        return Views(loss, loss, loss)
    tall, _ = colour({"image": torch.cat([snippet.tgt, *snippet.refs], dim=2)}, generator=generator)
    frames = [geo.replay({"image": f}, record)["image"] for f in tall["image"].split(h, dim=2)]
    net_in = Snippet(frames[0], frames[1:n], loss.K)
    return Views(net_in, net_in, loss)


def make_views(mode: str, snippet: Snippet, pipe: augundo.Pipeline | None, generator: torch.Generator, *,
               augment_refs: bool = False) -> Views:
    """Build the networks' and the loss's views of ``snippet`` for ``mode``.

    ``augment_refs`` (augundo only): augment the reference frames' depth-net inputs too, each
    independently (True), or only the target's, as AugUndo's Algorithm 1 does (False).
    """
    if mode == "none":
        return Views(snippet, snippet, snippet)
    if mode == "standard":
        b, _, h, w = snippet.tgt.shape
        aug = _warp_snippet(snippet, sc_depth_standard_matrix(b, (h, w), generator))
        return Views(aug, aug, aug)
    if pipe is None:
        raise ValueError(f"mode {mode!r} needs an augundo pipeline")
    if mode == "naive":
        return _naive_views(snippet, pipe, generator)
    if mode == "augundo":
        if not augment_refs:  # Algorithm 1: only I_t is augmented
            out, record = pipe({"image": snippet.tgt}, generator=generator)
            return Views(Snippet(out["image"], snippet.refs, snippet.K), snippet, snippet, record, 1)
        frames = torch.cat([snippet.tgt, *snippet.refs])  # every depth-net input augmented independently
        out, record = pipe({"image": frames}, generator=generator)
        parts = out["image"].chunk(1 + len(snippet.refs))
        return Views(Snippet(parts[0], list(parts[1:]), snippet.K), snippet, snippet, record, 1 + len(snippet.refs))
    raise ValueError(f"unknown augmentation mode {mode!r}")

"""Shared test data: one tiny synthetic world per test run, and one batch builder.

``tiny_world`` is rendered once per session (3 sequences = train, val, test; 12 frames; 64x224;
one moving car each) and read by the reader, world and trainer tests; a test that needs another
size reads it resized (the trainer trains at 64x96). Tests must not write into it.
"""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

TINY_WORLD = dict(sequences=3, frames=12, size=(64, 224), seed=5, moving_objects=1)


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory) -> Path:
    from integrations.world import render_world

    return render_world(tmp_path_factory.mktemp("tiny") / "world", progress=False, **TINY_WORLD)


def make_batch(b: int = 2, size: tuple[int, int] = (64, 96), refs: int = 2, seed: int = 0,
               low: float = 0.0, high: float = 1.0) -> dict[str, torch.Tensor]:
    """A random SC-Depth batch: ``image`` (B,3,H,W), ``ref_images`` (B,refs,3,H,W), ``intrinsics`` (B,3,3).

    Pixel values are uniform in [low, high); K is KITTI-like for the size (fx = 0.58 W, fy = 1.92 H,
    principal point at the centre, OpenCV convention).
    """
    g = torch.Generator().manual_seed(seed)
    h, w = size
    k = torch.tensor([[0.58 * w, 0, (w - 1) / 2], [0, 1.92 * h, (h - 1) / 2], [0, 0, 1.0]])
    return {
        "image": low + (high - low) * torch.rand(b, 3, h, w, generator=g),
        "ref_images": low + (high - low) * torch.rand(b, refs, 3, h, w, generator=g),
        "intrinsics": k.repeat(b, 1, 1),
    }

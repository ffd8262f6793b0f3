"""Shared test data: one tiny synthetic world per test run, and one batch builder (``make_batch``).

``tiny_world`` is rendered once per session (3 sequences = train, val, test; 12 frames; 64x224;
one moving car each) and read by the reader, world and trainer tests; a test that needs another
size reads it resized (the trainer trains at 64x96). Tests must not write into it.
"""
from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest
import torch

# Checkpoints skip their fsync in the tests (and in the CLIs they start): ~0.5 s per checkpoint of
# the networks, and no test cuts the power (integrations/sc_depth/runfiles.py: atomic_write).
os.environ.setdefault("AUGUNDO_FSYNC", "0")


@pytest.fixture(autouse=True, scope="session")
def _malloc_as_it_is():
    """``train`` (and the demo, the benchmarks) would make this process keep its freed memory for good
    (integrations/memory.py); the suite leaves pytest's malloc as it is. The tests of that setting
    run it in subprocesses (tests/test_trainer.py, tests/test_benchmarks.py)."""
    from integrations import memory

    real = memory.keep_freed_memory
    memory.keep_freed_memory = lambda: True  # as if it took, without touching the allocator
    yield
    memory.keep_freed_memory = real

TINY_WORLD = dict(sequences=3, frames=12, size=(64, 224), seed=5, moving_objects=1)


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory) -> Path:
    from integrations.world import render_world

    return render_world(tmp_path_factory.mktemp("tiny") / "world", progress=False, **TINY_WORLD)


def make_batch(b: int = 2, size: tuple[int, int] = (64, 96), refs: int = 2, seed: int = 0,
               low: float = 0.0, high: float = 1.0, *, depth: tuple[float, float] | None = None,
               sparse: float = 0.0, smooth: bool = False, focal: float | None = None) -> dict[str, torch.Tensor]:
    """The one random batch of the tests: SC-Depth snippets and augundo batches alike.

    Keys: ``image`` (B,3,H,W), uniform in [low, high), or with ``smooth`` a low-frequency colour field
    plus a little texture; ``ref_images`` (B,refs,3,H,W) when ``refs`` > 0; ``depth`` (B,1,H,W) uniform
    over the ``depth`` range when one is given; ``sparse_depth`` (B,1,H,W): that depth at a
    ``sparse`` fraction of the pixels, 0 elsewhere; ``intrinsics`` (B,3,3), OpenCV convention:
    KITTI-like for the size (fx = 0.58 W, fy = 1.92 H) or fx = fy = ``focal``, principal point at
    the centre.
    """
    g = torch.Generator().manual_seed(seed)
    h, w = size
    if smooth:
        base = torch.nn.functional.interpolate(torch.rand(b, 3, max(1, h // 8), max(1, w // 8), generator=g),
                                               size=(h, w), mode="bilinear", align_corners=False)
        unit = 0.85 * base + 0.15 * torch.rand(b, 3, h, w, generator=g)
    else:
        unit = torch.rand(b, 3, h, w, generator=g)
    fx, fy = (0.58 * w, 1.92 * h) if focal is None else (focal, focal)
    k = torch.tensor([[fx, 0, (w - 1) / 2], [0, fy, (h - 1) / 2], [0, 0, 1.0]])
    out = {"image": low + (high - low) * unit, "intrinsics": k.repeat(b, 1, 1)}
    if refs:
        out["ref_images"] = low + (high - low) * torch.rand(b, refs, 3, h, w, generator=g)
    if depth is not None:
        out["depth"] = depth[0] + (depth[1] - depth[0]) * torch.rand(b, 1, h, w, generator=g)
        if sparse:
            out["sparse_depth"] = torch.where(torch.rand(b, 1, h, w, generator=g) < sparse, out["depth"], 0.0)
    return out


def load_example(name: str, folder: str = "examples"):
    """Import ``FOLDER/NAME.py`` (an example or a benchmark script) as the module ``NAME``, registered
    in ``sys.modules``, where the dataclasses of the study scripts look their module up."""
    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[1] / folder / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module

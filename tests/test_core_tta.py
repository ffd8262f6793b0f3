"""Test-time augmentation: copies batched, undone, merged over the copies that saw each pixel."""
from __future__ import annotations

from functools import partial

import pytest
import torch
from conftest import make_batch as _make_batch

import augundo
from augundo import HorizontalFlip, Resize, Rotate

# conftest's one builder, image and intrinsics only (32x64)
make_batch = partial(_make_batch, size=(32, 64), refs=0)


def equivariant(batch: dict) -> torch.Tensor:
    """A 'model' that commutes with any geometry: it predicts its input's first channel."""
    return batch["image"][:, :1]


def test_tta_of_an_equivariant_model_is_the_model() -> None:
    batch = make_batch()
    pipe = augundo.Pipeline([HorizontalFlip(p=0.5), Resize((1.0, 1.2), p=0.5)])
    res = augundo.tta(equivariant, batch, pipe, n=8, generator=0)
    assert res.pred.shape == (2, 1, 32, 64) and res.count.dtype == torch.int64
    assert int(res.count.min()) >= 1 and int(res.count.max()) == 8
    inner = res.count == 8  # pixels seen by every copy: only bilinear smoothing differs
    assert float((res.pred - batch["image"][:, :1]).abs()[inner].median()) < 0.05


def test_tta_merges_over_valid_copies_only() -> None:
    """A zoom-in copy does not see the border: there the count drops and only the others vote."""
    batch = make_batch(1)
    pipe = augundo.Pipeline([Resize((1.5, 1.5), p=1.0)])
    constant = lambda b: torch.full((b["image"].shape[0], 1, 32, 64), 3.0)  # noqa: E731
    res = augundo.tta(constant, batch, pipe, n=3, generator=0)
    assert int(res.count[0, 0, 0, 0]) == 1 and int(res.count[0, 0, 16, 32]) == 3
    assert torch.allclose(res.pred, torch.tensor(3.0)) and torch.allclose(res.spread, torch.tensor(0.0))


def test_tta_batches_copies_and_chunks_give_the_same_answer() -> None:
    batch = make_batch(3)
    calls = []

    def model(b: dict) -> torch.Tensor:
        calls.append(b["image"].shape[0])
        return torch.nn.functional.avg_pool2d(b["image"][:, :1], 2)  # a half-resolution decoder

    pipe = augundo.Pipeline([HorizontalFlip(p=0.5), Rotate((-10.0, 10.0), p=0.5)])
    whole = augundo.tta(model, batch, pipe, n=8, generator=1, chunk=8)
    assert calls == [24]  # one call for all 8 copies of 3 samples
    calls.clear()
    augundo.tta(model, batch, pipe, n=8, generator=1)
    assert calls == [3] * 8  # on the CPU the default is one copy per call
    calls.clear()
    parts = augundo.tta(model, batch, pipe, n=8, generator=1, chunk=3)
    assert calls == [9, 9, 6]
    assert torch.allclose(whole.pred, parts.pred) and torch.equal(whole.count, parts.count)
    assert whole.pred.shape == (3, 1, 16, 32)


def test_tta_median_and_spread() -> None:
    batch = make_batch(1)
    pipe = augundo.Pipeline([HorizontalFlip(p=1.0)])
    outputs = iter([torch.cat([torch.full((1, 1, 32, 64), 1.0), torch.full((2, 1, 32, 64), 5.0)])])
    res = augundo.tta(lambda b: next(outputs), batch, pipe, n=3, merge="median", generator=0, chunk=3)
    assert torch.allclose(res.pred, torch.tensor(5.0)) and torch.allclose(res.spread, torch.tensor(0.0))
    outputs = iter([torch.cat([torch.full((1, 1, 32, 64), 1.0), torch.full((2, 1, 32, 64), 5.0)])])
    res = augundo.tta(lambda b: next(outputs), batch, pipe, n=3, merge="mean", generator=0, chunk=3)
    assert torch.allclose(res.pred, torch.tensor(11 / 3)) and torch.allclose(res.spread, torch.tensor((32 / 9) ** 0.5))


def test_tta_n1_is_the_plain_prediction_and_errors() -> None:
    batch = make_batch()
    pipe = augundo.Pipeline([HorizontalFlip(p=0.5)])
    res = augundo.tta(equivariant, batch, pipe, n=1)
    assert torch.equal(res.pred, batch["image"][:, :1]) and bool((res.count == 1).all())
    with pytest.raises(ValueError, match="n must"):
        augundo.tta(equivariant, batch, pipe, n=0)
    with pytest.raises(ValueError, match="merge"):
        augundo.tta(equivariant, batch, pipe, merge="max")
    with pytest.raises(TypeError, match="pipe"):
        augundo.tta(equivariant, batch, "kitti-mono")
    with pytest.raises(ValueError, match="predict must return"):
        augundo.tta(lambda b: b["image"][:1, :1], batch, pipe, n=2)


def test_tta_median_of_an_even_count_is_the_middle_mean() -> None:
    batch = make_batch(1)
    pipe = augundo.Pipeline([HorizontalFlip(p=1.0)])
    outputs = iter([torch.full((1, 1, 32, 64), 2.0), torch.full((1, 1, 32, 64), 6.0)])
    res = augundo.tta(lambda b: next(outputs), batch, pipe, n=2, merge="median", generator=0)
    assert torch.allclose(res.pred, torch.tensor(4.0)) and torch.allclose(res.spread, torch.tensor(2.0))


@pytest.mark.parametrize("dtype, edge", [(torch.float32, float("inf")), (torch.float16, 10.0)])
@pytest.mark.parametrize("merge", ["mean", "median"])
def test_an_unseen_copy_does_not_reach_the_merge(dtype, edge, merge) -> None:
    """A zoom-in copy does not see the border; the undo fills it from that copy's edge. An inf there
    made the mean NaN (inf * 0), and float16's squared differences overflowed the spread."""
    batch = make_batch(1)
    pipe = augundo.Pipeline([Resize((1.5, 1.5), p=1.0)])
    calls = []

    def model(b):
        out = torch.full((b["image"].shape[0], 1, 32, 64), 300.0, dtype=dtype)
        if calls:  # the zoomed copy: another value on its top row, which the border pixels are filled from
            out[..., 0, :] = edge
        calls.append(1)
        return out

    res = augundo.tta(model, batch, pipe, n=2, merge=merge, generator=0)
    alone = res.count == 1
    assert int(alone.sum()) > 0 and res.pred.dtype == dtype
    assert bool((res.pred[alone] == 300).all()) and bool((res.spread[alone] == 0).all())


def test_a_tensor_shared_by_the_batch_goes_whole_to_every_call() -> None:
    """Only the per-sample tensors are split by copy: a (4,) table beside B = 2, n = 3 was cut in
    halves because its length happened to be B * (n - 1)."""
    batch = {**make_batch(2), "table": torch.arange(4.0)}
    seen = []

    def model(b):
        seen.append(b["table"].tolist())
        return b["image"][:, :1]

    augundo.tta(model, batch, augundo.Pipeline([HorizontalFlip(p=0.5)]), n=3, generator=0, chunk=1)
    assert seen == [[0.0, 1.0, 2.0, 3.0]] * 3


@pytest.mark.parametrize("n", [1, 3])
def test_predict_output_is_checked_alike_for_any_n(n) -> None:
    """n = 1 accepted integer maps and sizes the undo refuses; n > 1 gave torch.cat's own errors."""
    batch, pipe = make_batch(2), augundo.Pipeline([HorizontalFlip(p=0.5)])
    with pytest.raises(TypeError, match="floating-point torch.Tensor, got list$"):
        augundo.tta(lambda b: [b["image"]], batch, pipe, n=n)
    with pytest.raises(TypeError, match="got a tensor of torch.int64"):
        augundo.tta(lambda b: b["image"][:, :1].long(), batch, pipe, n=n)
    with pytest.raises(ValueError, match="7x7 maps for 32x64 images"):
        augundo.tta(lambda b: b["image"][:, :1, :7, :7], batch, pipe, n=n)
    res = augundo.tta(lambda b: b["image"][:, :1, ::2, ::2], batch, pipe, n=n)  # a decoder's half size
    assert res.pred.shape == (2, 1, 16, 32)


def test_float16_copies_far_apart_merge_in_float32() -> None:
    """Two seen float16 copies 0 and 600 apart: their squared difference (360000) overflows float16
    (max 65504), which made the spread inf; merged in float32 it is 300, returned as float16."""
    batch = make_batch(1)
    pipe = augundo.Pipeline([HorizontalFlip(p=1.0)])  # the flipped copy sees every pixel
    outputs = iter([torch.zeros(1, 1, 32, 64, dtype=torch.float16), torch.full((1, 1, 32, 64), 600.0,
                                                                              dtype=torch.float16)])
    res = augundo.tta(lambda b: next(outputs), batch, pipe, n=2, generator=0)
    assert res.pred.dtype == res.spread.dtype == torch.float16 and bool((res.count == 2).all())
    assert bool((res.pred == 300).all()) and bool((res.spread == 300).all())


def test_median_spread_is_over_the_seen_copies_only() -> None:
    """n = 3 with one zoomed copy: a border pixel is seen by the original (0) and the unzoomed copy (4):
    median 2, MAD 2. The zoomed copy's fill there (2, |2 - 2| = 0) must not pull the MAD to 1."""
    batch = make_batch(1)
    pipe = augundo.Pipeline([Resize((1.5, 1.5), p=0.5)])
    two_copies = {k: v.repeat(2, *[1] * (v.ndim - 1)) for k, v in batch.items()}  # as tta stacks them
    seed = next(s for s in range(100) if int((pipe(two_copies, generator=s)[1].zoom > 1).sum()) == 1)

    def model(b):
        same = torch.equal(b["image"], batch["image"])
        value = 0.0 if not calls else (4.0 if same else 2.0)
        calls.append(1)
        return torch.full((1, 1, 32, 64), value)

    calls = []
    res = augundo.tta(model, batch, pipe, n=3, merge="median", generator=seed, chunk=1)
    two = res.count == 2
    assert int(two.sum()) > 0
    assert bool((res.pred[two] == 2).all()) and bool((res.spread[two] == 2).all())

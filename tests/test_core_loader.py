"""augundo.wrap over torch DataLoaders (dict and tuple batches) and other iterables."""
from __future__ import annotations

import pytest
import torch
from torch.utils.data import DataLoader, Dataset

import augundo

H, W, N, BS = 32, 64, 10, 4


class DictSet(Dataset):
    def __init__(self) -> None:
        g = torch.Generator().manual_seed(0)
        self.images = torch.rand(N, 3, H, W, generator=g)
        self.sparse = torch.where(torch.rand(N, 1, H, W, generator=g) < 0.05, 3.0 + torch.rand(N, 1, H, W, generator=g),
                                  torch.zeros(()))
        self.k = torch.tensor([[80.0, 0.0, 31.5], [0.0, 80.0, 15.5], [0.0, 0.0, 1.0]])

    def __len__(self) -> int:
        return N

    def __getitem__(self, i: int) -> dict:
        return {"image": self.images[i], "sparse_depth": self.sparse[i], "intrinsics": self.k.clone(),
                "index": i, "name": f"frame{i:03d}"}


class TupleSet(DictSet):
    def __getitem__(self, i: int) -> tuple:
        return self.images[i], self.sparse[i], self.k.clone()


PIPE = augundo.Pipeline([augundo.HorizontalFlip(p=0.5), augundo.Rotate((-10.0, 10.0), p=0.5),
                         augundo.Brightness(p=0.5), augundo.PointRemoval(p=0.5)])


def test_wrap_dict_dataloader() -> None:
    ds = DictSet()
    loader = DataLoader(ds, batch_size=BS, shuffle=False)
    wrapped = augundo.wrap(loader, PIPE, generator=0)
    assert len(wrapped) == len(loader) == 3
    seen = 0
    for n, (out, record, batch) in enumerate(wrapped):
        b = batch["image"].shape[0]
        lo = n * BS
        assert isinstance(record, augundo.Record) and record.batch_size == b and record.size == (H, W)
        # the original batch comes back untouched: exactly what the loader produced
        assert torch.equal(batch["image"], ds.images[lo:lo + b])
        assert torch.equal(batch["sparse_depth"], ds.sparse[lo:lo + b])
        assert batch["name"] == [f"frame{i:03d}" for i in range(lo, lo + b)]
        assert set(out) == set(batch)
        for key in ("image", "sparse_depth", "intrinsics"):
            assert out[key].shape == batch[key].shape
        assert out["name"] is batch["name"] and torch.equal(out["index"], batch["index"])
        # what came out is what the pipeline does to that batch
        again = PIPE.replay(batch, record)
        for key in ("image", "sparse_depth", "intrinsics"):
            assert torch.equal(again[key], out[key])
        pred, valid = record.undo(torch.rand(b, 1, H // 2, W // 2))
        assert pred.shape == (b, 1, H // 2, W // 2)
        seen += b
    assert seen == N


def test_wrap_augments_each_batch_differently_and_seed_reproduces() -> None:
    loader = DataLoader(DictSet(), batch_size=BS)
    first = [(o["image"], r.matrix) for o, r, _ in augundo.wrap(loader, PIPE, generator=7)]
    second = [(o["image"], r.matrix) for o, r, _ in augundo.wrap(loader, PIPE, generator=7)]
    other = [(o["image"], r.matrix) for o, r, _ in augundo.wrap(loader, PIPE, generator=8)]
    assert all(torch.equal(a[0], b[0]) and torch.equal(a[1], b[1]) for a, b in zip(first, second))
    assert not all(torch.equal(a[1], b[1]) for a, b in zip(first, other))
    # one generator for the whole iteration: batch 0 and batch 1 don't draw the same parameters
    assert not torch.equal(first[0][1][:2], first[1][1][:2])


def test_wrap_tuple_dataloader_with_keys() -> None:
    ds = TupleSet()
    loader = DataLoader(ds, batch_size=BS)
    keys = ("image", "sparse_depth", "intrinsics")
    wrapped = augundo.wrap(loader, PIPE, keys=keys, generator=1)
    assert len(wrapped) == 3
    for n, (out, record, batch) in enumerate(wrapped):
        assert isinstance(batch, dict) and tuple(batch) == keys
        assert set(out) == set(keys)
        lo = n * BS
        assert torch.equal(batch["image"], ds.images[lo:lo + BS][: batch["image"].shape[0]])
        assert torch.equal(PIPE.replay(batch, record)["image"], out["image"])


def test_wrap_device_cpu_moves_tensors_and_keeps_the_rest() -> None:
    loader = DataLoader(DictSet(), batch_size=BS)
    for out, record, batch in augundo.wrap(loader, PIPE, device="cpu", generator=0):
        for key in ("image", "sparse_depth", "intrinsics"):
            assert batch[key].device.type == "cpu" and out[key].device.type == "cpu"
        assert isinstance(batch["name"], list)
    for out, _, batch in augundo.wrap(loader, PIPE, device=torch.device("cpu"), generator=0):
        assert out["image"].device == torch.device("cpu")


def test_wrap_does_not_modify_the_loaders_tensors() -> None:
    raw = [{"image": torch.rand(BS, 3, H, W), "sparse_depth": torch.zeros(BS, 1, H, W)} for _ in range(2)]
    before = [{k: v.clone() for k, v in d.items()} for d in raw]
    every = augundo.Pipeline([augundo.Brightness(p=1.0), augundo.GaussianNoise(p=1.0), augundo.PatchRemoval(p=1.0),
                              augundo.Rotate(p=1.0)])
    for (out, _, batch), original, b in zip(augundo.wrap(raw, every, generator=0), raw, before):
        assert batch["image"] is original["image"]  # no copy needed, nothing moved
        assert torch.equal(original["image"], b["image"])
        assert not torch.equal(out["image"], b["image"])


def test_wrap_any_iterable_and_len() -> None:
    def gen():
        for _ in range(3):
            yield {"image": torch.rand(2, 3, H, W)}

    wrapped = augundo.wrap(gen(), PIPE, generator=0)
    with pytest.raises(TypeError):
        len(wrapped)
    assert sum(1 for _ in wrapped) == 3
    assert len(augundo.wrap([{"image": torch.rand(2, 3, H, W)}] * 5, PIPE)) == 5
    # list batches work like tuples
    out, _, batch = next(iter(augundo.wrap([[torch.rand(2, 3, H, W)]], PIPE, keys=["image"], generator=0)))
    assert out["image"].shape == (2, 3, H, W) and set(batch) == {"image"}


def test_wrap_accepts_a_generator_object() -> None:
    loader = DataLoader(DictSet(), batch_size=BS)
    a = [r.matrix for _, r, _ in augundo.wrap(loader, PIPE, generator=torch.Generator().manual_seed(3))]
    b = [r.matrix for _, r, _ in augundo.wrap(loader, PIPE, generator=3)]
    assert all(torch.equal(x, y) for x, y in zip(a, b))


def test_wrap_checks_keys_and_device_at_the_call() -> None:
    """A review: keys="image" (five one-letter keys) and repeated keys failed, or silently dropped an
    entry, at the first batch; a device this machine lacks raised an AssertionError there."""
    data = [(torch.rand(2, 3, H, W), torch.zeros(2, 1, H, W))]
    with pytest.raises(TypeError, match="keys"):
        augundo.wrap(data, PIPE, keys="image")
    with pytest.raises(ValueError, match="distinct"):
        augundo.wrap(data, PIPE, keys=("image", "image"))
    with pytest.raises(ValueError, match="distinct"):
        augundo.wrap(data, PIPE, keys=("image", 1))
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device"):
            augundo.wrap(data, PIPE, device="cuda")


def test_wrap_moves_nested_tensors_and_is_true_without_len() -> None:
    from collections import namedtuple

    from augundo.loader import _move

    Cam = namedtuple("Cam", "k name")
    batch = {"image": torch.rand(1), "refs": [torch.rand(1), torch.rand(1)], "cam": {"K": torch.eye(3)},
             "nt": Cam(torch.rand(1), "x"), "name": ["a"]}
    moved = _move(batch, torch.device("meta"))
    assert moved["refs"][1].is_meta and moved["cam"]["K"].is_meta and moved["nt"].k.is_meta
    assert moved["nt"].name == "x" and moved["name"] == ["a"] and isinstance(moved["nt"], Cam)
    assert bool(augundo.wrap(iter([]), PIPE))  # truth without a len()


def test_iterating_a_wrap_again_is_a_new_epoch_with_new_draws() -> None:
    """One generator for the whole life of the wrap: a second pass (epoch 2) must not replay epoch 1,
    while a fresh wrap with the same seed does."""
    loader = DataLoader(DictSet(), batch_size=BS)
    wrapped = augundo.wrap(loader, PIPE, generator=7)
    epoch1 = [r.matrix for _, r, _ in wrapped]
    epoch2 = [r.matrix for _, r, _ in wrapped]
    fresh = [r.matrix for _, r, _ in augundo.wrap(loader, PIPE, generator=7)]
    assert all(torch.equal(a, b) for a, b in zip(epoch1, fresh))
    assert not all(torch.equal(a, b) for a, b in zip(epoch1, epoch2))

"""Bad input -> ValueError/TypeError naming the input, raised at the boundary (never IndexError or a
deep torch RuntimeError)."""
from __future__ import annotations

import re

import numpy as np
import pytest
import torch
from conftest import make_batch

import augundo
from augundo import (
    Brightness,
    Contrast,
    Gamma,
    GaussianNoise,
    HorizontalFlip,
    Hue,
    PatchRemoval,
    PointRemoval,
    Resize,
    ResizeDown,
    ResizeUp,
    Rotate,
    Saturation,
    Translate,
    VerticalFlip,
)

B, H, W = 2, 32, 64


def batch(**overrides) -> dict:
    """conftest's batch (2 x 32x64, depth 1-2 m, 5% sparse points, fx = fy = 100) with keys replaced or
    (None) removed."""
    d = make_batch(B, (H, W), refs=0, depth=(1.0, 2.0), sparse=0.05, focal=100.0)
    d.update(overrides)
    return {k: v for k, v in d.items() if v is not None}


def raises_naming(name: str | re.Pattern, fn, *args, exc=(ValueError, TypeError), **kwargs):
    """Run fn; it must raise ValueError/TypeError (not IndexError/RuntimeError) whose message names ``name``."""
    with pytest.raises(Exception) as info:
        fn(*args, **kwargs)
    e = info.value
    assert isinstance(e, exc), f"{type(e).__name__}: {e}"
    assert not isinstance(e, (IndexError, RuntimeError, KeyError)), f"{type(e).__name__}: {e}"
    msg = str(e)
    if isinstance(name, re.Pattern):
        assert name.search(msg), f"message does not name {name.pattern!r}: {msg}"
    else:
        assert name in msg, f"message does not name {name!r}: {msg}"
    return e


PIPE = augundo.Pipeline([HorizontalFlip(p=0.5), Rotate(p=0.5), PointRemoval(p=0.5), Brightness(p=0.5)])
DEPTH = re.compile(r"(?<!sparse_)depth")

BAD_BATCHES = {
    # key: (batch, name that must appear, exception type)
    "not a dict": (lambda: [torch.rand(B, 3, H, W)], "batch", TypeError),
    "tensor batch": (lambda: torch.rand(B, 3, H, W), "batch", TypeError),
    "no image": (lambda: batch(image=None), "image", ValueError),
    "image numpy": (lambda: batch(image=np.random.rand(B, 3, H, W).astype(np.float32)), "image", TypeError),
    "image uint8": (lambda: batch(image=(torch.rand(B, 3, H, W) * 255).to(torch.uint8)), "image", TypeError),
    "image int64": (lambda: batch(image=torch.zeros(B, 3, H, W, dtype=torch.int64)), "image", TypeError),
    "image 3d": (lambda: batch(image=torch.rand(3, H, W)), "image", ValueError),
    "image 5d": (lambda: batch(image=torch.rand(1, B, 3, H, W)), "image", ValueError),
    "image 1 channel": (lambda: batch(image=torch.rand(B, 1, H, W)), "image", ValueError),
    "image 4 channels": (lambda: batch(image=torch.rand(B, 4, H, W)), "image", ValueError),
    "image channels last": (lambda: batch(image=torch.rand(B, H, W, 3)), "image", ValueError),
    "image nan": (lambda: batch(image=torch.rand(B, 3, H, W).index_put_((torch.tensor([1]),), torch.tensor(float("nan")))),
                  "image", ValueError),
    "image inf": (lambda: batch(image=torch.where(torch.rand(B, 3, H, W) < 0.01, float("inf"), 0.5)), "image", ValueError),
    "image above 1": (lambda: batch(image=torch.rand(B, 3, H, W) * 255), "image", ValueError),
    "image below 0": (lambda: batch(image=torch.rand(B, 3, H, W) - 0.5), "image", ValueError),
    "image empty": (lambda: batch(image=torch.rand(0, 3, H, W), sparse_depth=None, depth=None, intrinsics=None),
                    "image", ValueError),
    "image fp16 nan": (lambda: batch(image=torch.full((B, 3, H, W), float("nan"), dtype=torch.float16)), "image",
                       ValueError),
    "sparse 3 channels": (lambda: batch(sparse_depth=torch.zeros(B, 3, H, W)), "sparse_depth", ValueError),
    "sparse 3d": (lambda: batch(sparse_depth=torch.zeros(B, H, W)), "sparse_depth", ValueError),
    "sparse wrong size": (lambda: batch(sparse_depth=torch.zeros(B, 1, H, W + 1)), "sparse_depth", ValueError),
    "sparse wrong batch": (lambda: batch(sparse_depth=torch.zeros(B + 1, 1, H, W)), "sparse_depth", ValueError),
    "sparse negative": (lambda: batch(sparse_depth=-torch.rand(B, 1, H, W)), "sparse_depth", ValueError),
    "sparse nan": (lambda: batch(sparse_depth=torch.full((B, 1, H, W), float("nan"))), "sparse_depth", ValueError),
    "sparse inf": (lambda: batch(sparse_depth=torch.full((B, 1, H, W), float("inf"))), "sparse_depth", ValueError),
    "sparse int": (lambda: batch(sparse_depth=torch.zeros(B, 1, H, W, dtype=torch.int32)), "sparse_depth", TypeError),
    "sparse list": (lambda: batch(sparse_depth=[[0.0]]), "sparse_depth", TypeError),
    "depth wrong batch": (lambda: batch(depth=torch.ones(B - 1, 1, H, W)), DEPTH, ValueError),
    "depth 2 channels": (lambda: batch(depth=torch.ones(B, 2, H, W)), DEPTH, ValueError),
    "depth negative": (lambda: batch(depth=-torch.ones(B, 1, H, W)), DEPTH, ValueError),
    "depth nan": (lambda: batch(depth=torch.full((B, 1, H, W), float("nan"))), DEPTH, ValueError),
    "depth bool": (lambda: batch(depth=torch.ones(B, 1, H, W, dtype=torch.bool)), DEPTH, TypeError),
    "intrinsics 3x4": (lambda: batch(intrinsics=torch.zeros(B, 3, 4)), "intrinsics", ValueError),
    "intrinsics unbatched": (lambda: batch(intrinsics=torch.eye(3)), "intrinsics", ValueError),
    "intrinsics wrong batch": (lambda: batch(intrinsics=torch.eye(3).repeat(B + 1, 1, 1)), "intrinsics", ValueError),
    "intrinsics nan": (lambda: batch(intrinsics=torch.full((B, 3, 3), float("nan"))), "intrinsics", ValueError),
    "intrinsics inf": (lambda: batch(intrinsics=torch.full((B, 3, 3), float("-inf"))), "intrinsics", ValueError),
    "intrinsics int": (lambda: batch(intrinsics=torch.eye(3, dtype=torch.int64).repeat(B, 1, 1)), "intrinsics",
                       TypeError),
    "intrinsics numpy": (lambda: batch(intrinsics=np.eye(3)[None].repeat(B, 0)), "intrinsics", TypeError),
}


@pytest.mark.parametrize("case", list(BAD_BATCHES))
def test_bad_batch(case: str) -> None:
    make, name, exc = BAD_BATCHES[case]
    bad = make()
    raises_naming(name, PIPE, bad, generator=0, exc=exc)
    # replay checks the batch the same way
    _, record = PIPE(batch(), generator=0)
    raises_naming(name, PIPE.replay, bad, record, exc=exc)


def test_bad_batch_does_not_leave_partial_work() -> None:
    """A batch that fails validation raises before anything is drawn or written."""
    good = batch()
    bad = dict(good, depth=-good["depth"])
    before = {k: v.clone() for k, v in bad.items()}
    with pytest.raises(ValueError):
        PIPE(bad, generator=0)
    assert all(torch.equal(bad[k], before[k]) for k in bad)


BAD_TRANSFORMS = {
    "brightness reversed": (lambda: Brightness((1.5, 0.5)), "factor"),
    "brightness negative": (lambda: Brightness((-0.5, 1.5)), "factor"),
    "brightness scalar": (lambda: Brightness(0.5), "factor"),
    "brightness nan": (lambda: Brightness((float("nan"), 1.0)), "factor"),
    "contrast reversed": (lambda: Contrast((2.0, 1.0)), "factor"),
    "contrast negative": (lambda: Contrast((-1.0, 1.0)), "factor"),
    "saturation reversed": (lambda: Saturation((1.5, 0.5)), "factor"),
    "saturation negative": (lambda: Saturation((-0.1, 1.0)), "factor"),
    "hue out of range": (lambda: Hue((-0.6, 0.1)), "shift"),
    "hue reversed": (lambda: Hue((0.1, -0.1)), "shift"),
    "gamma zero": (lambda: Gamma((0.0, 1.0)), "gamma"),
    "gamma negative": (lambda: Gamma((-1.0, 1.0)), "gamma"),
    "gamma reversed": (lambda: Gamma((1.2, 0.8)), "gamma"),
    "noise negative": (lambda: GaussianNoise((-0.1, 0.1)), "std"),
    "noise reversed": (lambda: GaussianNoise((0.1, 0.0)), "std"),
    "patch density > 1": (lambda: PatchRemoval(density=(0.1, 1.5)), "density"),
    "patch density negative": (lambda: PatchRemoval(density=(-0.1, 0.1)), "density"),
    "patch density reversed": (lambda: PatchRemoval(density=(0.005, 0.001)), "density"),
    "patch size even": (lambda: PatchRemoval(size=4), "size"),
    "patch size zero": (lambda: PatchRemoval(size=0), "size"),
    "patch size float": (lambda: PatchRemoval(size=5.0), "size"),
    "point rate > 1": (lambda: PointRemoval(rate=(0.5, 1.1)), "rate"),
    "point rate reversed": (lambda: PointRemoval(rate=(0.7, 0.6)), "rate"),
    "translate >= 1": (lambda: Translate(1.0), "fraction"),
    "translate negative": (lambda: Translate(-0.1), "fraction"),
    "translate pair": (lambda: Translate((0.1, 0.2)), "fraction"),
    "rotate out of range": (lambda: Rotate((-200.0, 0.0)), "degrees"),
    "rotate reversed": (lambda: Rotate((10.0, -10.0)), "degrees"),
    "rotate inf": (lambda: Rotate((float("-inf"), 0.0)), "degrees"),
    "resize down above 1": (lambda: ResizeDown((0.5, 1.2)), "scale"),
    "resize down zero": (lambda: ResizeDown((0.0, 1.0)), "scale"),
    "resize down reversed": (lambda: ResizeDown((0.9, 0.6)), "scale"),
    "resize up below 1": (lambda: ResizeUp((0.8, 1.2)), "scale"),
    "resize up reversed": (lambda: ResizeUp((1.4, 1.1)), "scale"),
}
P_NAME = re.compile(r"\bp\b")


@pytest.mark.parametrize("case", list(BAD_TRANSFORMS))
def test_bad_transform_parameters(case: str) -> None:
    make, name = BAD_TRANSFORMS[case]
    raises_naming(name, make)


@pytest.mark.parametrize("cls", [Brightness, Contrast, Saturation, Hue, Gamma, GaussianNoise, PatchRemoval,
                                 PointRemoval, HorizontalFlip, VerticalFlip, Translate, Rotate, ResizeDown, ResizeUp])
@pytest.mark.parametrize("p", [-0.1, 1.5, float("nan"), "0.5", None, True])
def test_bad_p(cls, p) -> None:
    raises_naming(P_NAME, cls, p=p)


def test_good_edge_parameters_accepted() -> None:
    for t in (Brightness((1.0, 1.0), p=0.0), Hue((-0.5, 0.5), p=1.0), Rotate((-180.0, 180.0)), Translate(0.0),
              ResizeDown((1.0, 1.0)), ResizeUp((1.0, 1.0)), PatchRemoval(size=1), PointRemoval((0.0, 1.0))):
        augundo.Pipeline([t])(batch(), generator=0)


def test_unknown_preset_and_code() -> None:
    raises_naming("nope", augundo.preset, "nope")
    raises_naming("kitti-mono", augundo.preset, "nope")  # lists the choices
    raises_naming("ZZZ", augundo.preset, "kitti-mono", disable=["ROT", "ZZZ"])
    raises_naming("disable", augundo.preset, "kitti-mono", disable=["ZZZ"])


def test_preset_disable_not_iterable() -> None:
    raises_naming("disable", augundo.preset, "kitti-mono", disable=5)


def test_bad_pipeline_construction() -> None:
    raises_naming("transforms", augundo.Pipeline, [HorizontalFlip(), "ROT"])
    raises_naming("image_padding", augundo.Pipeline, [HorizontalFlip()], image_padding="wrap")


def test_bad_generator() -> None:
    raises_naming("generator", PIPE, batch(), generator="seed")
    raises_naming("generator", PIPE, batch(), generator=1.5)
    raises_naming("generator", PIPE, batch(), generator=True)


def test_huge_seed_names_generator() -> None:
    raises_naming("generator", PIPE, batch(), generator=2**70)


# --------------------------------------------------------------------------- undo


@pytest.fixture(scope="module")
def record() -> augundo.Record:
    return augundo.Pipeline([Rotate((5.0, 10.0), p=1.0), HorizontalFlip(p=0.5)])(batch(), generator=0)[1]


@pytest.mark.parametrize("pred,name,exc", [
    (lambda: torch.rand(B + 1, 1, H, W), "batch", ValueError),
    (lambda: torch.rand(B - 1, 1, H // 2, W // 2), "batch", ValueError),
    (lambda: torch.rand(B, 1, H, W + 2), "size", ValueError),
    (lambda: torch.rand(B, 1, H // 2, W // 3), "size", ValueError),
    (lambda: torch.rand(B, 1, H, H), "size", ValueError),
    (lambda: torch.rand(B, 1, 0, 0), "size", ValueError),
    (lambda: torch.rand(1, H, W), "pred", ValueError),
    (lambda: torch.rand(B, 1, 1, H, W), "pred", ValueError),
    (lambda: np.zeros((B, 1, H, W), np.float32), "pred", TypeError),
    (lambda: [[0.0]], "pred", TypeError),
    (lambda: None, "pred", TypeError),
    (lambda: torch.zeros(B, 1, H, W, dtype=torch.int64), "pred", TypeError),
])
def test_bad_undo(record, pred, name, exc) -> None:
    raises_naming(name, record.undo, pred(), exc=exc)


def test_undo_size_error_names_both_sizes(record) -> None:
    e = raises_naming("size", record.undo, torch.rand(B, 1, 20, 50))
    assert "20" in str(e) and "50" in str(e) and str(H) in str(e) and str(W) in str(e)
    e = raises_naming("batch", record.undo, torch.rand(5, 1, H, W))
    assert "5" in str(e) and str(B) in str(e)


def test_bad_undo_mode(record) -> None:
    raises_naming("mode", record.undo, torch.rand(B, 1, H, W), mode="bicubic")


def test_undo_accepts_proportional_sizes(record) -> None:
    for h, w in ((H, W), (H // 2, W // 2), (H // 8, W // 8), (2 * H, 2 * W), (3, 6)):
        out, valid = record.undo(torch.rand(B, 2, h, w))
        assert out.shape == (B, 2, h, w) and valid.shape == (B, 1, h, w)


# --------------------------------------------------------------------------- replay and records


def test_replay_with_record_from_another_pipeline() -> None:
    _, rec = augundo.preset("kitti-mono")(batch(), generator=0)
    raises_naming("record", augundo.preset("void-mono").replay, batch(), rec)
    raises_naming("record", augundo.preset("kitti-mono", disable=["ROT"]).replay, batch(), rec)
    raises_naming("record", augundo.preset("kitti-mono").replay, batch(), "not a record", exc=TypeError)
    raises_naming("record", augundo.preset("kitti-mono").replay, batch(), rec.to_dict(), exc=TypeError)


def test_replay_with_wrong_batch_size_or_image_size() -> None:
    pipe = augundo.preset("kitti-mono")
    _, rec = pipe(batch(), generator=0)
    small = {"image": torch.rand(B + 1, 3, H, W)}
    raises_naming("batch", pipe.replay, small, rec)
    raises_naming("record", pipe.replay, {"image": torch.rand(B, 3, H, W + 32)}, rec)


def test_bad_record_dict() -> None:
    _, rec = augundo.preset("kitti-mono")(batch(), generator=0)
    raises_naming("record", augundo.Record.from_dict, {"version": 2})
    raises_naming("record", augundo.Record.from_dict, "json")
    d = rec.to_dict()
    d["version"] = 99
    raises_naming("record", augundo.Record.from_dict, d)


# --------------------------------------------------------------------------- wrap


def test_wrap_tuple_batches_without_keys() -> None:
    data = [(torch.rand(B, 3, H, W), torch.zeros(B, 1, H, W))]
    raises_naming("keys", list, augundo.wrap(data, PIPE))
    raises_naming("keys", list, augundo.wrap(data, PIPE, keys=("image",)))
    raises_naming("keys", list, augundo.wrap(data, PIPE, keys=("image", "sparse_depth", "intrinsics")))


def test_wrap_bad_arguments() -> None:
    raises_naming("pipe", augundo.wrap, [], "kitti-mono")
    raises_naming("batch", list, augundo.wrap([torch.rand(B, 3, H, W)], PIPE))
    # a tuple batch whose named entries are bad is reported by name
    raises_naming("sparse_depth", list, augundo.wrap([(torch.rand(B, 3, H, W), -torch.ones(B, 1, H, W))], PIPE,
                                                     keys=("image", "sparse_depth")))
    raises_naming("image", list, augundo.wrap([(torch.zeros(B, 1, H, W),)], PIPE, keys=("image",)))


@pytest.mark.parametrize("other", [
    lambda: augundo.Pipeline([PatchRemoval((0.01, 0.01), size=3, p=1.0), Rotate((10.0, 20.0), p=1.0)]),
    lambda: augundo.Pipeline([PatchRemoval((0.01, 0.01), size=5, p=1.0), Rotate((10.0, 20.0), p=1.0)],
                             image_padding="zeros"),
])
def test_replay_with_differently_configured_pipeline(other) -> None:
    pipe = augundo.Pipeline([PatchRemoval((0.01, 0.01), size=5, p=1.0), Rotate((10.0, 20.0), p=1.0)])
    b = batch()
    out, rec = pipe(b, generator=0)
    try:
        replayed = other().replay(b, rec)
    except ValueError as e:
        assert "record" in str(e)
        return
    assert torch.equal(replayed["image"], out["image"]), "replay silently differs from the recorded call"


def test_malformed_record_dict_names_the_record() -> None:
    raises_naming("record", augundo.Record.from_dict, {"version": 1})
    raises_naming("record", augundo.Record.from_dict, {"version": 1, "size": [4, 4], "matrix": 3, "ops": []})


@pytest.mark.parametrize("damage", [lambda o: o["params"]["applied"].update(data=None), lambda o: o.pop("params"),
                                    lambda o: o["params"]["applied"].update(shape=[3]),
                                    lambda o: o["params"]["applied"].update(dtype="foo")])
def test_a_malformed_op_in_a_record_dict_is_named(damage) -> None:
    """Was "record dict is malformed (TypeError: ...)", naming no op."""
    _, rec = augundo.Pipeline([augundo.HorizontalFlip(p=1.0), Rotate((10.0, 20.0), p=1.0)])(batch(), generator=0)
    d = rec.to_dict()
    damage(d["ops"][1])
    raises_naming(re.compile(r"record op 1 \('Rotate'\) is malformed"), augundo.Record.from_dict, d)


def test_a_record_built_with_numpy_settings_is_json() -> None:
    import json

    op = augundo.OpRecord("PatchRemoval", "RMI", {"applied": torch.tensor([True]), "density": torch.tensor(
        [0.1], dtype=torch.float64), "seed": torch.tensor([3])}, {"size": np.int64(5)})
    rec = augundo.Record((7, 5), torch.eye(3, dtype=torch.float64)[None], (op,))
    back = augundo.Record.from_dict(json.loads(json.dumps(rec.to_dict())))  # was: int64 is not JSON serializable
    assert back.ops[0].settings == {"size": 5} and type(back.ops[0].settings["size"]) is int


def test_record_with_a_bad_matrix_names_it() -> None:
    raises_naming("matrix", augundo.Record, (4, 4), torch.eye(3))


def test_pipeline_of_a_single_transform_names_transforms() -> None:
    raises_naming("transforms", augundo.Pipeline, augundo.HorizontalFlip())


def test_wrap_with_a_bad_device_names_device() -> None:
    raises_naming("device", augundo.wrap, [], augundo.preset("standard"), device="gpu")



def test_the_meta_device_is_refused_with_its_name() -> None:
    """Meta tensors hold no values: refused at the wrap and at the call, not in a deep .item()."""
    raises_naming("meta", augundo.wrap, [], augundo.preset("standard"), device="meta")
    raises_naming(re.compile("image is on the meta device"), PIPE, {"image": torch.empty(B, 3, H, W, device="meta")},
                  generator=0)


def test_apply_of_a_label_that_is_no_tensor_does_not_ask_for_floats() -> None:
    _, record = PIPE(batch(), generator=0)
    with pytest.raises(TypeError, match=r"^tensor must be a torch.Tensor, got list$"):
        record.apply([1, 2], "label")

# --------------------------------------------------------------------------- second pass: values shown, numpy scalars


def test_error_shows_the_offending_value_at_full_precision() -> None:
    e = raises_naming("image", PIPE, batch(image=torch.full((B, 3, H, W), 0.5).index_fill(3, torch.tensor([3]), 1.0000021)),
                      generator=0)
    assert "1.0000021" in str(e)
    e = raises_naming("image", PIPE, batch(image=torch.full((B, 3, H, W), 0.5, dtype=torch.float64).index_fill(
        3, torch.tensor([3]), -0.00012345678901)), generator=0)
    assert "-0.00012345678901" in str(e)
    e = raises_naming("sparse_depth", PIPE, batch(sparse_depth=torch.full((B, 1, H, W), -0.1)), generator=0)
    assert "-0.1" in str(e)


def test_images_a_hair_outside_the_unit_range_are_clamped() -> None:
    x = torch.rand(B, 3, H, W, generator=torch.Generator().manual_seed(0))
    x[0, 0, 0, 0], x[1, 2, 3, 4] = 1.0000007, -6e-7
    before = x.clone()
    out, _ = augundo.Pipeline([HorizontalFlip(p=1.0)])(batch(image=x), generator=0)
    assert float(out["image"].max()) <= 1.0 and float(out["image"].min()) >= 0.0
    assert torch.equal(x, before)  # clamped in a copy
    assert torch.equal(out["image"], x.clamp(0, 1).flip(-1))


@pytest.mark.parametrize("dtype,step", [(torch.float16, 2.0 ** -10), (torch.bfloat16, 2.0 ** -7)])
def test_half_images_a_step_outside_the_unit_range_are_clamped(dtype, step) -> None:
    """-1e-6 is stored as -1.013e-6 in float16 (was refused), and the smallest overshoot of 1 is one step."""
    x = torch.rand(B, 3, H, W, generator=torch.Generator().manual_seed(0)).to(dtype)
    x[0, 0, 0, 0], x[1, 2, 3, 4] = 1.0 + step, -1e-6
    out, _ = augundo.Pipeline([HorizontalFlip(p=1.0)])(batch(image=x), generator=0)
    assert out["image"].dtype == dtype and torch.equal(out["image"], x.clamp(0, 1).flip(-1))
    x[0, 0, 0, 0] = 1.0 + 2 * step
    with pytest.raises(ValueError, match=f"values up to 1 \\+ {step:g} are clamped"):
        augundo.Pipeline([HorizontalFlip(p=1.0)])(batch(image=x), generator=0)


def test_numpy_scalars_are_numbers() -> None:
    t = Rotate((np.float32(-5.0), np.float64(5.0)), p=np.float32(0.5))
    assert t.p == 0.5 and t.range == (-5.0, 5.0)
    assert PatchRemoval(size=np.int64(5)).size == 5 and type(PatchRemoval(size=np.int64(5)).size) is int
    assert Translate(np.float64(0.2), p=np.float16(1.0)).fraction == pytest.approx(0.2)
    out1, rec1 = PIPE(batch(), generator=np.int64(3))
    out2, rec2 = PIPE(batch(), generator=3)
    assert rec1 == rec2
    (_, r_np, _), = augundo.wrap([batch()], PIPE, generator=np.int32(7))
    (_, r_int, _), = augundo.wrap([batch()], PIPE, generator=7)
    assert r_np == r_int
    with pytest.raises(ValueError):
        Rotate(p=np.bool_(True))
    with pytest.raises(ValueError, match="size"):
        PatchRemoval(size=np.float64(5.0))
    pipe = augundo.Pipeline([Resize((1.2, 1.2), p=1.0)], scale_depth=np.bool_(True))  # a numpy bool is a bool
    assert pipe.scale_depth is True
    out, record = pipe(batch(), generator=0)
    assert record.to_dict()["options"]["scale_depth"] is True  # still JSON
    assert torch.equal(record.undo(torch.ones(B, 1, H, W), scale_depth=np.bool_(False))[0],
                       record.undo(torch.ones(B, 1, H, W), scale_depth=False)[0])


def test_clear_errors_for_common_slips() -> None:
    raises_naming("preset name", augundo.preset, ["kitti-mono"], exc=TypeError)
    _, record = PIPE(batch(), generator=0)
    raises_naming("scale_depth", record.undo, torch.rand(B, 1, H, W), scale_depth="no", exc=TypeError)
    raises_naming("loader", augundo.wrap, 5, PIPE, exc=TypeError)  # at the call, not at iteration
    raises_naming("loader", augundo.wrap, {"image": torch.rand(B, 3, H, W)}, PIPE, exc=TypeError)
    raises_naming("scale_depth", augundo.Pipeline, [], scale_depth="yes", exc=TypeError)


def test_each_transform_repr_rebuilds_it() -> None:
    """A transform's repr is a constructor call with its own keywords (Rotate's is ``degrees``,
    although the parameter it draws is ``angle``)."""
    for t in augundo.preset("kitti-completion").transforms + [Gamma(), GaussianNoise(), VerticalFlip()]:
        again = eval(repr(t), vars(augundo))
        assert type(again) is type(t) and repr(again) == repr(t)
    assert repr(Rotate((-20.0, 20.0))) == "Rotate(degrees=(-20.0, 20.0), p=0.5)"


# ---------------------------------------------------------------- from a review that used the API


@pytest.mark.parametrize("how", ["transposed", "zeros"])
def test_intrinsics_without_a_camera_last_row_are_refused_on_every_path(how) -> None:
    """Only finiteness was checked: a transposed K came back as garbage (fx' = 7.6e5), silently."""
    k = batch()["intrinsics"]
    bad = k.transpose(1, 2).contiguous() if how == "transposed" else torch.zeros_like(k)
    pipe = augundo.Pipeline([HorizontalFlip(p=1.0)])
    raises_naming("last row", pipe, batch(intrinsics=bad), generator=0)
    _, record = pipe(batch(), generator=0)
    raises_naming("last row", record.intrinsics, bad)
    raises_naming("last row", augundo.geometry.intrinsics_after, record.matrix, bad)
    raises_naming("NaN", record.intrinsics, torch.full_like(k, float("nan")))  # was returned as NaNs


def test_geometry_helpers_check_their_inputs() -> None:
    g = augundo.geometry
    m = g.rotation(torch.tensor([10.0, -5.0]), (H, W))
    k = batch()["intrinsics"]
    raises_naming("floating", g.intrinsics_after, m, k.long())  # was truncated to int64: [[0, 0, -23], ...]
    raises_naming("B = 2", g.intrinsics_after, m[:1], k)  # (1,3,3) was broadcast against both
    raises_naming("B = 3", g.intrinsics_after, m, torch.cat([k, k[:1]]))  # a deep RuntimeError
    raises_naming("(B,3,3)", g.intrinsics_after, m, torch.eye(4).repeat(2, 1, 1))
    for make in (g.scaling, g.rotation, g.about_centre):
        arg = torch.eye(2, dtype=torch.float64)[None] if make is g.about_centre else torch.tensor([2.0])
        raises_naming("size", make, arg, 8)  # "cannot unpack non-iterable int object"
    raises_naming("size", g.to_normalised, m, (H, 0))


@pytest.mark.parametrize("key", ["image", "sparse_depth", "intrinsics"])
def test_float8_tensors_are_refused_by_name(key) -> None:
    """float8 passed the floating-point check and failed deep in aminmax."""
    dtype = getattr(torch, "float8_e4m3fn", None)
    if dtype is None:
        pytest.skip("no float8 in this torch")
    d = batch()
    raises_naming(key, augundo.Pipeline([HorizontalFlip(p=1.0)]), {**d, key: d[key].to(dtype)}, generator=0)

"""The record as the whole truth: immutable, checked on load, undo at decoder sizes, the same
geometry on other tensors (record.apply, extra keys), apply_matrix, and scale_depth's camera model."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
from conftest import make_batch as _make_batch

import augundo
from augundo import HorizontalFlip, Resize, Rotate, Translate, geometry


# conftest's one builder with this file's batch: 48x96, depth 2-22 m, 5% sparse points, fx = fy = 80
def make_batch(b: int = 3, seed: int = 0) -> dict[str, torch.Tensor]:
    return _make_batch(b, (48, 96), refs=0, seed=seed, depth=(2.0, 22.0), sparse=0.05, focal=80.0)


GEOMETRY = [HorizontalFlip(p=0.5), Translate(0.1, p=1.0), Rotate((-20.0, 20.0), p=1.0), Resize((0.7, 1.3), p=1.0)]


# --------------------------------------------------------------------------- immutable


def test_editing_a_param_in_place_changes_nothing() -> None:
    pipe = augundo.Pipeline([Rotate((-20.0, 20.0), p=1.0)])
    batch = make_batch()
    out, record = pipe(batch, generator=0)
    matrix = record.matrix
    record.ops[0].params["angle"][0] = 5.0  # edits a copy
    assert not torch.equal(record.ops[0].params["angle"][0], torch.tensor(5.0, dtype=torch.float64))
    assert torch.equal(pipe.replay(batch, record)["image"], out["image"])
    assert torch.equal(record.matrix, matrix)
    record.matrix[0, 0, 2] = 100.0  # also a copy
    assert torch.equal(record.matrix, matrix)
    record.ops[0].settings["x"] = 1
    assert record.ops[0].settings == {}
    with pytest.raises(AttributeError):
        record.ops[0].name = "Translate"
    with pytest.raises(TypeError):
        record.options["scale_depth"] = True


def test_a_record_keeps_no_reference_to_the_params_it_was_built_from() -> None:
    params = {"applied": torch.tensor([True]), "angle": torch.tensor([10.0], dtype=torch.float64)}
    op = augundo.OpRecord("Rotate", "ROT", params)
    params["angle"][0] = 30.0
    assert float(op.params["angle"][0]) == 10.0


# --------------------------------------------------------------------------- from_dict checks


def _recorded(pipe_ops=GEOMETRY, **options) -> tuple[dict, augundo.Record]:
    """A record's dict through JSON text, and the record."""
    _, record = augundo.Pipeline(list(pipe_ops), **options)(make_batch(), generator=1)
    return json.loads(json.dumps(record.to_dict())), record


def _dict(pipe_ops=GEOMETRY) -> tuple[dict, augundo.Pipeline]:
    return _recorded(pipe_ops)[0], augundo.Pipeline(list(pipe_ops))


def test_from_dict_round_trips_and_checks_the_matrix() -> None:
    d, original = _recorded(scale_depth=True, sparse_collisions="drop")  # options other than the defaults
    record = augundo.Record.from_dict(d)
    assert record == original and record.options == original.options
    assert torch.equal(record.matrix, original.matrix)
    d["ops"][2]["params"]["angle"]["data"][0] += 1.0  # an edited angle: the matrix no longer matches
    with pytest.raises(ValueError, match="Rotate|disagrees"):
        augundo.Record.from_dict(d)


def test_from_dict_names_the_op_whose_params_are_missing() -> None:
    d, _ = _dict()
    del d["ops"][1]["params"]["ty"]
    with pytest.raises(ValueError, match=r"Translate.*\['ty'\]"):
        augundo.Record.from_dict(d)
    d, _ = _dict([augundo.PointRemoval(p=1.0)])
    del d["ops"][0]["params"]["seed"]
    with pytest.raises(ValueError, match="PointRemoval"):
        augundo.Record.from_dict(d)
    d, _ = _dict()
    d["ops"][0]["name"] = "Shear"
    with pytest.raises(ValueError, match="Shear"):
        augundo.Record.from_dict(d)
    d, _ = _dict()
    d["ops"][3]["params"]["scale"]["data"] = [1.0]
    d["ops"][3]["params"]["scale"]["shape"] = [1]
    with pytest.raises(ValueError, match="Resize.*shape"):
        augundo.Record.from_dict(d)


def test_from_dict_refuses_a_value_on_a_sample_the_op_skipped_and_bad_settings() -> None:
    d, _ = _dict([augundo.Brightness(p=1.0)])
    augundo.Record.from_dict(d)
    d["ops"][0]["params"]["applied"]["data"][0] = False  # its factor stays: a replay would silently skip it
    with pytest.raises(ValueError, match=r"Brightness.*identity 1.0 where 'applied' is false"):
        augundo.Record.from_dict(d)
    for settings in ({"size": 4}, {"size": 2.5}, {"size": True}, {}, {"size": 5, "shape": "disc"}):
        d, _ = _dict([augundo.PatchRemoval(p=1.0)])
        d["ops"][0]["settings"] = settings
        with pytest.raises(ValueError, match="PatchRemoval.*settings"):
            augundo.Record.from_dict(d)
    d, _ = _dict()
    d["ops"][2]["settings"] = {"size": 5}
    with pytest.raises(ValueError, match="Rotate.*takes no settings"):
        augundo.Record.from_dict(d)


@pytest.mark.parametrize("size", [[48.5, 96], [48, "96"], [48], [0, 96], [48, True]])
def test_from_dict_rejects_a_bad_size(size) -> None:
    d, _ = _dict()
    d["size"] = size
    with pytest.raises(ValueError, match="size"):
        augundo.Record.from_dict(d)


# --------------------------------------------------------------------------- undo at decoder sizes


def _independent_undo(pred: np.ndarray, matrix: np.ndarray, big: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Undo one (h, w) map written from the convention alone: each axis by its own ratio, cv2.remap."""
    h, w = pred.shape
    big_h, big_w = big
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    x, y = (jj + 0.5) * big_w / w, (ii + 0.5) * big_h / h  # original continuous coordinates
    xa = matrix[0, 0] * x + matrix[0, 1] * y + matrix[0, 2]
    ya = matrix[1, 0] * x + matrix[1, 1] * y + matrix[1, 2]
    map_x = (xa * w / big_w - 0.5).astype(np.float32)  # prediction pixel coordinates
    map_y = (ya * h / big_h - 0.5).astype(np.float32)
    out = cv2.remap(pred.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    valid = (xa >= 0) & (xa <= big_w) & (ya >= 0) & (ya <= big_h)
    return out, valid


@pytest.mark.parametrize("big,small", [((375, 1242), (187, 621)), ((375, 1242), (188, 621)), ((500, 741), (250, 370)),
                                       ((375, 1242), (94, 311)), ((375, 1242), (47, 155))])
def test_undo_at_rounded_decoder_sizes(big, small) -> None:
    """375x1242 at 1/2 is 187 or 188 x 621; each axis is mapped by its own exact ratio."""
    pipe = augundo.Pipeline([Rotate((-15.0, 15.0), p=1.0), Resize((0.8, 1.2), p=1.0), Translate(0.05, p=1.0)])
    _, record = pipe({"image": torch.rand(2, 3, *big)}, generator=2)
    pred = torch.rand(2, 1, *small, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    out, valid = record.undo(pred)
    assert out.shape == pred.shape and valid.shape == (2, 1, *small)
    for b in range(2):
        ref, ref_valid = _independent_undo(pred[b, 0].numpy(), record.matrix[b].numpy(), big)
        v = valid[b, 0].numpy()
        assert (v != ref_valid).mean() < 0.002  # only rounding at the very edge
        both = v & ref_valid
        assert np.abs(out[b, 0].numpy()[both] - ref[both]).max() < 1e-4


def test_undo_rejects_sizes_that_are_not_a_rounding() -> None:
    _, record = augundo.Pipeline(GEOMETRY)({"image": torch.rand(2, 3, 375, 1242)}, generator=0)
    for h, w in ((186, 621), (187, 619), (375, 1240), (100, 621), (187, 1242)):
        with pytest.raises(ValueError, match="size of pred"):
            record.undo(torch.rand(2, 1, h, w))


# --------------------------------------------------------------------------- the same geometry on other tensors


def test_record_apply_reproduces_the_pipeline_outputs() -> None:
    batch = make_batch()
    pipe = augundo.Pipeline(GEOMETRY)
    out, record = pipe(batch, generator=3)
    assert torch.equal(record.apply(batch["image"], "image"), out["image"])
    assert torch.equal(record.apply(batch["depth"], "depth"), out["depth"])
    assert torch.equal(record.apply(batch["sparse_depth"], "sparse"), out["sparse_depth"])
    assert torch.equal(record.intrinsics(batch["intrinsics"]), out["intrinsics"])
    # labels: nearest, zero fill, any dtype
    label = (torch.arange(48 * 96).view(1, 1, 48, 96) % 7).repeat(3, 1, 1, 1)
    moved = record.apply(label, "label")
    assert moved.dtype == label.dtype and bool(torch.isin(moved, torch.arange(7)).all())
    as_depth = record.apply(label.float() + 1, "depth")
    assert torch.equal((as_depth - 1).clamp(min=0).long(), moved.masked_fill(as_depth == 0, 0))
    # and at a decoder's size
    half = record.apply(batch["depth"][..., ::2, ::2].contiguous(), "depth")
    assert half.shape == (3, 1, 24, 48)
    with pytest.raises(ValueError, match="kind"):
        record.apply(batch["image"], "mask")


def test_pipeline_extra_keys_follow_the_geometry() -> None:
    batch = make_batch()
    batch["valid_map"] = batch["depth"] > 10
    batch["refs"] = torch.rand(3, 2, 3, 48, 96)  # neighbouring frames, (B,T,C,H,W)
    batch["name"] = ["a", "b", "c"]
    pipe = augundo.Pipeline([augundo.Brightness(p=1.0)] + GEOMETRY, extra={"valid_map": "label", "refs": "image"})
    out, record = pipe(batch, generator=4)
    assert out["valid_map"].dtype == torch.bool
    assert torch.equal(out["valid_map"], record.apply(batch["valid_map"], "label"))
    for t in range(2):  # geometry only: no brightness on the references
        assert torch.equal(out["refs"][:, t], record.apply(batch["refs"][:, t], "image"))
    assert out["name"] is batch["name"]
    # without the option the keys pass through unwarped, as before
    plain, _ = augundo.Pipeline(GEOMETRY)(batch, generator=4)
    assert plain["valid_map"] is batch["valid_map"]
    with pytest.raises(ValueError, match="missing_key"):
        augundo.Pipeline(GEOMETRY, extra={"missing_key": "label"})(batch, generator=0)
    with pytest.raises(ValueError, match="kind|extra"):
        augundo.Pipeline(GEOMETRY, extra={"valid_map": "mask"})
    with pytest.raises(ValueError, match="refs"):
        augundo.Pipeline(GEOMETRY, extra={"refs": "image"})({**batch, "refs": torch.rand(3, 3, 20, 20)}, generator=0)


def test_apply_matrix_is_the_pipeline_without_sampling() -> None:
    batch = make_batch()
    out, record = augundo.Pipeline(GEOMETRY)(batch, generator=5)
    again, rec2 = augundo.apply_matrix(batch, record.matrix)
    for key in ("image", "depth", "sparse_depth", "intrinsics"):
        assert torch.equal(again[key], out[key]), key
    pred = torch.rand(3, 1, 24, 48)
    assert torch.equal(rec2.undo(pred)[0], record.undo(pred)[0])
    rec3 = augundo.Record.from_dict(json.loads(json.dumps(rec2.to_dict())))
    assert torch.equal(rec3.matrix, rec2.matrix) and rec3.ops == ()


def test_apply_matrix_flips_are_exact_index_ops() -> None:
    batch = make_batch()
    m = geometry.hflip(torch.tensor([True, False, True]), 96) @ geometry.vflip(torch.tensor([True, True, False]), 48)
    out, _ = augundo.apply_matrix(batch, m)
    assert torch.equal(out["image"][0], batch["image"][0].flip(-1, -2))
    assert torch.equal(out["image"][1], batch["image"][1].flip(-2))
    assert torch.equal(out["sparse_depth"][2], batch["sparse_depth"][2].flip(-1))


def test_apply_matrix_errors() -> None:
    batch = make_batch()
    with pytest.raises(ValueError, match="matrix"):
        augundo.apply_matrix(batch, torch.eye(3).repeat(2, 1, 1))
    with pytest.raises(ValueError, match="invertible"):
        augundo.apply_matrix(batch, torch.zeros(3, 3, 3))
    with pytest.raises(ValueError, match="image_padding"):
        augundo.apply_matrix(batch, torch.eye(3).repeat(3, 1, 1), image_padding="edge")


def test_geometry_builders_follow_the_documented_convention() -> None:
    """Each builder against a matrix written out from the convention (x -> W - x, about (W/2, H/2))."""
    size = (48, 96)  # centre (48, 24)
    f64 = torch.float64
    rot = geometry.rotation(torch.tensor([90.0, 0.0]), size)
    # 90 degrees counter-clockwise as displayed (y down): (x, y) -> (c + (y - cy), cy - (x - cx))
    assert torch.allclose(rot[0], torch.tensor([[0.0, 1.0, 24.0], [-1.0, 0.0, 72.0], [0, 0, 1]], dtype=f64), atol=1e-12)
    assert torch.equal(rot[1], torch.eye(3, dtype=f64))
    zoom = geometry.scaling(torch.tensor([2.0]), size)[0]
    assert torch.equal(zoom, torch.tensor([[2.0, 0, -48.0], [0, 2.0, -24.0], [0, 0, 1]], dtype=f64))
    flips = geometry.hflip(torch.tensor([True, False]), 96) @ geometry.vflip(torch.tensor([True, True]), 48)
    assert torch.equal(flips[0], torch.tensor([[-1.0, 0, 96.0], [0, -1.0, 48.0], [0, 0, 1]], dtype=f64))
    assert torch.equal(flips[1], torch.tensor([[1.0, 0, 0], [0, -1.0, 48.0], [0, 0, 1]], dtype=f64))
    shift = geometry.translation(torch.tensor([3.0]), torch.tensor([-2.0]))[0]
    assert torch.equal(shift, torch.tensor([[1.0, 0, 3.0], [0, 1.0, -2.0], [0, 0, 1]], dtype=f64))
    k = make_batch(2)["intrinsics"]
    assert torch.equal(geometry.intrinsics_after(geometry.identity(2), k), k)


# --------------------------------------------------------------------------- scale_depth: the camera-motion model


@pytest.mark.parametrize("principal", [(47.5, 23.5), (30.0, 15.0)], ids=["centred", "off-centre"])
def test_scale_depth_back_projects_to_the_moved_camera(principal) -> None:
    """Back-project every augmented pixel with out["intrinsics"] and out["depth"]: it must be the
    original 3D point (X, Y, Z / s), the zoom modelled as camera motion (Table 7), whatever the
    flip, rotation and translation, for a centred and an off-centre principal point."""
    h, w, b = 48, 96, 4
    z0 = 12.0  # a fronto-parallel plane: nearest sampling of depth is exact, so only geometry is tested
    k = torch.tensor([[80.0, 0.0, principal[0]], [0.0, 76.0, principal[1]], [0.0, 0.0, 1.0]], dtype=torch.float64)
    batch = {"image": torch.rand(b, 3, h, w, dtype=torch.float64), "depth": torch.full((b, 1, h, w), z0, dtype=torch.float64),
             "intrinsics": k.repeat(b, 1, 1)}
    pipe = augundo.Pipeline([HorizontalFlip(p=0.5), Rotate((-15.0, 15.0), p=1.0), Translate(0.05, p=1.0),
                             Resize((0.7, 1.3), p=1.0)], scale_depth=True)
    out, record = pipe(batch, generator=6)
    s = record.zoom
    assert bool(((s - 1).abs() > 0.02).any())
    jj, ii = torch.meshgrid(torch.arange(w, dtype=torch.float64), torch.arange(h, dtype=torch.float64), indexing="xy")
    pix_cv = torch.stack([jj, ii, torch.ones_like(jj)], -1).reshape(-1, 3)  # augmented pixels, OpenCV coordinates
    for n in range(b):
        d_aug = out["depth"][n, 0].reshape(-1)
        seen = d_aug > 0
        x_aug = d_aug[:, None] * (torch.linalg.inv(out["intrinsics"][n]) @ pix_cv.T).T
        cont = pix_cv.clone()
        cont[:, :2] += 0.5
        src = (torch.linalg.inv(record.matrix[n]) @ cont.T).T  # where each augmented pixel came from
        src[:, :2] -= 0.5
        x_orig = z0 * (torch.linalg.inv(k) @ src.T).T
        expected = x_orig * torch.tensor([1.0, 1.0, 1.0 / float(s[n])], dtype=torch.float64)
        assert torch.allclose(x_aug[seen], expected[seen], atol=1e-9), f"sample {n}"
        assert torch.allclose(d_aug[seen], torch.tensor(z0 / float(s[n]), dtype=torch.float64))
    # the focal length is unchanged by a pure zoom; the old K' zoomed it
    zoom_only = augundo.Pipeline([Resize((1.25, 1.25), p=1.0)], scale_depth=True)
    out, record = zoom_only({**batch, "intrinsics": k.repeat(b, 1, 1)}, generator=0)
    assert torch.allclose(out["intrinsics"][0, :2, :2], k[:2, :2])
    assert not torch.allclose(geometry.intrinsics_after(record.matrix, k.repeat(b, 1, 1))[0, :2, :2], k[:2, :2])


def test_scale_depth_undo_brings_depth_back() -> None:
    batch = make_batch()
    batch["depth"] = 5 + torch.linspace(0, 10, 48).view(1, 1, 48, 1).expand(3, 1, 48, 96).contiguous()  # smooth
    pipe = augundo.Pipeline([Resize((1.2, 1.2), p=1.0)], scale_depth=True)
    out, record = pipe(batch, generator=0)
    assert torch.allclose(out["depth"][:, :, 24, 48], batch["depth"][0, 0, 24, 48] / 1.2, atol=0.2)
    undone, valid = record.undo(out["depth"])  # pretend the network predicted the augmented depth exactly
    ratio = (undone / batch["depth"])[valid]
    assert float((ratio - 1).abs().max()) < 0.03
    plain, _ = record.undo(out["depth"], scale_depth=False)
    assert float((plain / batch["depth"])[valid].median()) == pytest.approx(1 / 1.2, abs=0.01)


# --------------------------------------------------------------------------- review follow-ups


def test_record_options_are_checked() -> None:
    d, _ = _dict()
    for key, bad in (("scale_depth", "no"), ("sparse_collisions", "bogus"), ("image_padding", "edge")):
        e = dict(d, options={**d["options"], key: bad})
        with pytest.raises(ValueError, match=key):
            augundo.Record.from_dict(e)
    with pytest.raises(ValueError, match="unknown"):
        augundo.Record.from_dict(dict(d, options={**d["options"], "colour": True}))


def test_from_dict_names_a_param_of_the_wrong_dtype() -> None:
    for k, dtype in (("angle", "float32"), ("applied", "int64")):
        d, _ = _dict()
        d["ops"][2]["params"][k]["dtype"] = dtype
        with pytest.raises(ValueError, match=f"Rotate.*{k}"):
            augundo.Record.from_dict(d)


def test_op_record_attributes_cannot_be_deleted() -> None:
    _, record = augundo.Pipeline(GEOMETRY)(make_batch(), generator=0)
    with pytest.raises(AttributeError):
        del record.ops[0].code


def test_every_floor_and_ceil_rounding_is_accepted() -> None:
    from augundo.record import size_matches
    for big in ((228, 304), (569, 1293), (375, 1242), (480, 640), (500, 741), (97, 203)):
        for k in (2, 3, 4, 8, 16, 32, 64):
            for h in {big[0] // k, -(-big[0] // k)}:
                for w in {big[1] // k, -(-big[1] // k)}:
                    if h >= 1 and w >= 1:
                        assert size_matches(h, w, *big), (big, k, h, w)
    assert not size_matches(8, 30, 228, 304) and not size_matches(100, 300, 375, 1242)


def test_wide_integer_labels_move_exactly() -> None:
    _, record = augundo.Pipeline([HorizontalFlip(p=1.0), Rotate((10.0, 10.0), p=1.0)])(make_batch(), generator=0)
    small = (1 + torch.arange(48 * 96, dtype=torch.int32)).view(1, 1, 48, 96).repeat(3, 1, 1, 1)
    moved = record.apply(2**40 + small.long(), "label")  # 2**40 + i: all one value in float32
    moved_small = record.apply(small, "label")  # exact in float32
    assert torch.equal(moved, torch.where(moved_small != 0, 2**40 + moved_small.long(), 0))
    assert len(moved[moved != 0].unique()) > 1000


@pytest.mark.parametrize("dtype,value", [(torch.uint32, 2**24 + 1), (torch.int32, -(2**31) + 1),
                                         (torch.int64, 2**53 + 1), (torch.uint64, 2**63 + 3),
                                         (torch.uint16, 65535), (torch.bool, True)])
def test_integer_labels_keep_every_value_through_flips_and_rotations(dtype, value) -> None:
    """uint32/uint64 were cast to float32 (2**24 + 1 came out as 2**24) and int64 to float64 (2**53 + 1
    as 2**53), on flips too, which the docs call exact index ops."""
    batch = make_batch()
    ids = torch.full((3, 1, 48, 96), value, dtype=dtype)
    pipe = augundo.Pipeline([HorizontalFlip(p=1.0)], extra={"ids": "label"})
    out, _ = pipe({**batch, "ids": ids}, generator=0)
    assert out["ids"].dtype == dtype and torch.equal(out["ids"], ids)
    _, record = augundo.Pipeline([Rotate((10.0, 10.0), p=1.0)])(batch, generator=0)
    moved = record.apply(ids, "label")
    seen = record.apply(torch.ones(3, 1, 48, 96), "label") != 0  # the pixels that see the input, as a float map's
    assert moved.dtype == dtype and torch.equal(moved != 0, seen)
    assert torch.equal(moved, torch.where(seen, ids, torch.zeros_like(ids)))


# --------------------------------------------------------------------------- records from elsewhere


def test_a_matrix_that_is_not_affine_is_refused_everywhere() -> None:
    batch = make_batch()
    m = geometry.identity(3)
    m[1, 2, 0] = 0.01  # a projective last row: the warps would ignore it, K' would not
    with pytest.raises(ValueError, match=r"affine.*sample 1"):
        augundo.apply_matrix(batch, m)
    with pytest.raises(ValueError, match=r"affine.*sample 1"):
        augundo.Record((48, 96), m, ())
    d, _ = _dict([])
    d["matrix"]["data"][6] = 0.001  # sample 0, row 2, column 0
    with pytest.raises(ValueError, match="affine"):
        augundo.Record.from_dict(d)


def test_a_singular_stored_matrix_is_a_value_error() -> None:
    d, _ = _dict([])
    d["matrix"]["data"] = [0.0] * 27
    d["matrix"]["data"][8::9] = [1.0, 1.0, 1.0]  # last rows fine, linear parts zero
    with pytest.raises(ValueError, match="invertible"):
        augundo.Record.from_dict(d)


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_a_non_finite_param_is_refused(value) -> None:
    d, _ = _dict()
    d["ops"][2]["params"]["angle"]["data"][0] = value  # the matrix check alone passed NaN (nan > tol is False)
    with pytest.raises(ValueError, match="Rotate.*finite"):
        augundo.Record.from_dict(d)
    d, _ = _dict([augundo.Brightness(p=1.0)])  # no matrix to disagree with: checked as a value
    d["ops"][0]["params"]["factor"]["data"][1] = value
    with pytest.raises(ValueError, match="Brightness.*finite"):
        augundo.Record.from_dict(d)


@pytest.mark.parametrize("op, key, value", [(augundo.PatchRemoval(p=1.0), "density", -1.0),
                                            (augundo.PointRemoval(p=1.0), "rate", 1.5),
                                            (augundo.Contrast(p=1.0), "factor", -0.1),
                                            (augundo.Hue(p=1.0), "shift", 0.7),
                                            (Resize((0.8, 1.2), p=1.0), "scale", 0.0),
                                            (augundo.Rotate(p=1.0), "angle", 500.0),
                                            (augundo.ResizeDown(p=1.0), "scale", 1.5),
                                            (augundo.ResizeUp(p=1.0), "scale", 0.9)])
def test_a_param_outside_its_domain_is_refused_naming_the_op(op, key, value) -> None:
    d, _ = _dict([op])
    d["ops"][0]["params"][key]["data"][0] = value
    if key == "scale":  # keep the stored matrix out of it: only the value check can catch a zero zoom
        d["matrix"]["data"][0] = d["matrix"]["data"][4] = 0.5
    with pytest.raises(ValueError, match=f"{type(op).__name__}.*{key}"):
        augundo.Record.from_dict(d)


def test_the_constructor_checks_what_from_dict_checks() -> None:
    batch = make_batch()
    op = augundo.OpRecord("Rotate", "ROT", {"applied": torch.tensor([True] * 3)})
    with pytest.raises(ValueError, match=r"Rotate.*\['angle'\]"):  # not a KeyError in replay
        augundo.Record((48, 96), geometry.identity(3), (op,))
    op = augundo.OpRecord("Rotate", "ROT", {"applied": torch.tensor([True] * 3),
                                            "angle": torch.tensor([10.0, 20.0, 0.0], dtype=torch.float64)})
    with pytest.raises(ValueError, match="disagrees"):  # replay would rotate, undo would not
        augundo.Record((48, 96), geometry.identity(3), (op,))
    good = augundo.Record((48, 96), geometry.rotation(torch.tensor([10.0, 20.0, 0.0]), (48, 96)), (op,))
    assert torch.equal(augundo.Pipeline([Rotate(p=1.0)]).replay(batch, good)["image"],
                       augundo.apply_matrix(batch, good.matrix)[0]["image"])


@pytest.mark.parametrize("matrix", [geometry.hflip(torch.tensor([True, True, False]), 96),
                                    geometry.rotation(torch.tensor([10.0, 0.0, -20.0]), (48, 96))])
def test_an_apply_matrix_record_does_not_replay_as_the_identity(matrix) -> None:
    batch = make_batch()
    out, record = augundo.apply_matrix(batch, matrix)
    again = augundo.Pipeline([]).replay(batch, record)  # the record's matrix, not the empty ops' identity
    assert not torch.equal(again["image"], batch["image"])
    for k in ("image", "sparse_depth", "intrinsics"):
        assert torch.equal(again[k], out[k]), k
    _, plain = augundo.apply_matrix(batch, geometry.identity(3))
    assert torch.equal(augundo.Pipeline([]).replay(batch, plain)["image"], batch["image"])


@pytest.mark.parametrize("call", [lambda: geometry.rotation(torch.tensor(30.0), (4, 8)),
                                  lambda: geometry.scaling(2.0, (4, 8)),
                                  lambda: geometry.hflip(True, 8),
                                  lambda: geometry.translation(1.0, 2.0),
                                  lambda: geometry.translation(torch.zeros(2), torch.zeros(3)),
                                  lambda: geometry.about_centre(torch.eye(2) * 2, (4, 8)),
                                  lambda: geometry.rotation(torch.zeros(2, 1), (4, 8))])
def test_geometry_builders_want_one_value_per_sample(call) -> None:
    with pytest.raises(ValueError, match=r"\(B,"):  # a 0-d angle gave a (2,3,3) stack before
        call()


def test_record_apply_checks_a_sparse_map_like_the_pipeline() -> None:
    _, record = augundo.Pipeline([Rotate(p=1.0)])(make_batch(), generator=0)
    sp = make_batch()["sparse_depth"].clone()
    sp[0, 0, 3, 3] = -2.0
    with pytest.raises(ValueError, match="sparse map must be >= 0"):
        record.apply(sp, "sparse")
    with pytest.raises(ValueError, match="depth map must be >= 0"):  # the same rule for every kind
        record.apply(sp, "depth")
    image = make_batch()["image"].clone()
    image[1, 0, 2, 2] = float("nan")
    with pytest.raises(ValueError, match="image"):
        record.apply(image, "image")
    assert record.apply(sp, "label").shape == sp.shape  # labels hold anything


# --------------------------------------------------------------------------- pickling, whole truth


def test_a_record_pickles_deep_copies_and_saves() -> None:
    """A DataLoader worker's records cross processes by pickle; torch.save and deepcopy use it too."""
    import copy
    import io
    import pickle

    pipe = augundo.preset("kitti-completion")
    batch = make_batch()
    _, record = pipe(batch, generator=3)
    buf = io.BytesIO()
    torch.save(record, buf)
    buf.seek(0)
    copies = [pickle.loads(pickle.dumps(record)), copy.deepcopy(record), torch.load(buf, weights_only=False)]
    pred = torch.rand(3, 1, 48, 96)
    for c in copies:
        assert c == record and c.ops == record.ops and dict(c.options) == dict(record.options)
        assert all(torch.equal(a, b) for a, b in zip(c.undo(pred), record.undo(pred)))
        assert torch.equal(pipe.replay(batch, c)["image"], pipe.replay(batch, record)["image"])
    assert copy.deepcopy(record.ops[0]) == record.ops[0]


def test_from_dict_refuses_a_wrong_code_and_params_the_op_does_not_draw() -> None:
    d, _ = _dict()
    d["ops"][1]["code"] = "ZZZ"
    with pytest.raises(ValueError, match=r"op 1 \(Translate\) has the code 'ZZZ'"):
        augundo.Record.from_dict(d)
    d, _ = _dict()
    d["ops"][2]["params"]["bogus"] = d["ops"][2]["params"]["angle"]
    with pytest.raises(ValueError, match=r"op 2 \(Rotate\) has the params \['bogus'\]"):
        augundo.Record.from_dict(d)
    for scale, code in (((0.8, 1.2), "RZD+RZU"), ((0.8, 0.9), "RZD"), ((1.1, 1.2), "RZU")):  # a resize's code is its range's
        d, _ = _dict([Resize(scale, p=1.0)])
        assert augundo.Record.from_dict(d).ops[0].code == code


def test_the_constructor_refuses_ops_that_are_not_op_records_and_takes_numpy_flags() -> None:
    with pytest.raises(TypeError, match="op 0 must be an OpRecord, got dict"):
        augundo.Record((4, 4), torch.eye(3, dtype=torch.float64)[None], ops=[{"name": "HorizontalFlip"}])
    record = augundo.Record((4, 4), torch.eye(3, dtype=torch.float64)[None], options={"scale_depth": np.True_})
    assert record.options["scale_depth"] is True


def test_an_extra_sparse_key_with_several_channels_is_refused_by_name_before_any_work() -> None:
    pipe = augundo.Pipeline([augundo.Brightness(p=1.0)], extra={"s2": "sparse"})
    with pytest.raises(ValueError, match=r"s2: a sparse map must be \(B,1,H,W\)"):
        pipe({"image": torch.rand(1, 3, 8, 8), "s2": torch.zeros(1, 2, 8, 8)})


@pytest.mark.parametrize("make, message", [
    (lambda: augundo.ResizeDown((0.8, 1.2)), r"scale must lie within \(0, 1\], got \(0.8, 1.2\)"),
    (lambda: augundo.Resize((0.0, 1.2)), r"scale must lie within \(0, inf\), got \(0.0, 1.2\)"),
    (lambda: augundo.ResizeUp((0.9, 1.2)), r"scale must lie within \[1, inf\), got \(0.9, 1.2\)"),
    (lambda: augundo.Rotate((-200.0, 3.0)), r"degrees must lie within \[-180, 180\]"),
])
def test_a_range_outside_the_domain_names_the_domain(make, message) -> None:
    with pytest.raises(ValueError, match=message):
        make()


# ---------------------------------------------------------------- from a review that used the API


class ReviewRotate(augundo.Rotate):
    """A transform of the user's own (a subclass of one of augundo's)."""


def test_records_of_a_transform_of_ones_own_copy_pickle_and_serialise() -> None:
    """They raised "record op 0 ('MyRotate') is not an augundo transform" in deepcopy, pickle,
    torch.save and from_dict, so they could not come back from a DataLoader worker."""
    import copy
    import io
    import pickle

    pipe = augundo.Pipeline([ReviewRotate(p=1.0), HorizontalFlip(p=0.5)])
    batch = make_batch()
    out, record = pipe(batch, generator=3)
    assert copy.deepcopy(record) == record and pickle.loads(pickle.dumps(record)) == record
    buf = io.BytesIO()
    torch.save(record, buf)
    buf.seek(0)
    assert torch.load(buf, weights_only=False) == record
    back = augundo.Record.from_dict(json.loads(json.dumps(record.to_dict())))
    assert back == record and torch.equal(pipe.replay(batch, back)["image"], out["image"])
    with pytest.raises(TypeError, match="cannot be named Rotate"):  # records name their transforms by class name
        type("Rotate", (augundo.Rotate,), {"__module__": "users_module"})
    d = record.to_dict()
    d["ops"][0]["name"] = "NobodysRotate"
    with pytest.raises(ValueError, match="'NobodysRotate'.*must be defined before its records are read"):
        augundo.Record.from_dict(d)


def test_intrinsics_of_another_scale_map_by_its_ratio() -> None:
    """record.intrinsics took any K as the record's size: a 32x112 map's K came back with cx 167.25
    where the flipped K of that map has 111 - 1 - 55.75 = 55.25."""
    _, record = augundo.Pipeline([HorizontalFlip(p=1.0)])({"image": torch.rand(2, 3, 64, 224)}, generator=0)
    half = torch.tensor([[[360.0, 0, 55.75], [0, 360.0, 15.75], [0, 0, 1]]]).repeat(2, 1, 1)
    assert float(record.intrinsics(half, size=(32, 112))[0, 0, 2]) == 112 - 1 - 55.75
    _, record = augundo.Pipeline([Rotate(p=1.0), Resize(p=1.0), Translate(p=1.0)])(
        {"image": torch.rand(2, 3, 64, 224)}, generator=5)
    full = torch.tensor([[[180.0, 0, 111.5], [0, 170.0, 31.5], [0, 0, 1]]], dtype=torch.float64).repeat(2, 1, 1)
    s = torch.diag(torch.tensor([0.5, 0.5, 1.0], dtype=torch.float64))  # continuous pixels, full -> half
    shift = torch.eye(3, dtype=torch.float64)
    shift[:2, 2] = 0.5  # OpenCV pixels (centres at integers) -> continuous
    to_half = torch.linalg.inv(shift) @ s @ shift  # a K of the full map -> the same camera's K at 32x112
    got = record.intrinsics(to_half @ full, size=(32, 112))
    assert torch.allclose(got, to_half @ record.intrinsics(full), atol=1e-10)  # scaling commutes with the view
    with pytest.raises(ValueError, match="does not cover the augmented view"):
        record.intrinsics(full, size=(32, 100))


def test_a_pipelines_repr_shows_the_options_that_change_its_output() -> None:
    """scale_depth, extra and sparse_collisions were left out: two pipelines of other outputs printed alike."""
    from augundo import Pipeline  # noqa: F401 - eval below names it

    pipe = augundo.Pipeline([Resize()], scale_depth=True, sparse_collisions="drop", extra={"v": "label"})
    assert repr(pipe) != repr(augundo.Pipeline([Resize()]))
    again = eval(repr(pipe), {**vars(augundo)})
    assert (again.options, again.extra, again.codes) == (pipe.options, pipe.extra, pipe.codes)
    assert repr(augundo.Pipeline([])) == "Pipeline([], image_padding='border')"


def test_a_record_is_unhashable_by_its_own_name() -> None:
    _, record = augundo.Pipeline([HorizontalFlip(p=1.0)])(make_batch(), generator=0)
    with pytest.raises(TypeError, match="unhashable type: 'Record'"):  # was 'OpRecord', from inside
        hash(record)

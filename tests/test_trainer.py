"""The SC-Depth trainer: the four modes, run files, exact resume, bad input, DDP, evaluation."""
from __future__ import annotations

import csv
import json
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import make_batch

import augundo
from integrations.sc_depth import evaluate as ev
from integrations.sc_depth.cli import main as train_main
from integrations.sc_depth.modes import Snippet, make_views, sc_depth_standard_matrix
from integrations.sc_depth.options import TrainOptions, parse_train
from integrations.sc_depth.trainer import Trainer, train

ROOT = Path(__file__).resolve().parents[1]
SIZE = (64, 96)


@pytest.fixture
def world(tiny_world: Path) -> Path:
    return tiny_world  # tests/conftest.py: 3 sequences of 12 frames at 64x224, trained here at 64x96


def opts(world: Path, out: Path, **kw) -> TrainOptions:
    base = dict(data=str(world), out=str(out), size=SIZE, batch_size=2, steps=4, checkpoint_every=2,
                val_every=0, min_valid=100, progress=False, max_frames=8)
    base.update(kw)
    return TrainOptions(**base)


def read_log(run: Path) -> list[dict]:
    with (run / "log.csv").open() as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------- modes


def _snippet(b: int = 2) -> Snippet:
    return Snippet.from_batch(make_batch(b, SIZE), torch.device("cpu"))


def test_none_mode_is_identity():
    s = _snippet()
    v = make_views("none", s, None, torch.Generator().manual_seed(0))
    assert v.depth_in is s and v.pose_in is s and v.loss is s and v.record is None


def test_augundo_mode_augments_depth_inputs_only_and_undoes():
    s = _snippet()
    pipe = augundo.Pipeline([augundo.HorizontalFlip(p=1.0)])
    v = make_views("augundo", s, pipe, torch.Generator().manual_seed(0), augment_refs=True)
    assert torch.equal(v.depth_in.tgt, s.tgt.flip(-1))
    assert all(torch.equal(a, r.flip(-1)) for a, r in zip(v.depth_in.refs, s.refs))
    assert v.pose_in is s and v.loss is s  # pose net and loss see the original frames and K
    depths = [[f[:, :1] * 10 + 1] for f in (v.depth_in.tgt, *v.depth_in.refs)]
    undone, valid = v.undo(depths)
    assert torch.equal(undone[0][0], s.tgt[:, :1] * 10 + 1)  # a flip undoes exactly
    assert all(bool(m.all()) for m in valid)


def test_augundo_mode_draws_each_frame_independently():
    s = _snippet(4)
    v = make_views("augundo", s, augundo.preset("kitti-mono"), torch.Generator().manual_seed(3), augment_refs=True)
    m = v.record.matrix.view(3, 4, 3, 3)  # [tgt, ref0, ref1] x batch
    assert not torch.allclose(m[0], m[1]) and not torch.allclose(m[0], m[2])


def test_naive_mode_shares_geometry_over_the_snippet_and_keeps_colour_out_of_the_loss():
    s = _snippet()
    pipe = augundo.Pipeline([augundo.Rotate((10, 10), p=1.0), augundo.Brightness((0.5, 0.5), p=1.0)])
    v = make_views("naive", s, pipe, torch.Generator().manual_seed(0))
    geo = augundo.Pipeline([augundo.Rotate((10, 10), p=1.0)])
    out, record = geo({"image": s.tgt, "intrinsics": s.K}, generator=torch.Generator().manual_seed(0))
    assert v.depth_in is v.pose_in and v.record is None  # nothing is undone
    assert torch.equal(v.loss.tgt, out["image"])  # the loss sees the geometric ops only
    assert torch.equal(v.loss.refs[0], geo.replay({"image": s.refs[0]}, record)["image"])  # same draw
    assert torch.allclose(v.loss.K, out["intrinsics"])  # the augmented (rotated) K, no flip here
    assert not torch.allclose(v.loss.K, s.K)
    dimmed = geo.replay({"image": s.tgt * 0.5}, record)["image"]  # brightness 0.5 on the network's inputs
    torch.testing.assert_close(v.depth_in.tgt, dimmed)


def test_naive_contrast_uses_one_mean_per_snippet():
    s = _snippet()
    s = Snippet(s.tgt * 0.5, [s.tgt * 0.5 + 0.3, s.refs[1]], s.K)  # frames with different means
    v = make_views("naive", s, augundo.Pipeline([augundo.Contrast((0.5, 0.5), p=1.0)]),
                   torch.Generator().manual_seed(0))
    # x' = c x + (1 - c) m: with one m for the snippet, differences between frames scale by c exactly
    torch.testing.assert_close(v.depth_in.refs[0] - v.depth_in.tgt, 0.5 * (s.refs[0] - s.tgt))
    assert torch.equal(v.loss.tgt, s.tgt) and torch.equal(v.loss.refs[0], s.refs[0])


def test_standard_mode_matrix_is_flip_scale_crop_and_k_keeps_fx_positive():
    m = sc_depth_standard_matrix(64, SIZE, torch.Generator().manual_seed(0))
    sx, sy = m[:, 0, 0].abs(), m[:, 1, 1]
    assert bool(((sx >= 1) & (sx <= 1.15) & (sy >= 1) & (sy <= 1.15)).all())
    assert 10 < int((m[:, 0, 0] < 0).sum()) < 54  # about half flipped
    # the crop stays inside the scaled frame: corners of the output map inside the source
    inv = torch.linalg.inv(m)
    corners = torch.tensor([[0.0, 0, 1], [SIZE[1], SIZE[0], 1]], dtype=torch.float64).T
    src = inv @ corners  # (B,3,2): x and y of the two corners in the source frame
    assert bool((src[:, 0] >= -1e-9).all() and (src[:, 0] <= SIZE[1] + 1e-9).all())
    assert bool((src[:, 1] >= -1e-9).all() and (src[:, 1] <= SIZE[0] + 1e-9).all())
    v = make_views("standard", _snippet(8), None, torch.Generator().manual_seed(1))
    assert bool((v.loss.K[:, 0, 0] > 0).all())  # mirrored world: fx stays positive under flips


# ---------------------------------------------------------------- training runs


@pytest.mark.parametrize("mode", ["none", "standard", "naive", "augundo"])
def test_every_mode_trains_and_writes_its_run(world, tmp_path, mode):
    run = tmp_path / mode
    train(opts(world, run, aug=mode, steps=2, val_every=2))
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["aug"] == mode and cfg["steps"] == 2 and cfg["size"] == list(SIZE)
    rows = read_log(run)
    assert [int(r["step"]) for r in rows] == [1, 2]
    assert all(np.isfinite(float(r["loss"])) and float(r["photo"]) > 0 for r in rows)
    ckpt = torch.load(run / "last.pt", weights_only=False)
    assert ckpt["step"] == 2 and {"depth_net", "pose_net", "optimizer", "aug_rng"} <= set(ckpt)
    assert (run / "best.pt").exists()  # validation on val (with ground truth) ran at step 2
    fractions = [float(r["valid_frac"]) for r in rows]
    if mode == "augundo":  # kitti-mono rotates and translates: some original pixels go unseen
        assert all(0 < f <= 1 for f in fractions) and min(fractions) < 1
    else:
        assert fractions == [1.0, 1.0]


@pytest.mark.parametrize("augment_refs", [True, False])
def test_undo_costs_the_photometric_term_no_more_than_its_own_invalid_pixels(world, tmp_path, augment_refs):
    """Same batch, same initial weights: augundo's photo_frac >= valid_frac x none's photo_frac - 0.03.

    The photometric residual needs only the target depth, the pose and the original reference, so
    an invalid *reference* depth must not remove target pixels from the photometric mean. Only with
    the references augmented can a reference depth be invalid, so that case is the one that catches
    the earlier joint mask (it fails it on all three batches); the default (refs as they are) is
    checked too.
    """
    kw = dict(steps=1, batch_size=4, preset="kitti-mono")
    none = Trainer(opts(world, tmp_path / "none", aug="none", **kw))
    aug = Trainer(opts(world, tmp_path / "aug", aug="augundo", augment_refs=augment_refs, **kw))
    batches = none.batches()
    for _ in range(3):
        batch = next(batches)
        s_none, s_aug = none.train_step(batch), aug.train_step(batch)
        assert s_none["valid_frac"] == 1.0 and 0 < s_aug["valid_frac"] < 1
        assert s_aug["photo_frac"] >= s_aug["valid_frac"] * s_none["photo_frac"] - 0.03, (s_aug, s_none)
        for net in ("depth_net", "pose_net"):  # next batch: the same weights again
            getattr(aug, net).load_state_dict(getattr(none, net).state_dict())


def test_log_has_the_diagnostics_of_the_degenerate_phase(world, tmp_path):
    run = tmp_path / "diag"
    train(opts(world, run, aug="none", steps=2))
    for r in read_log(run):
        assert 0 < float(r["photo_frac"]) <= 1 and 0 < float(r["auto_frac"]) <= 1
        assert float(r["t_norm"]) > 0 and np.isfinite(float(r["t_fwd"])) and np.isfinite(float(r["t_blind"]))
        assert 0.09 < float(r["depth_min"]) <= float(r["depth_med"]) <= float(r["depth_max"]) <= 100.01


def test_augundo_without_ref_augmentation_augments_only_the_target():
    s = _snippet()
    pipe = augundo.Pipeline([augundo.HorizontalFlip(p=1.0)])
    v = make_views("augundo", s, pipe, torch.Generator().manual_seed(0), augment_refs=False)
    assert torch.equal(v.depth_in.tgt, s.tgt.flip(-1))
    assert all(a is r for a, r in zip(v.depth_in.refs, s.refs))  # references go in as they are
    assert v.pose_in is s and v.loss is s and v.augmented_frames == 1  # the pose net and the loss: the originals
    depths = [[f[:, :1] + 1] for f in (v.depth_in.tgt, *v.depth_in.refs)]
    undone, valid = v.undo(depths)
    assert torch.equal(undone[0][0], s.tgt[:, :1] + 1) and bool(valid[0].all())
    assert valid[1:] == [None, None] and undone[1][0] is depths[1][0]


def test_training_changes_the_weights(world, tmp_path):
    t = Trainer(opts(world, tmp_path / "w"))
    nets = {"depth": t.depth_net, "pose": t.pose_net}
    before = {n: {k: p.detach().clone() for k, p in net.named_parameters()} for n, net in nets.items()}
    t.train_step(next(t.batches()))
    for n, net in nets.items():  # parameters only: BatchNorm statistics move in any forward pass
        params = dict(net.named_parameters())
        changed = [k for k, p in params.items() if not torch.equal(p, before[n][k])]
        assert len(changed) > 0.5 * len(params), (n, len(changed), len(params))


def test_resume_equals_an_uninterrupted_run(world, tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    train(opts(world, full, aug="augundo", steps=4))
    train(opts(world, part, aug="augundo", steps=2))
    train(opts(world, part, aug="augundo", steps=4, resume=True))
    a, b = read_log(full), read_log(part)
    assert [r["step"] for r in b] == ["1", "2", "3", "4"]  # each step once across the resume
    assert [r["loss"] for r in a] == [r["loss"] for r in b]
    ca, cb = (torch.load(r / "last.pt", weights_only=False) for r in (full, part))
    for net in ("depth_net", "pose_net"):
        assert all(torch.equal(ca[net][k], cb[net][k]) for k in ca[net])
    sa, sb = ca["optimizer"]["state"], cb["optimizer"]["state"]
    assert sa.keys() == sb.keys() and all(torch.equal(sa[i]["exp_avg"], sb[i]["exp_avg"]) for i in sa)
    assert torch.equal(ca["aug_rng"], cb["aug_rng"])


def test_resume_drops_log_rows_past_the_checkpoint(world, tmp_path):
    run = tmp_path / "r"
    train(opts(world, run, steps=2))
    with (run / "log.csv").open("a") as f:  # a crash after step 3 was logged but before it was saved
        f.write("3,1,1,1,1,1,0,0.0001\n")
    train(opts(world, run, steps=3, resume=True))
    assert [r["step"] for r in read_log(run)] == ["1", "2", "3"]


def test_checkpoint_is_written_atomically(world, tmp_path, monkeypatch):
    run = tmp_path / "atomic"
    train(opts(world, run, steps=2))
    good = (run / "last.pt").read_bytes()
    t = Trainer(opts(world, run, steps=2, resume=True))

    def boom(obj, f, *a, **k):
        f.write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(OSError):
        t.save("last.pt")
    assert (run / "last.pt").read_bytes() == good  # the old checkpoint survives whole
    assert not list(run.glob("*.tmp"))  # and no temp file is left behind


@pytest.mark.parametrize("setting, syncs", [(None, 2), ("1", 2), ("0", 0)])  # the file, then its folder
def test_atomic_write_fsyncs_unless_told_not_to(tmp_path, monkeypatch, setting, syncs):
    import integrations.sc_depth.runfiles as rf

    calls = []
    monkeypatch.setattr(rf.os, "fsync", lambda fd: calls.append(fd))
    if setting is None:
        monkeypatch.delenv("AUGUNDO_FSYNC", raising=False)
    else:
        monkeypatch.setenv("AUGUNDO_FSYNC", setting)
    rf.atomic_write(tmp_path / "f.bin", lambda f: f.write(b"data"))
    assert (tmp_path / "f.bin").read_bytes() == b"data" and len(calls) == syncs


def test_non_finite_loss_skips_then_stops(world, tmp_path, monkeypatch):
    t = Trainer(opts(world, tmp_path / "nan", max_bad_steps=3))
    real = t.compute_losses

    def poisoned(*a, **k):
        loss, terms = real(*a, **k)
        return loss * float("nan"), terms

    monkeypatch.setattr(t, "compute_losses", poisoned)
    batch = next(t.batches())
    before = {k: v.clone() for k, v in t.depth_net.state_dict().items()}
    with pytest.warns(RuntimeWarning, match="non-finite"):
        assert t.train_step(batch)["skipped"] == 1
    assert all(torch.equal(v, before[k]) for k, v in t.depth_net.state_dict().items())
    with pytest.warns(RuntimeWarning), pytest.raises(FloatingPointError, match="in a row"):
        for _ in range(3):
            t.train_step(batch)


def test_a_resume_goes_on_counting_non_finite_losses_in_a_row(world, tmp_path, monkeypatch):
    """--max-bad-steps 2: a non-finite step 2, a checkpoint, a resume whose step 3 is non-finite too stops
    (the count of losses in a row was not saved, so a resume started it again at zero)."""
    run = tmp_path / "nan_resume"
    real = Trainer.compute_losses

    def poisoned(self, *a, **k):
        loss, terms = real(self, *a, **k)
        return (loss * float("nan") if self.step + 1 >= 2 else loss), terms

    monkeypatch.setattr(Trainer, "compute_losses", poisoned)
    with pytest.warns(RuntimeWarning, match="non-finite"):
        train(opts(world, run, steps=2, checkpoint_every=1, max_bad_steps=2))
    assert torch.load(run / "last.pt", weights_only=False)["skips"] == {"in_a_row": 1}
    with pytest.warns(RuntimeWarning), pytest.raises(FloatingPointError, match="2 non-finite losses in a row"):
        train(opts(world, run, steps=4, checkpoint_every=1, max_bad_steps=2, resume=True))


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize("argv, needle", [
    (["--size", "60x96"], "multiples of 32"),
    (["--preset", "nope"], "unknown preset"),
    (["--disable", "XYZ"], "unknown augmentation code"),
    (["--max-frames", "2"], "max-frames"),
    (["--bogus"], "unrecognized"),
])
def test_bad_options_exit_with_a_message(world, tmp_path, capsys, argv, needle):
    with pytest.raises(SystemExit) as e:
        parse_train(["--data", str(world), "--out", str(tmp_path / "x")] + argv)
    assert e.value.code == 2 and needle in capsys.readouterr().err


def test_bad_data_gets_a_clear_error(tmp_path, capsys):
    assert train_main(["--data", str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 1
    assert "no such folder" in capsys.readouterr().err
    bad = tmp_path / "bad"
    (bad / "s0").mkdir(parents=True)
    (bad / "train.txt").write_text("s0\n")
    for i in range(4):
        (bad / "s0" / f"{i:06d}.jpg").write_bytes(b"not a jpeg")
    assert train_main(["--data", str(bad), "--out", str(tmp_path / "r2"), "--size", "64x96"]) == 1
    assert "cam.txt" in capsys.readouterr().err


@pytest.mark.parametrize("case, needle", [
    ("unreadable", "cannot read image"),
    ("short", "at least 3"),
])
def test_bad_scene_gets_an_error_naming_the_file(world, tmp_path, capsys, case, needle):
    bad = tmp_path / "bad"
    scene = bad / "s0"
    scene.mkdir(parents=True)
    (bad / "train.txt").write_text("s0\n")
    (scene / "cam.txt").write_text((world / "seq_00" / "cam.txt").read_text())
    frames = sorted((world / "seq_00").glob("*.jpg"))[: 2 if case == "short" else 6]
    for f in frames:
        (scene / f.name).write_bytes(f.read_bytes())
    if case == "unreadable":
        (scene / frames[3].name).write_bytes(b"\xff\xd8 truncated")
    assert train_main(["--data", str(bad), "--out", str(tmp_path / "r"), "--size", "64x96", "--steps", "6",
                       "--batch-size", "1", "--val-every", "0", "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert needle in err and "s0" in err


@pytest.mark.parametrize("change", [dict(batch_size=1), dict(aug="augundo"), dict(seed=1), dict(augment_refs=True)])
def test_resume_refuses_changed_options(world, tmp_path, change):
    run = tmp_path / "r"
    train(opts(world, run, steps=1, aug="standard"))
    config = (run / "config.json").read_text()
    with pytest.raises(ValueError, match=rf"differ from the run's \(.*\): {next(iter(change))}$"):
        train(opts(world, run, steps=2, resume=True, **{"aug": "standard", **change}))
    assert (run / "config.json").read_text() == config  # a resumed run keeps its config


def test_existing_run_needs_resume(world, tmp_path):
    run = tmp_path / "done"
    train(opts(world, run, steps=1))
    with pytest.raises(FileExistsError, match="--resume"):
        train(opts(world, run, steps=2))


# ---------------------------------------------------------------- evaluation


def test_eval_writes_metrics_trajectories_and_pictures(world, tmp_path, capsys):
    run = tmp_path / "run"
    train(opts(world, run, steps=1))
    out = tmp_path / "eval"
    from integrations.sc_depth.__main__ import main as cli

    assert cli(["eval", "--data", str(world), "--checkpoint", str(run), "--out", str(out),
                "--vo-lengths", "2,4,6"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert {"abs_rel", "a1", "rmse"} <= set(m["depth"]) and 0 < m["depth"]["abs_rel"] < 10
    (seq,) = m["odometry"]
    assert {"t_rel", "r_rel", "ate", "rpe_t", "rpe_r"} <= set(m["odometry"][seq])
    poses = np.loadtxt(out / f"{seq}.txt")
    assert poses.shape == (12, 12) and np.allclose(poses[0], np.eye(4)[:3].ravel())
    assert (out / f"depth_{seq}.png").stat().st_size > 1000 and (out / f"trajectory_{seq}.png").stat().st_size > 1000


def test_eval_tta_changes_the_depth_not_the_poses(world, tmp_path):
    """--tta 2 --tta-aug flip averages each frame with its undone mirror image: the depth metrics
    move, the trajectory (pose net, not augmented) stays, and metrics.json says what was done."""
    run = tmp_path / "run"
    train(opts(world, run, steps=1))
    from integrations.sc_depth.__main__ import main as cli

    base = ["eval", "--data", str(world), "--checkpoint", str(run), "--vo-lengths", "2,4,6"]
    assert cli(base + ["--out", str(tmp_path / "plain")]) == 0
    assert cli(base + ["--out", str(tmp_path / "tta"), "--tta", "2", "--tta-aug", "flip"]) == 0
    plain = json.loads((tmp_path / "plain" / "metrics.json").read_text())
    tta = json.loads((tmp_path / "tta" / "metrics.json").read_text())
    assert plain["tta"] is None and tta["tta"] == {"n": 2, "aug": "flip"}
    assert tta["depth"]["abs_rel"] != plain["depth"]["abs_rel"]
    (seq,) = plain["odometry"]
    assert np.array_equal(np.loadtxt(tmp_path / "plain" / f"{seq}.txt"), np.loadtxt(tmp_path / "tta" / f"{seq}.txt"))


def test_tta_flip_of_a_mirror_symmetric_model_is_the_model():
    """The classic flip TTA through augundo.tta: for a network that commutes with the mirror, the
    merged depth is the plain one."""
    from integrations.sc_depth.tta import predict_depth

    class Mirror(torch.nn.Module):
        def forward(self, x):
            d = 0.5 + x.mean(1, keepdim=True)
            return [(d + d.flip(-1)) / 2]

    images = torch.rand(2, 3, 32, 64, generator=torch.Generator().manual_seed(0))
    plain = predict_depth(Mirror(), images)
    merged = predict_depth(Mirror(), images, n=2, aug="flip")
    assert torch.allclose(plain, merged, atol=1e-6)


def test_flip_tta_merges_depth_of_the_unflipped_copies():
    """A network that does not commute with the mirror (a column ramp in its disparity): flip TTA with
    n = 2 is the mean of the plain depth and the mirrored copy's depth flipped back, merged as depth
    (the mean of the disparities, inverted, is another number)."""
    from integrations.sc_depth.tta import predict_depth

    class Ramp(torch.nn.Module):
        def forward(self, x):
            ramp = torch.linspace(0.0, 1.0, x.shape[-1])
            return [0.5 + x.mean(1, keepdim=True) + ramp]

    images = torch.rand(2, 3, 32, 64, generator=torch.Generator().manual_seed(0))
    net = Ramp()
    plain = 1.0 / net(images)[0][:, 0]
    mirrored = (1.0 / net(images.flip(-1))[0][:, 0]).flip(-1)
    merged = predict_depth(net, images, n=2, aug="flip")
    assert torch.allclose(merged, (plain + mirrored) / 2, rtol=1e-6, atol=0)
    disparity_merge = 2.0 / (1.0 / plain + 1.0 / mirrored)
    assert (merged - disparity_merge).abs().max() > 1e-2


def test_eval_chains_poses_in_the_pose_nets_convention(monkeypatch):
    """pose_net(I_t, I_t+1) maps points of t into t+1; frame t+1's camera-to-world is P_t @ inv(T).

    The fake pose net reads its arguments' order (frames get brighter with t: a - b < 0 for
    (I_t, I_t+1)) and turns as it moves, so a swapped order or a chain in the other order
    (inv(T) @ P_t) gives other poses."""
    from integrations.sc_depth.model.geometry import pose_vec2mat

    class Depth(torch.nn.Module):
        def forward(self, x):
            return [torch.ones(x.shape[0], 1, *x.shape[-2:])]

    class Pose(torch.nn.Module):
        def forward(self, a, b):
            step = (a.mean((1, 2, 3)) - b.mean((1, 2, 3))) * 10  # -1 for (I_t, I_t+1), frame t at 0.1 t
            zero = torch.zeros_like(step)
            # points move 1 m towards the camera (it went +z) and turn about y by 0.5 t / 10 rad
            return torch.stack([zero, zero, step, zero, -0.5 * step * a.mean((1, 2, 3)), zero], 1)

    frames = [{"image": torch.full((3, 64, 64), 0.1 * i)} for i in range(5)]
    _, poses = ev.predict_sequence(Depth(), Pose(), frames, torch.device("cpu"), batch=2)
    expected = [np.eye(4)]
    for i in range(4):
        t = np.eye(4)
        t[:3, :] = pose_vec2mat(torch.tensor([[0.0, 0, -1, 0, 0.05 * i, 0]], dtype=torch.float64))[0].numpy()
        expected.append(expected[-1] @ np.linalg.inv(t))
    assert np.allclose(poses, np.stack(expected), atol=1e-5)
    assert poses[-1, 2, 3] > 3  # the camera went forwards


def test_eval_builds_the_pose_nets_rotations_in_float64():
    """The chained trajectory's rotations stay orthonormal to float64 rounding (a float32 R is
    orthonormal to ~1e-7, which the rotation metrics read as drift)."""
    class Depth(torch.nn.Module):
        def forward(self, x):
            return [torch.ones(x.shape[0], 1, *x.shape[-2:])]

    class Pose(torch.nn.Module):
        def forward(self, a, b):
            return torch.tensor([0.1, 0.0, -1.0, 0.013, 0.031, -0.007]).repeat(a.shape[0], 1)

    frames = [{"image": torch.rand(3, 64, 64)} for _ in range(40)]
    _, poses = ev.predict_sequence(Depth(), Pose(), frames, torch.device("cpu"), batch=7)
    r = poses[:, :3, :3]
    assert np.abs(np.swapaxes(r, 1, 2) @ r - np.eye(3)).max() < 1e-12

# ---------------------------------------------------------------- DDP


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _torchrun(world: Path, run: Path, steps: int, *extra: str) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(_free_port()), "-m", "integrations.sc_depth", "train", "--data", str(world),
           "--out", str(run), "--size", "64x96", "--batch-size", "1", "--steps", str(steps), "--aug", "augundo",
           "--checkpoint-every", "2", "--val-every", "0", "--min-valid", "100", "--max-frames", "8",
           "--no-progress", *extra]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[:2000] + "\n...\n" + proc.stderr[-2000:]


def test_two_cpu_processes_with_torchrun_and_exact_resume(world, tmp_path):
    """Two gloo ranks: rank 0 alone writes, replicas stay in sync (checked at the end of fit),
    and a resumed two-process run equals an uninterrupted one (each rank's RNG state is kept)."""
    full, part = tmp_path / "ddp_full", tmp_path / "ddp_part"
    _torchrun(world, full, 4)
    _torchrun(world, part, 2)
    _torchrun(world, part, 4, "--resume")
    a, b = read_log(full), read_log(part)
    assert [r["step"] for r in b] == ["1", "2", "3", "4"]  # each step once
    assert [r["loss"] for r in a] == [r["loss"] for r in b]
    ckpt = torch.load(part / "last.pt", weights_only=False)
    assert ckpt["step"] == 4 and ckpt["world_size"] == 2 and len(ckpt["aug_rng"]) == 2
    assert not torch.equal(ckpt["aug_rng"][0], ckpt["aug_rng"][1])  # each rank augments differently


def test_averaged_gradients_keep_their_parameters_layout(tmp_path):
    """--channels-last under torchrun: the averaged gradient was written back contiguous, and the CPU's
    fused Adam pairs a parameter with its gradient in memory order, so 39% of a channels_last conv's
    elements got another element's update. A one-rank gloo group runs the real all-reduce; world_size
    is set to 2 afterwards so that the average is not a no-op (the gradient is halved)."""
    import torch.distributed as dist

    from integrations.sc_depth.distributed import DataParallel

    torch.manual_seed(0)
    conv = torch.nn.Conv2d(3, 8, 3).to(memory_format=torch.channels_last)
    ref = torch.nn.Conv2d(3, 8, 3)
    ref.load_state_dict(conv.state_dict())
    x = torch.randn(2, 3, 9, 9)
    conv(x.contiguous(memory_format=torch.channels_last)).square().mean().backward()
    ref(x).square().mean().backward()
    dist.init_process_group("gloo", init_method=f"file://{tmp_path / 'store'}", rank=0, world_size=1)
    try:
        dp = DataParallel("cpu")
        dp.world_size = 2
        dp.average_gradients([conv])
    finally:
        dist.destroy_process_group()
    assert conv.weight.grad.stride() == conv.weight.stride()
    torch.testing.assert_close(conv.weight.grad, ref.weight.grad / 2, rtol=1e-5, atol=1e-7)
    for p in ref.parameters():
        p.grad /= 2
    for net in (conv, ref):
        torch.optim.Adam(net.parameters(), lr=1e-3, fused=True).step()
    torch.testing.assert_close(conv.weight.detach(), ref.weight.detach(), rtol=0, atol=1e-6)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_keeping_freed_memory_changes_no_number(world, tmp_path):
    """train --malloc keep (the default) only changes where memory comes from: the same log, bit for bit.
    Separate processes, since the setting cannot be undone in one (integrations/memory.py)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    logs = []
    for malloc in ("default", "keep"):
        run = tmp_path / malloc
        cmd = [sys.executable, "-c", "import sys, integrations.memory as m, integrations.sc_depth.__main__ as c; "
               "sys.exit(c.main(sys.argv[1:]) if sys.argv[-1] == 'default' or m.keep_freed_memory() else 9)",
               "train", "--data", str(world), "--out", str(run), "--size", "64x96", "--batch-size", "1",
               "--steps", "2", "--aug", "augundo", "--val-every", "0", "--min-valid", "100", "--max-frames", "8",
               "--no-progress", "--malloc", malloc]
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]  # 9: glibc refused the mallopt
        logs.append(read_log(run))
        assert json.loads((run / "config.json").read_text())["malloc"] == malloc
    assert logs[0] == logs[1] and len(logs[0]) == 2


# ---------------------------------------------------------------- options


def test_pose_net_gets_imagenet_weights_whatever_the_depth_encoder(world, tmp_path):
    from integrations.sc_depth.model.resnet import resnet18, resnet50

    r18, r50 = tmp_path / "r18.pt", tmp_path / "r50.pt"
    torch.save(resnet18().state_dict(), r18)
    torch.save(resnet50().state_dict(), r50)
    base = ["--data", str(world), "--out", str(tmp_path / "r"), "--size", "64x96"]
    with pytest.raises(SystemExit):  # ResNet50 weights cannot go into the ResNet18 pose net: say so
        parse_train(base + ["--num-layers", "50", "--pretrained", str(r50)])
    for argv, expected in ((["--pretrained", str(r18)], r18),
                           (["--num-layers", "50", "--pretrained", str(r50), "--pose-pretrained", str(r18)], r18)):
        o = parse_train(base + argv + ["--max-frames", "6", "--val-every", "0", "--batch-size", "1"])
        t = Trainer(o)
        conv1 = torch.load(expected, weights_only=True)["conv1.weight"]
        got = t.pose_net.encoder.encoder.conv1.weight.detach()
        assert torch.equal(got, torch.cat([conv1, conv1], 1) / 2)  # ImageNet conv1, repeated and halved


@pytest.mark.parametrize("command", ["train", "eval", "synth", "ablate", "export"])
def test_every_option_shows_its_default_in_help(command, capsys):
    from integrations.sc_depth.__main__ import main as cli

    with pytest.raises(SystemExit):
        cli([command, "--help"])
    text = capsys.readouterr().out
    options = [line.split()[0] for line in text.splitlines() if line.startswith("  --")]
    assert len(options) > 2
    blocks = text.split("\n  -")[1:]  # one block per option (help text may wrap)
    missing = [b.split()[0] for b in blocks if not b.startswith("h")
               and not any(s in " ".join(b.split()) for s in ("default:", "(required)"))]
    assert not missing, missing
    assert "(required) (default" not in " ".join(text.split())  # a required option has no default to show
    assert "default: (" not in " ".join(text.split()) and "default: [" not in " ".join(text.split())  # lists: a,b
    sizes = re.findall(r"HxW [^(]*\(default: ([^)]*)\)", " ".join(text.split()))
    assert all(re.fullmatch(r"\d+x\d+|the run's training size", d) for d in sizes), sizes  # was 128,416


def test_python_m_integrations_world_renders(tmp_path):
    out = tmp_path / "w"
    proc = subprocess.run([sys.executable, "-m", "integrations.world", "--out", str(out), "--sequences", "1",
                           "--frames", "3", "--size", "64x96", "--no-progress"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (out / "seq_00" / "cam.txt").is_file() and (out / "world.json").is_file()


def test_a_run_killed_after_its_first_validation_can_resume(world, tmp_path, monkeypatch):
    """best.pt is written at a validation; last.pt comes with it when none exists yet, so a run killed
    before its first --checkpoint-every step resumes instead of being refused as an existing run."""
    run = tmp_path / "r"
    real = Trainer.train_step

    def stop_at_step_2(self, batch):
        if self.step + 1 == 2:
            raise KeyboardInterrupt
        return real(self, batch)

    monkeypatch.setattr(Trainer, "train_step", stop_at_step_2)
    with pytest.raises(KeyboardInterrupt):
        train(opts(world, run, aug="none", steps=3, val_every=1, checkpoint_every=100))
    assert (run / "best.pt").exists() and torch.load(run / "last.pt", weights_only=False)["step"] == 1
    monkeypatch.setattr(Trainer, "train_step", real)
    train(opts(world, run, aug="none", steps=3, val_every=1, checkpoint_every=100, resume=True))
    assert [r["step"] for r in read_log(run)] == ["1", "2", "3"]


def test_a_resume_with_other_val_frames_starts_best_afresh(world, tmp_path, monkeypatch, capsys):
    """--val-frames may change on --resume, but the best abs_rel so far was scored on other frames:
    best.pt kept a step that a worse-looking score on the new frames could never replace."""
    from integrations.sc_depth.stats import VAL_FIELDS

    run = tmp_path / "r"
    scores = iter([0.3, 0.2, 0.5, 0.6])
    monkeypatch.setattr(Trainer, "validate", lambda self: {**dict.fromkeys(VAL_FIELDS[1:], 0.0),
                                                           "abs_rel": next(scores)})
    train(opts(world, run, aug="none", steps=2, val_every=1, val_frames=4))
    train(opts(world, run, aug="none", steps=4, val_every=1, val_frames=2, resume=True))
    assert "--val-frames changed on --resume" in capsys.readouterr().err
    # 0.5 at step 3, the first score on the new frames, is their best (0.6 at step 4 is not)
    assert torch.load(run / "best.pt", weights_only=False)["step"] == 3


@pytest.mark.parametrize("argv, needle", [
    (["--photo-weight", "nan"], "--photo-weight must be a finite number, got nan"),  # NaN passed every range check
    (["--smooth-weight", "-1"], "--smooth-weight must be >= 0.0, got -1.0"),
    (["--geometry-weight", "inf"], "--geometry-weight must be a finite number, got inf"),
    (["--lr", "inf"], "--lr must be a finite number, got inf"),
    (["--seed", "99999999999999999999"], "--seed must be <= 9223372036854775807"),  # was an Overflow from torch
    (["--seed", "-1"], "--seed must be >= 0"),
    (["--aug", "none", "--preset", "nonexist"], "--preset/--disable/--degree: unknown preset 'nonexist'"),  # was accepted, into config.json
])
def test_out_of_range_flags_exit_with_a_message(tiny_world, tmp_path, capsys, argv, needle):
    from integrations.sc_depth.options import parse_train

    with pytest.raises(SystemExit) as e:
        parse_train(["--data", str(tiny_world), "--out", str(tmp_path / "x")] + argv)
    assert e.value.code == 2 and needle in capsys.readouterr().err


def test_hand_written_parsers_show_defaults_as_the_options_tables_do():
    """One rule (integrations.args.shown_default) for both kinds of --help: a switch is on/off, a
    size HxW, a list a comma list, nothing 'none', and a help that says what its default means keeps it."""
    import argparse

    from integrations.args import DefaultsHelpFormatter, shown_default, size_arg, yes_no_arg
    from integrations.sc_depth.options import _shown

    cases = [(False, None), (True, None), ((64, 224), size_arg), ((10, 20), None), ([], None), (None, None),
             (True, yes_no_arg), (0.5, None)]
    assert [shown_default(v, k) for v, k in cases] == ["off", "on", "64x224", "10,20", "none", "none", "yes", "0.5"]
    assert all(_shown(v, {"type": k}) == shown_default(v, k) for v, k in cases)
    p = argparse.ArgumentParser(formatter_class=DefaultsHelpFormatter)
    p.add_argument("--flag", action="store_true", help="a switch")
    p.add_argument("--size", type=size_arg, default=(64, 224), help="a size")
    p.add_argument("--which", default=None, help="which (default: every one)")
    text = " ".join(p.format_help().split())
    assert "a switch (default: off)" in text and "a size (default: 64x224)" in text
    assert "which (default: every one)" in text and "(default: none)" not in text


def test_coarse_scales_outside_the_view_never_reach_the_loss(tiny_world, tmp_path):
    """augundo with --num-scales 4 (a review): the loss reads each coarse scale nearest-upsampled, so a
    pixel valid at the finest scale could read a coarse pixel the undo marked invalid. Filling exactly
    those coarse pixels with garbage must leave the loss as it is."""
    import augundo
    from integrations.sc_depth.modes import Predictions, Snippet, make_views
    from integrations.sc_depth.options import TrainOptions
    from integrations.sc_depth.trainer import Trainer

    tn = Trainer(TrainOptions(data=str(tiny_world), out=str(tmp_path / "r"), size=(64, 96), batch_size=2, steps=2,
                              checkpoint_every=100, val_every=0, min_valid=100, progress=False, max_frames=8,
                              aug="augundo", num_scales=4))
    tn.pipe = augundo.Pipeline([augundo.Translate(0.3, p=1.0), augundo.Rotate((-30.0, 30.0), p=1.0)])
    views = make_views("augundo", Snippet.from_batch(next(iter(tn.data.epoch_from(0))), tn.device), tn.pipe,
                       tn.aug_generator)
    pred = tn.predict(views)
    loss, _ = tn.compute_losses(views, pred)
    g = torch.Generator().manual_seed(1)
    target = [pred.depths[0][0]]
    for d in pred.depths[0][1:]:
        _, seen = views.record.undo(torch.ones_like(d))
        assert not bool(seen.all())  # the case exists at this augmentation
        target.append(torch.where(seen, d, 0.1 + 50 * torch.rand(d.shape, generator=g)))
    garbage, _ = tn.compute_losses(views, Predictions([target, *pred.depths[1:]], pred.valids, pred.poses,
                                                      pred.poses_inv))
    assert torch.equal(loss, garbage)


def test_eval_refuses_a_sequence_named_twice(tmp_path):
    """Its depth would have counted twice in the means and its odometry once."""
    with pytest.raises(ValueError, match="--sequences names seq_01 more than once"):
        ev.eval_protocol(tmp_path, ["seq_01", "seq_02", "seq_01"], (10,), "scale", False)
    assert ev.eval_protocol(tmp_path, ["seq_02", "seq_01"], (10,), "scale", False)["sequences"] == ["seq_02", "seq_01"]


def test_a_rank_whose_own_loss_is_finite_says_another_process_had_the_non_finite_one():
    from integrations.sc_depth.distributed import SkipNonFinite

    class OtherRankNaN:
        def all_finite(self, loss):
            return False  # as if another rank's loss were NaN

    guard = SkipNonFinite(OtherRankNaN(), max_in_a_row=5)
    guard.keep([torch.nn.BatchNorm2d(2)])
    with pytest.warns(RuntimeWarning, match=r"step 3: non-finite loss on another process \(this one's: 1.5\)"):
        assert not guard.finite(torch.tensor(1.5), 3)  # was "non-finite loss (1.5)"
    with pytest.warns(RuntimeWarning, match=r"step 4: non-finite loss \(nan\), step skipped"):
        guard.finite(torch.tensor(float("nan")), 4)


def test_torchrun_errors_are_one_line_per_rank_naming_it(monkeypatch, capsys):
    from integrations.sc_depth.cli import user_errors_as_one_line

    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")

    def user_error():
        raise FileNotFoundError("--data /x: no such folder")

    def lost_peer():
        raise RuntimeError("[../third_party/gloo/gloo/transport/tcp/pair.cc:553] Connection closed by peer [::1]:5")

    assert user_errors_as_one_line(user_error) == 1
    assert capsys.readouterr().err == "error (rank 1 of 2): --data /x: no such folder\n"
    assert user_errors_as_one_line(lost_peer) == 1  # was gloo's traceback, after the failed rank's one line
    err = capsys.readouterr().err
    assert err.startswith("error (rank 1 of 2): another process of this run failed") and err.count("\n") == 1
    with pytest.raises(RuntimeError, match="a bug"):  # any other RuntimeError keeps its traceback
        user_errors_as_one_line(lambda: (_ for _ in ()).throw(RuntimeError("a bug")))


def test_cuda_under_torchrun_without_a_gpu_is_the_one_line_error(monkeypatch):
    from integrations.sc_depth.distributed import DataParallel

    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    monkeypatch.setenv("WORLD_SIZE", "2")  # was init_process_group("nccl"): "NCCL built in" traceback per rank
    with pytest.raises(ValueError, match="--device cuda: no CUDA device is available"):
        DataParallel("cuda")


def test_resume_takes_the_same_folder_however_spelled_and_sets_in_any_order(world, tmp_path, monkeypatch):
    """--data spelled another way and --disable in another order were refused as "options that differ"."""
    run = tmp_path / "run"
    base = dict(size=(64, 96), batch_size=1, val_every=0, min_valid=100, max_frames=8, progress=False,
                checkpoint_every=1, aug="augundo", disable=["ROT", "TRN"])
    train(TrainOptions(data=str(world), out=str(run), steps=1, **base))
    monkeypatch.chdir(world.parent)
    again = {**base, "disable": ["TRN", "ROT"]}
    train(TrainOptions(data=f"./{world.name}/", out=str(run), steps=2, resume=True, **again))
    assert torch.load(run / "last.pt", weights_only=False)["step"] == 2


def test_option_checks_for_sequences_empty_config_and_percent_in_help(tmp_path, capsys):
    from integrations.sc_depth.options import parse_train

    for value, needle in ((",", "names no sequence"), ("seq_00,seq_00", "names seq_00 more than once")):
        with pytest.raises(SystemExit):
            parse_train(["--data", str(tmp_path), "--out", str(tmp_path / "r"), "--train-sequences", value])
        assert needle in capsys.readouterr().err
    with pytest.raises(SystemExit):  # an empty "$CFG" was ignored: the default setup trained
        parse_train(["--config", "", "--data", str(tmp_path), "--out", str(tmp_path / "r")])
    assert "--config: an empty file name" in capsys.readouterr().err
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"data": str(tmp_path / "data_50%"), "init": "/runs/dense_50%"}))
    with pytest.raises(SystemExit) as info:  # was argparse's "unsupported format character" traceback
        parse_train(["--config", str(cfg), "--help"])
    out = capsys.readouterr().out
    assert info.value.code == 0 and "dense_50%" in out and "(required)" not in out.split("--data")[1].split("--")[0]


def test_a_run_started_from_imagenet_weights_resumes_after_the_file_moved(world, tmp_path):
    from integrations.sc_depth.model.resnet import resnet18

    weights = tmp_path / "a.pth"
    torch.save(resnet18().state_dict(), weights)
    run = tmp_path / "run"
    base = dict(data=str(world), out=str(run), size=(64, 96), batch_size=1, val_every=0, min_valid=100,
                max_frames=8, progress=False, checkpoint_every=1)
    train(TrainOptions(**base, steps=1, pretrained=str(weights)))
    moved = weights.rename(tmp_path / "b.pth")
    train(TrainOptions(**base, steps=2, resume=True))  # was: "differ from the run's: pretrained"
    train(TrainOptions(**base, steps=3, resume=True, pretrained=str(moved)))
    assert torch.load(run / "last.pt", weights_only=False)["step"] == 3


def test_a_run_resumes_and_its_config_works_from_another_folder(world, tmp_path, monkeypatch):
    """config.json and last.pt kept --data as typed (relative to where the run started): from another
    folder --config named a folder that was not there, and --resume refused the resolved --data."""
    from integrations.sc_depth.options import parse_train

    monkeypatch.chdir(world.parent)
    run = tmp_path / "run"
    base = ["--size", "64x96", "--batch-size", "1", "--val-every", "0", "--min-valid", "100", "--max-frames", "8",
            "--no-progress", "--checkpoint-every", "1"]
    train(parse_train(["--data", world.name, "--out", str(run), "--steps", "1", *base]))
    assert json.loads((run / "config.json").read_text())["data"] == str(world.resolve())
    monkeypatch.chdir(tmp_path)
    train(parse_train(["--config", str(run / "config.json"), "--out", str(run), "--steps", "2", "--resume"]))
    assert torch.load(run / "last.pt", weights_only=False)["step"] == 2


def test_a_config_with_a_huge_integer_is_named(tmp_path, capsys):
    from integrations.sc_depth.options import parse_train

    cfg = tmp_path / "big.json"
    cfg.write_text('{"steps": ' + "9" * 5000 + "}")  # over Python's 4300-digit limit: its message named no file
    with pytest.raises(SystemExit):
        parse_train(["--config", str(cfg), "--data", str(tmp_path), "--out", str(tmp_path / "r")])
    assert f"{cfg}: not a JSON config file" in capsys.readouterr().err


def _off_centre_snippet(b: int = 8) -> Snippet:
    """A snippet whose principal point is NOT the image centre: with cx = (W-1)/2, cx' = W-1-cx is cx,
    so a flip bug in the loss K's cx is invisible."""
    s = _snippet(b)
    k = s.K.clone()
    k[:, 0, 2] += 7.0
    k[:, 1, 2] -= 3.0
    return Snippet(s.tgt, s.refs, k)


def _mirrored_k(k: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """Independent float64: K' = T(-1/2) A T(1/2) K, column 0 negated where A flips (the mirrored world)."""
    t = torch.eye(3, dtype=torch.float64).repeat(m.shape[0], 1, 1)
    t_plus, t_minus = t.clone(), t.clone()
    t_plus[:, :2, 2], t_minus[:, :2, 2] = 0.5, -0.5
    out = t_minus @ m @ t_plus @ k.double()
    flip = torch.linalg.det(m[:, :2, :2]) < 0
    out[flip, :, 0] *= -1
    return out


def test_standard_mode_moves_refs_pose_input_and_k_with_the_target():
    s = _off_centre_snippet()
    m = sc_depth_standard_matrix(8, SIZE, torch.Generator().manual_seed(1))
    assert bool((torch.linalg.det(m[:, :2, :2]) < 0).any())  # some samples are flipped
    v = make_views("standard", s, None, torch.Generator().manual_seed(1))
    # the pose net sees the same augmented snippet as the depth net (SC-Depth flips both)
    assert torch.equal(v.pose_in.tgt, v.depth_in.tgt) and torch.equal(v.loss.tgt, v.depth_in.tgt)
    assert all(torch.equal(a, b) for a, b in zip(v.pose_in.refs, v.loss.refs))
    for r, got in zip(s.refs, v.loss.refs):  # each reference follows the target's geometry
        want, _ = augundo.apply_matrix({"image": r}, m)
        assert torch.equal(got, want["image"])
    torch.testing.assert_close(v.loss.K.double(), _mirrored_k(s.K, m), rtol=0, atol=1e-3)


def test_naive_flip_gives_the_mirrored_world_k():
    s = _off_centre_snippet(2)
    pipe = augundo.Pipeline([augundo.HorizontalFlip(p=1.0), augundo.Brightness((0.5, 0.5), p=1.0)])
    v = make_views("naive", s, pipe, torch.Generator().manual_seed(0))
    w = SIZE[1]
    assert bool((v.loss.K[:, 0, 0] > 0).all())  # fx stays positive
    torch.testing.assert_close(v.loss.K[:, 0, 2], w - 1 - s.K[:, 0, 2])
    torch.testing.assert_close(v.loss.K[:, 1:], s.K[:, 1:])


class _Disp(torch.nn.Module):
    """Disparity = first channel + 1 (commutes with a flip): undone depth = 1 / (tgt + 1) exactly."""

    def forward(self, x):
        return [x[:, :1] + 1.0]


class _Pose(torch.nn.Module):
    """A pose that reads its arguments' order: (a, b) and (b, a) give opposite vectors."""

    def forward(self, a, b):
        return (a.mean((1, 2, 3)) - b.mean((1, 2, 3)))[:, None].repeat(1, 6)


@pytest.mark.parametrize("augment_refs", [False, True])
def test_the_step_undoes_every_augmented_depth_and_asks_poses_both_ways(world, tmp_path, augment_refs):
    t = Trainer(opts(world, tmp_path / "r", aug="augundo", augment_refs=augment_refs))
    t.pipe = augundo.Pipeline([augundo.HorizontalFlip(p=1.0)])
    t.depth_net, t.pose_net = _Disp(), _Pose()
    s = Snippet.from_batch(next(t.batches()), t.device)
    views = make_views("augundo", s, t.pipe, t.aug_generator, augment_refs=augment_refs)
    pred = t.predict(views)
    for frame, depth in zip([s.tgt, *s.refs], pred.depths):  # back in the original frame
        torch.testing.assert_close(depth[0], 1.0 / (frame[:, :1] + 1.0))
    for fwd, inv in zip(pred.poses, pred.poses_inv):
        assert not torch.allclose(fwd, torch.zeros(())) and torch.allclose(inv, -fwd)


def test_train_step_hands_augment_refs_to_the_views(world, tmp_path, monkeypatch):
    import integrations.sc_depth.trainer as tr

    seen = []
    real = tr.make_views
    monkeypatch.setattr(tr, "make_views", lambda *a, **k: seen.append(real(*a, **k)) or seen[-1])
    t = Trainer(opts(world, tmp_path / "r", aug="augundo", augment_refs=True, steps=1))
    t.train_step(next(t.batches()))
    assert seen[0].augmented_frames == 3 and seen[0].record.batch_size == 3 * 2


def test_unseen_reference_depth_never_reaches_the_loss(world, tmp_path):
    """--augment-refs yes: each reference's depth is masked by its own undo validity (ref_valids);
    garbage exactly where a reference depth was unseen must leave the loss as it is."""
    from integrations.sc_depth.modes import Predictions

    t = Trainer(opts(world, tmp_path / "r", aug="augundo", augment_refs=True))
    t.pipe = augundo.Pipeline([augundo.Translate(0.3, p=1.0), augundo.Rotate((-30.0, 30.0), p=1.0)])
    views = make_views("augundo", Snippet.from_batch(next(t.batches()), t.device), t.pipe, t.aug_generator,
                       augment_refs=True)
    with torch.no_grad():
        pred = t.predict(views)
        loss, _ = t.compute_losses(views, pred)
        g = torch.Generator().manual_seed(1)
        refs = []
        for depth, valid in zip(pred.depths[1:], pred.valids[1:]):
            assert not bool(valid.all())  # the case exists
            refs.append([torch.where(valid, depth[0], 0.1 + 50 * torch.rand(depth[0].shape, generator=g))])
        garbage, _ = t.compute_losses(views, Predictions([pred.depths[0], *refs], pred.valids, pred.poses,
                                                         pred.poses_inv))
    assert torch.equal(loss, garbage)


def test_eval_resizes_depth_to_the_ground_truth_through_inverse_depth():
    # 2 -> 4 columns, align_corners=False: source columns 0, 0.25, 0.75, 1 (clamped at the ends)
    depth = np.array([[[1.0, 4.0]]], dtype=np.float32)
    out = ev.to_size(depth, (1, 4))
    w = np.array([0.0, 0.25, 0.75, 1.0])  # weight of the second column
    expected = 1.0 / ((1 - w) / 1.0 + w / 4.0)  # disparities interpolated, then inverted
    assert out.dtype == np.float32 and out.shape == (1, 1, 4)
    np.testing.assert_allclose(out[0, 0], expected, rtol=1e-6)
    assert ev.to_size(depth, (1, 2)) is depth  # already at the GT size: untouched


def test_eval_depth_is_median_scaled_and_garg_cropped_when_asked():
    gt = np.full((1, 40, 60), 10.0)
    pred = 2.0 * gt  # right up to scale...
    pred[:, :5] = 100.0  # ...but wrong in the top rows, which the Garg crop leaves out
    cropped = ev._depth([gt], [pred], garg_crop=True)
    assert cropped["abs_rel"] == pytest.approx(0.0, abs=1e-12) and cropped["scale"] == pytest.approx(0.5)
    assert ev._depth([gt], [pred], garg_crop=False)["abs_rel"] > 0.1


def test_eval_odometry_uses_the_asked_alignment_and_a_ten_frame_step(tmp_path):
    n = 200
    yaw = np.cumsum(np.full(n, 0.02))
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 0, 3], gt[:, 1, 3], gt[:, 2, 3] = 20 * np.sin(yaw), 0.05 * np.arange(n), 20 * (1 - np.cos(yaw))
    c, s = np.cos(0.6), np.sin(0.6)
    r = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    pred = gt.copy()  # the positions of a rotated, scaled copy (orientations of gt): only 7dof undoes it
    pred[:, :3, 3] = 0.3 * gt[:, :3, 3] @ r.T
    seven = ev._odometry(tmp_path, "a", gt, pred, (10,), align="7dof")
    scale = ev._odometry(tmp_path, "b", gt, pred, (10,), align="scale")
    assert seven["ate"] == pytest.approx(0.0, abs=1e-6) and scale["ate"] > 1.0
    dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1))])
    fits = [f for f in range(0, n, 10) if dist[f] + 10 < dist[-1]]  # devkit: first frames every 10
    assert seven["n_segments"] == len(fits)
    assert (tmp_path / "trajectory_a.png").is_file()

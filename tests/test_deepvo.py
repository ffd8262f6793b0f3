"""DeepVO: Table I's network, Eq. 5, the clips and their labels, overfitting, exact resume, eval, bad input."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from integrations.deepvo.__main__ import main as cli
from integrations.deepvo.data import Clips, PhotometricAug, mat2euler, pose_vectors, training_clips, vectors_to_poses
from integrations.deepvo.evaluate import predict_sequence
from integrations.deepvo.model import TABLE_I, DeepVO, load_weights
from integrations.deepvo.options import DeepVOOptions, parse_train
from integrations.deepvo.trainer import DeepVOTrainer, deepvo_loss, prepare_run, train
from integrations.sc_depth.metrics import read_kitti_poses, relative_poses
from integrations.sc_depth.model.geometry import euler2mat

SIZE = (32, 96)


def opts(world: Path, out: Path, **kw) -> DeepVOOptions:
    base = dict(data=str(world), out=str(out), size=SIZE, width=0.125, batch_size=2, steps=4, checkpoint_every=2,
                val_every=2, min_length=3, max_length=6, progress=False)
    base.update(kw)
    return DeepVOOptions(**base)


def read_log(run: Path, name: str = "log.csv") -> list[dict]:
    with (run / name).open() as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------- the network


def test_cnn_follows_table_i():
    net = DeepVO((64, 224), width=1.0)
    convs = [block[0] for block in net.cnn]
    assert [(c.kernel_size[0], c.stride[0], c.padding[0], c.out_channels) for c in convs] == \
        [(k, s, p, ch) for _, k, s, p, ch in TABLE_I]
    assert convs[0].in_channels == 6  # two RGB frames stacked
    relu = [any(isinstance(m, torch.nn.ReLU) for m in block) for block in net.cnn]
    assert relu == [True] * 8 + [False]  # a ReLU after every layer except Conv6
    assert all(isinstance(block[1], torch.nn.BatchNorm2d) for block in net.cnn)
    assert net.lstm.num_layers == 2 and net.lstm.hidden_size == 1000 and net.head.out_features == 6
    assert net.feature_dim == 1024 * 1 * 4  # Conv6 at 64x224: 1 x 4


@pytest.mark.parametrize("size, width, feature", [((32, 96), 0.125, 128 * 1 * 2), ((64, 224), 0.25, 256 * 1 * 4)])
def test_forward_shapes_at_two_sizes(size, width, feature):
    net = DeepVO(size, width=width).eval()
    assert net.feature_dim == feature and net.hidden == round(1000 * width)
    poses, (h, c) = net(torch.rand(2, 5, 3, *size))
    assert poses.shape == (2, 4, 6) and h.shape == c.shape == (2, 2, net.hidden)
    assert torch.isfinite(poses).all()


def test_width_shrinks_every_layer_and_hidden_can_be_set():
    net = DeepVO(SIZE, width=0.25, hidden=64)
    assert [b[0].out_channels for b in net.cnn] == [16, 32, 64, 64, 128, 128, 128, 128, 256]
    assert net.lstm.hidden_size == 64


def test_mean_rgb_is_subtracted_and_the_head_starts_at_the_mean_pose():
    mean = torch.tensor([0.2, 0.4, 0.6])
    prior = torch.tensor([0.0, 0.0, 1.0, 0.0, 0.01, 0.0])
    net = DeepVO(SIZE, width=0.125, dropout=0.0, mean_rgb=mean, mean_pose=prior).eval()
    frames = mean.view(1, 1, 3, 1, 1).expand(1, 3, 3, *SIZE)
    assert torch.allclose(net.encode(frames), net.cnn(torch.zeros(2, 6, *SIZE)).reshape(1, 2, -1))
    assert torch.equal(net.head.bias.detach(), prior)


def test_state_carried_over_chunks_equals_one_pass():
    net = DeepVO(SIZE, width=0.125).eval()
    frames = torch.rand(11, 3, *SIZE)
    assert np.allclose(predict_sequence(net, frames, torch.device("cpu"), chunk=3),
                       predict_sequence(net, frames, torch.device("cpu"), chunk=100), atol=1e-6)


# ---------------------------------------------------------------- Eq. 5


def test_loss_is_zero_for_a_perfect_prediction_and_kappa_weights_the_angles():
    y = torch.randn(2, 4, 6)
    assert deepvo_loss(y, y.clone())[0].item() == 0.0
    t_err, r_err = y.clone(), y.clone()
    t_err[..., :3] += 0.1
    r_err[..., 3:] += 0.1
    for kappa in (1.0, 100.0):
        assert deepvo_loss(t_err, y, kappa)[0].item() == pytest.approx(0.01, rel=1e-4)
        assert deepvo_loss(r_err, y, kappa)[0].item() == pytest.approx(kappa * 0.01, rel=1e-4)


# ---------------------------------------------------------------- clips and labels


def test_euler_angles_invert_sc_depths_euler2mat():
    angles = torch.rand(50, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64) - 0.5
    assert np.allclose(mat2euler(euler2mat(angles).numpy()), angles.numpy(), atol=1e-12)


def test_labels_chain_back_to_the_ground_truth(tiny_world):
    clips = training_clips(tiny_world, SIZE, None, None)
    poses = np.loadtxt(tiny_world / "seq_00" / "poses.txt").reshape(-1, 3, 4)
    full = np.tile(np.eye(4), (len(poses), 1, 1))
    full[:, :3] = poses
    assert np.allclose(vectors_to_poses(clips.labels[0].double().numpy()), full, atol=1e-5)  # float32 labels
    g = torch.Generator().manual_seed(1)
    for _ in range(20):
        length, picks = clips.draw(3, 5, 15, g)
        assert 5 <= length <= min(15, len(full))
        for i, k in picks:
            assert 0 <= k and k + length <= clips.frames[i].shape[0]
            chained = vectors_to_poses(pose_vectors(full[k:k + length]))
            assert np.allclose(chained, np.linalg.inv(full[k]) @ full[k:k + length], atol=1e-9)
    same = torch.Generator().set_state(g.get_state())  # to know which clips sample() takes
    frames, labels = clips.sample(4, 3, 6, g)
    assert frames.shape[0] == labels.shape[0] == 4 and labels.shape[1] == frames.shape[1] - 1
    assert 3 <= frames.shape[1] <= 6 and frames.shape[2:] == (3, *SIZE)
    length, picks = clips.draw(4, 3, 6, same)
    assert length == frames.shape[1]
    for b, (i, k) in enumerate(picks):  # each clip's labels are the motions between its own frames
        gt = np.loadtxt(tiny_world / clips.names[i] / "poses.txt").reshape(-1, 3, 4)
        p = np.tile(np.eye(4), (length, 1, 1))
        p[:, :3] = gt[k:k + length]
        assert torch.equal(frames[b], clips.frames[i][k:k + length])
        assert np.allclose(vectors_to_poses(labels[b].double().numpy()), np.linalg.inv(p[0]) @ p, atol=1e-5)


def test_clips_use_the_sc_depth_training_sequences_and_frame_limit(tiny_world):
    clips = training_clips(tiny_world, SIZE, ["seq_01"], 8)
    assert clips.names == ["seq_01"] and clips.frames[0].shape[0] == 8 and clips.labels[0].shape == (7, 6)
    assert np.allclose(clips.labels[0].numpy()[:, :3], relative_poses(
        np.loadtxt(tiny_world / "seq_01" / "poses.txt").reshape(-1, 3, 4)[:8])[:, :3, 3], atol=1e-6)


def test_photometric_aug_is_colour_per_clip_and_never_geometric():
    import augundo

    aug = PhotometricAug(occlusion=False)
    still = torch.rand(1, 1, 3, *SIZE).expand(3, 4, 3, *SIZE)  # every frame of a clip the same
    out = aug(still, torch.Generator().manual_seed(0))
    assert all(torch.equal(out[:, 0], out[:, k]) for k in range(4))  # one draw per clip, replayed
    assert not torch.equal(out, still)
    pipes = [PhotometricAug().colour, PhotometricAug().occlusion]
    assert not any(isinstance(t, augundo.GeometricTransform) for p in pipes for t in p.transforms)
    assert PhotometricAug().occlusion.codes == ["RMI"]


# ---------------------------------------------------------------- learning


def _overfit(clips: Clips, size, width, optimizer, lr, steps) -> tuple[float, float, float, float]:
    torch.manual_seed(0)
    net = DeepVO(size, width=width, dropout=0.0, mean_rgb=clips.mean_rgb())
    opt = optimizer(net.parameters(), lr=lr)
    x, y = clips.frames[0][None], clips.labels[0][None]
    for _ in range(steps):
        loss = deepvo_loss(net(x)[0], y)[0]
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        p = net.eval()(x)[0]
    rmse = lambda a, b: (a - b).pow(2).mean().sqrt().item()
    mean = y.mean(dim=1, keepdim=True).expand_as(y)  # the best constant prediction
    return rmse(p[..., :3], y[..., :3]), rmse(mean[..., :3], y[..., :3]), rmse(p[..., 3:], y[..., 3:]), \
        rmse(mean[..., 3:], y[..., 3:])


def test_overfits_a_10_frame_sequence(tiny_world):
    t, t_const, r, r_const = _overfit(training_clips(tiny_world, SIZE, None, 10), SIZE, 0.125, torch.optim.Adam,
                                      1e-3, 150)
    # RMSE per frame against the best constant guess (what a network blind to the images can reach):
    # measured 0.007 vs 0.020 m and 0.009 vs 0.12 degrees
    assert t < 0.01 and t < 0.5 * t_const
    assert np.degrees(r) < 0.03 and r < 0.25 * r_const


@pytest.mark.slow
def test_overfits_a_10_frame_sequence_at_the_study_scale(tiny_world):
    t, t_const, r, r_const = _overfit(training_clips(tiny_world, (64, 224), None, 10), (64, 224), 0.25,
                                      torch.optim.Adam, 1e-3, 300)
    assert t < 0.004 and t < 0.2 * t_const  # measured 0.0012 m and 0.003 degrees
    assert np.degrees(r) < 0.01 and r < 0.1 * r_const


def test_training_writes_its_run_and_early_stops(tiny_world, tmp_path, monkeypatch, capsys):
    run = tmp_path / "r"
    o = opts(tiny_world, run, steps=40, val_every=1, patience=2, optimizer="adam")
    prepare_run(o)
    t = DeepVOTrainer(o)
    losses = iter([1.0, 0.5, 0.7, 0.6, 0.4])
    monkeypatch.setattr(t, "validate", lambda: {"loss": next(losses), "t_mse": 0.0, "r_mse": 0.0})
    t.fit()
    config = json.loads((run / "config.json").read_text())
    assert config["kappa"] == 100.0 and config["optimizer"] == "adam"
    log, val = read_log(run), read_log(run, "val.csv")
    assert len(log) == 4 and [r["best"] for r in val] == ["1", "1", "0", "0"]  # 2 without a better loss: stop
    assert (run / "best.pt").is_file() and torch.load(run / "best.pt", weights_only=False)["step"] == 2
    ckpt = torch.load(run / "last.pt", weights_only=False)
    assert ckpt["stopped"] and ckpt["step"] == 4
    train(opts(tiny_world, run, steps=40, val_every=1, patience=2, optimizer="adam", resume=True))
    assert len(read_log(run)) == 4  # a stopped run stays stopped (and says so)
    assert "stopped early at step 4" in capsys.readouterr().err
    # --patience may change on --resume: a larger one trains on (it silently did nothing before)
    t = DeepVOTrainer(opts(tiny_world, run, steps=6, val_every=1, patience=5, optimizer="adam", resume=True))
    monkeypatch.setattr(t, "validate", lambda: {"loss": 0.9, "t_mse": 0.0, "r_mse": 0.0})
    t.fit()
    assert [r["step"] for r in read_log(run)] == [str(k) for k in range(1, 7)]


def test_a_resume_applies_a_smaller_patience_and_other_val_frames_restart_the_count(tiny_world, tmp_path,
                                                                                     monkeypatch, capsys):
    run = tmp_path / "r"
    kw = dict(val_every=1, optimizer="adam")
    o = opts(tiny_world, run, steps=2, patience=3, **kw)
    prepare_run(o)
    t = DeepVOTrainer(o)
    losses = iter([1.0, 1.1])
    monkeypatch.setattr(t, "validate", lambda: {"loss": next(losses), "t_mse": 0.0, "r_mse": 0.0})
    t.fit()  # one validation without a better loss, not stopped
    t = DeepVOTrainer(opts(tiny_world, run, steps=6, patience=1, resume=True, **kw))
    t.load(run / "last.pt")
    assert t.stopped and t.since_best == 1  # was: trained on until the next validation
    t = DeepVOTrainer(opts(tiny_world, run, steps=6, patience=1, resume=True, val_frames=3, **kw))
    t.load(run / "last.pt")
    assert not t.stopped and t.since_best == 0 and t.best == float("inf")  # a new yardstick, a new count


def test_resume_equals_an_uninterrupted_run(tiny_world, tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    kw = dict(aug="photometric", dropout=0.5, steps=4)
    train(opts(tiny_world, full, **kw))
    train(opts(tiny_world, part, **{**kw, "steps": 2}))
    train(opts(tiny_world, part, **kw, resume=True))
    a, b = read_log(full), read_log(part)
    assert [r["step"] for r in b] == ["1", "2", "3", "4"]
    assert [(r["loss"], r["length"]) for r in a] == [(r["loss"], r["length"]) for r in b]
    assert read_log(full, "val.csv") == read_log(part, "val.csv")
    ca, cb = (torch.load(r / "last.pt", weights_only=False) for r in (full, part))
    assert all(torch.equal(ca["model"][k], cb["model"][k]) for k in ca["model"])
    sa, sb = ca["optimizer"]["state"], cb["optimizer"]["state"]
    assert all(torch.equal(sa[i]["sum"], sb[i]["sum"]) for i in sa)  # Adagrad's accumulators
    for key in ("aug_rng", "clip_rng", "torch_rng"):
        assert torch.equal(ca[key], cb[key])


def test_pretrained_weights_from_a_local_file(tiny_world, tmp_path):
    donor = DeepVO(SIZE, width=0.125)
    path = tmp_path / "cnn.pt"
    torch.save({k: v for k, v in donor.state_dict().items() if k.startswith("cnn.")}, path)
    t = DeepVOTrainer(opts(tiny_world, tmp_path / "r", pretrained=str(path)))
    assert torch.equal(t.net.cnn[0][0].weight, donor.cnn[0][0].weight)
    assert not torch.equal(t.net.mean_rgb, donor.mean_rgb)  # the mean colour stays the training set's
    torch.save({"other.weight": torch.zeros(3)}, path)
    with pytest.raises(ValueError, match="no entry matches"):
        load_weights(DeepVO(SIZE, width=0.125), str(path))


# ---------------------------------------------------------------- eval


def test_eval_writes_pose_files_metrics_for_every_alignment_and_a_picture(tiny_world, tmp_path, capsys):
    run = tmp_path / "run"
    train(opts(tiny_world, run, steps=2))
    out = tmp_path / "eval"
    assert cli(["eval", "--data", str(tiny_world), "--checkpoint", str(run), "--out", str(out),
                "--vo-lengths", "2,4,6"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    (seq,) = m["odometry"]
    assert m["align"] == "none" and set(m["odometry_by_align"]) == {"none", "scale", "7dof"}
    for align in ("none", "scale", "7dof"):
        assert {"t_rel", "r_rel", "ate", "rpe_t", "rpe_r"} <= set(m["odometry_by_align"][align][seq])
    assert m["odometry_by_align"]["none"][seq]["scale"] == 1.0
    poses = read_kitti_poses(out / f"{seq}.txt")
    assert poses.shape == (12, 4, 4) and np.allclose(poses[0], np.eye(4))
    assert (out / f"trajectory_{seq}.png").stat().st_size > 1000
    assert "align none" in capsys.readouterr().out


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize("argv, needle", [
    (["--size", "60x96"], "multiples of 32"),
    (["--width", "0"], "--width must be > 0"),
    (["--dropout", "1"], "--dropout must be <= 0.95"),
    (["--min-length", "9", "--max-length", "5"], "--min-length 9 must be <= --max-length 5"),
    (["--min-length", "1"], "--min-length must be >= 2"),
    (["--max-frames", "4"], "--max-frames 4 is shorter than --min-length 5"),
    (["--optimizer", "sgd"], "invalid choice"),
    (["--aug", "geometric"], "invalid choice"),
    (["--pretrained", "/nonexistent/flownet.pt"], "--pretrained /nonexistent/flownet.pt: no such file"),
    (["--kappa", "-1"], "--kappa must be >= 0"),
])
def test_bad_options_exit_with_a_message(tiny_world, tmp_path, capsys, argv, needle):
    with pytest.raises(SystemExit) as e:
        parse_train(["--data", str(tiny_world), "--out", str(tmp_path / "x")] + argv)
    assert e.value.code == 2 and needle in capsys.readouterr().err


def test_bad_data_gets_a_clear_error(tiny_world, tmp_path, capsys):
    assert cli(["train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 1
    assert "no such folder" in capsys.readouterr().err
    bad = tmp_path / "noposes"
    (bad / "s0").mkdir(parents=True)
    (bad / "train.txt").write_text("s0\n")
    for f in sorted((tiny_world / "seq_00").glob("*.jpg")) + [tiny_world / "seq_00" / "cam.txt"]:
        (bad / "s0" / f.name).write_bytes(f.read_bytes())
    assert cli(["train", "--data", str(bad), "--out", str(tmp_path / "r2"), "--size", "32x96", "--width", "0.125",
                "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "s0: no poses.txt" in err and "supervised" in err
    (bad / "s0" / "poses.txt").write_text("1 2 3\n")
    assert cli(["train", "--data", str(bad), "--out", str(tmp_path / "r3"), "--size", "32x96", "--no-progress"]) == 1
    assert "poses.txt is malformed" in capsys.readouterr().err


def test_bad_checkpoints_and_runs_get_clear_errors(tiny_world, tmp_path, capsys):
    run = tmp_path / "r"
    train(opts(tiny_world, run, steps=1))
    with pytest.raises(FileExistsError, match="--resume"):
        train(opts(tiny_world, run, steps=2))
    with pytest.raises(ValueError, match="batch_size"):
        train(opts(tiny_world, run, steps=2, batch_size=1, resume=True))
    weights = torch.load(run / "last.pt", weights_only=False)
    torch.save({k: v for k, v in weights.items() if k != "optimizer"}, run / "last.pt")
    with pytest.raises(ValueError, match="not a DeepVO last.pt .missing optimizer"):
        train(opts(tiny_world, run, steps=2, resume=True))
    with pytest.raises(FileNotFoundError, match="last.pt does not exist"):
        train(opts(tiny_world, tmp_path / "none", resume=True))
    base = ["eval", "--data", str(tiny_world), "--out", str(tmp_path / "e")]
    sc = tmp_path / "sc.pt"
    torch.save({"depth_net": {}, "pose_net": {}, "options": {"size": [64, 224], "num_layers": 18}}, sc)
    assert cli(base + ["--checkpoint", str(sc)]) == 1
    assert "not a DeepVO checkpoint" in capsys.readouterr().err
    (tmp_path / "cut.pt").write_bytes((run / "last.pt").read_bytes()[:100])
    assert cli(base + ["--checkpoint", str(tmp_path / "cut.pt")]) == 1
    assert "cut.pt: damaged" in capsys.readouterr().err
    assert cli(base + ["--checkpoint", str(tmp_path / "nowhere")]) == 1
    assert "no best.pt or last.pt" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli(base + ["--checkpoint", str(run), "--align", "scale,bogus"])
    assert "--align takes a comma list" in capsys.readouterr().err
    with pytest.raises(ValueError, match="frames are 64x224, the network was built for 32x96"):
        DeepVO(SIZE, width=0.125)(torch.rand(1, 3, 3, 64, 224))
    assert cli(["bogus"]) == 2 and "unknown command" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["train", "eval"])
def test_every_option_shows_its_default_in_help(command, capsys):
    with pytest.raises(SystemExit):
        cli([command, "--help"])
    text = capsys.readouterr().out
    blocks = text.split("\n  -")[1:]
    assert len(blocks) > 5
    missing = [b.split()[0] for b in blocks if not b.startswith("h")
               and not any(s in " ".join(b.split()) for s in ("default", "(required)"))]
    assert not missing, missing
    assert "default: (" not in " ".join(text.split())  # a tuple default shows as the comma list the flag takes


def test_damaged_runs_wrong_widths_and_devices_are_one_line(tiny_world, tmp_path, capsys):
    run = tmp_path / "r"
    train(opts(tiny_world, run, steps=1))
    good = tmp_path / "good.pt"
    good.write_bytes((run / "last.pt").read_bytes())
    ckpt = torch.load(run / "last.pt", weights_only=False)
    del ckpt["since_best"]
    torch.save(ckpt, run / "last.pt")
    with pytest.raises(ValueError, match="missing since_best"):  # was KeyError: 'since_best'
        train(opts(tiny_world, run, steps=2, resume=True))
    ckpt["since_best"] = 0
    ckpt["clip_rng"] = torch.zeros(3, dtype=torch.uint8)
    torch.save(ckpt, run / "last.pt")
    with pytest.raises(ValueError, match="last.pt: its RNG states or step counters cannot be restored"):
        train(opts(tiny_world, run, steps=2, resume=True))
    with pytest.raises(ValueError, match="cnn.0.0.weight is .* here: a network of another --width"):
        DeepVOTrainer(opts(tiny_world, tmp_path / "w", width=0.25, pretrained=str(good)))
    with pytest.raises(ValueError, match="another --width"):  # the same LSTM size: its recurrent weights fit
        DeepVOTrainer(opts(tiny_world, tmp_path / "w2", width=0.25, hidden=125, pretrained=str(good)))
    base = ["eval", "--data", str(tiny_world), "--checkpoint", str(good)]
    (tmp_path / "afile").write_text("")
    assert cli(base + ["--out", str(tmp_path / "afile")]) == 1  # was a FileExistsError traceback
    err = capsys.readouterr().err
    assert "Traceback" not in err and "afile is a file" in err
    if not torch.cuda.is_available():
        assert cli(base + ["--out", str(tmp_path / "e"), "--device", "cuda"]) == 1  # was an AssertionError
        assert "no CUDA device" in capsys.readouterr().err


def test_resume_removes_a_best_pt_from_after_last_pt(tiny_world, tmp_path, capsys):
    """A run stopped between a better validation and its next checkpoint: the resume cuts the logs at
    last.pt's step, so a best.pt of a later step (which another --steps may never reach) goes too."""
    run = tmp_path / "r"
    train(opts(tiny_world, run, steps=2))
    best = torch.load(run / "best.pt", weights_only=False)
    best["step"] = 9  # as if written at a step after last.pt's
    torch.save(best, run / "best.pt")
    capsys.readouterr()
    train(opts(tiny_world, run, steps=3, resume=True))  # no validation at step 3
    assert not (run / "best.pt").exists()
    assert "from step 9, after last.pt's step 2" in capsys.readouterr().err
    best["step"] = 2  # one of last.pt's step or before stays
    torch.save(best, run / "best.pt")
    train(opts(tiny_world, run, steps=3, resume=True))
    assert (run / "best.pt").exists()


def test_load_frames_names_a_frame_of_another_size(tiny_world, tmp_path):
    """One cam.txt holds for the stored size: a frame of another size was silently resized."""
    import shutil

    import cv2

    from integrations.deepvo.data import load_frames
    from integrations.world.layout import read_sequence

    seq_dir = Path(shutil.copytree(tiny_world / "seq_00", tmp_path / "seq_00"))
    frame = seq_dir / "000002.jpg"
    cv2.imwrite(str(frame), cv2.resize(cv2.imread(str(frame)), (112, 32)))
    with pytest.raises(ValueError, match=r"000002.jpg is 32x112, but the sequence's first frame 000000.jpg is 64x224"):
        load_frames(read_sequence(seq_dir), SIZE)


def test_every_lstm_starts_with_a_forget_gate_bias_of_one():
    """PyTorch orders an LSTM's gate biases input, forget, cell, output: [n:2n] is the forget gate."""
    net = DeepVO((32, 96), width=0.125)
    n = net.hidden
    biases = [p for name, p in net.lstm.named_parameters() if name.startswith("bias")]
    assert biases
    for p in biases:
        assert torch.equal(p[n:2 * n], torch.ones(n)) and not p[:n].any() and not p[2 * n:].any()


def test_training_windows_cover_every_transition_once(tiny_world):
    """Windows of L frames overlap by one frame, so their labels are the clip's labels, in order
    (a stride of L dropped one transition per window)."""
    clips = training_clips(tiny_world, (32, 96), None, None)
    for length in (3, 5):
        windows = clips.windows(length)
        assert torch.equal(torch.cat([y[0] for _, y in windows]), torch.cat(clips.labels))
        assert all(f.shape[1] == y.shape[1] + 1 for f, y in windows)


def test_a_sequence_named_twice_is_refused(tiny_world, tmp_path, capsys):
    """It would be trained on twice as often, or counted twice in the eval's mean (SC-Depth refuses both)."""
    with pytest.raises(SystemExit):
        parse_train(["--data", str(tiny_world), "--out", str(tmp_path / "r"), "--train-sequences", "seq_00,seq_00"])
    assert "--train-sequences names seq_00 more than once" in capsys.readouterr().err
    from integrations.world.layout import eval_sequences

    with pytest.raises(ValueError, match="--sequences names seq_01 more than once"):
        eval_sequences(tiny_world, ["seq_01", "seq_01"])
    assert eval_sequences(tiny_world, None) == (tiny_world / "test.txt").read_text().split()


def test_a_max_length_beyond_the_longest_sequence_is_said(tiny_world, tmp_path, capsys):
    """The draw caps a clip at the longest training sequence; the cap was silent."""
    o = opts(tiny_world, tmp_path / "r", max_length=500, max_frames=8)
    DeepVOTrainer(o)
    assert "note: --max-length 500 is more than the longest training sequence's 8 frames" in capsys.readouterr().err
    DeepVOTrainer(opts(tiny_world, tmp_path / "r2", max_length=6, max_frames=8))
    assert "--max-length" not in capsys.readouterr().err

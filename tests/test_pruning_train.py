"""Pruning inside the trainer: the schedule, --init, checkpoints, exact resume, export --shrink, bad flags."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

from integrations.sc_depth import export as ex
from integrations.sc_depth.evaluate import load_networks
from integrations.sc_depth.model.networks import DispResNet
from integrations.sc_depth.options import TrainOptions, parse_train
from integrations.sc_depth.pruning import check_prune_options, pattern_ok
from integrations.sc_depth.pruning.shrink import build_networks
from integrations.sc_depth.trainer import Trainer, train

SIZE = (64, 96)


def opts(world: Path, out: Path, **kw) -> TrainOptions:
    base = dict(data=str(world), out=str(out), size=SIZE, batch_size=1, steps=4, checkpoint_every=100,
                val_every=0, min_valid=100, progress=False, max_frames=8, aug="none")
    base.update(kw)
    return TrainOptions(**base)


def read_log(run: Path) -> list[dict]:
    with (run / "log.csv").open() as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def runs(tiny_world, tmp_path_factory) -> dict[str, Path]:
    """A 1-step dense run, and from it (--init) a filter run (1 dense, 2 ADMM, 2 fine-tuning steps) and a pattern run
    (1 ADMM, 1 fine-tuning step)."""
    root = tmp_path_factory.mktemp("prune")
    out = {"world": tiny_world, "dense": root / "dense", "filter": root / "filter", "pattern": root / "pattern"}
    train(opts(tiny_world, out["dense"], steps=1))
    train(opts(tiny_world, out["filter"], steps=5, prune="filter", admm_steps=2, finetune_steps=2, admm_every=1,
               init=str(out["dense"]), val_every=1, val_frames=2))
    train(opts(tiny_world, out["pattern"], steps=2, prune="pattern", admm_steps=1, finetune_steps=1,
               init=str(out["dense"])))
    return out


def test_schedule_is_dense_then_admm_then_finetune_in_the_log(runs):
    rows = read_log(runs["filter"])
    assert [r["step"] for r in rows] == ["1", "2", "3", "4", "5"]
    gaps = [r["admm_gap"] for r in rows]
    assert gaps[0] == "" and gaps[3:] == ["", ""] and all(0 < float(g) < 1.5 for g in gaps[1:3])
    assert float(rows[2]["rho"]) == pytest.approx(1.5 * float(rows[1]["rho"]))  # rho grows at each Z/U update


def test_init_starts_from_the_dense_runs_weights(runs, tiny_world, tmp_path):
    dense = torch.load(runs["dense"] / "last.pt", weights_only=False)["depth_net"]
    t = Trainer(opts(tiny_world, tmp_path / "r", init=str(runs["dense"])))
    assert all(torch.equal(v, dense[k]) for k, v in t.depth_net.state_dict().items())


@pytest.mark.parametrize("method", ["filter", "pattern"])
def test_last_pt_holds_plain_weights_with_zeros_and_the_pruning_state(runs, method):
    ckpt = torch.load(runs[method] / "last.pt", weights_only=False)
    assert set(ckpt["depth_net"]) == set(DispResNet(18).state_dict())  # no weight_orig / weight_mask
    state = ckpt["pruning"]
    assert state["phase"] == "finetune" and len(state["masks"]) == 32 and not state["Z"] and not state["U"]
    report = json.loads((runs[method] / "sparsity.json").read_text())
    assert len(report["layers"]) == 32
    for name, mask in state["masks"].items():
        net, key = name.split(".", 1)
        w = ckpt[f"{net}_net"][f"encoder.encoder.{key}.weight"]
        assert bool((w[~mask] == 0).all()) and bool((w[mask] != 0).all())
        assert report["layers"][name]["sparsity"] == pytest.approx(float((~mask).float().mean()))
        if method == "pattern":
            assert pattern_ok(mask) and report["layers"][name]["sparsity"] == pytest.approx(5 / 9)
        else:
            assert report["layers"][name]["filters_kept"] == w.shape[0] - round(0.556 * w.shape[0])


def test_best_pt_is_only_written_once_pruned(runs):
    best = torch.load(runs["filter"] / "best.pt", weights_only=False)
    assert best["step"] >= 3  # validation ran every step; steps 1-3 were dense / ADMM, hard pruning after step 3
    mask = torch.load(runs["filter"] / "last.pt", weights_only=False)["pruning"]["masks"]["depth.layer1.0.conv1"]
    assert bool((best["depth_net"]["encoder.encoder.layer1.0.conv1.weight"][~mask] == 0).all())


def test_export_shrink_gives_the_masked_networks_outputs(runs, tmp_path):
    small = ex.export(runs["filter"], tmp_path / "small.pt", shrink_filters=True)
    assert small["parameters"]["depth_net"] < 0.6 * sum(p.numel() for p in DispResNet(18).parameters())
    depth, pose, _ = load_networks(runs["filter"] / "last.pt", torch.device("cpu"))
    s_depth, s_pose = build_networks(torch.load(tmp_path / "small.pt", weights_only=False))
    x, y = torch.rand(2, 3, *SIZE), torch.rand(2, 3, *SIZE)
    with torch.no_grad():
        assert torch.allclose(depth(x)[0], s_depth(x)[0], atol=1e-5, rtol=1e-5)
        assert torch.allclose(pose(x, y), s_pose(x, y), atol=1e-5, rtol=1e-6)
    e_depth, _, _ = load_networks(tmp_path / "small.pt", torch.device("cpu"))  # eval --checkpoint FILE reads it
    assert sum(p.numel() for p in e_depth.parameters()) == small["parameters"]["depth_net"]


def test_build_networks_names_an_unknown_encoder_depth(tmp_path):
    for options, said in (({"num_layers": 34}, "num_layers 34, not 18 or 50"), ("x", "'options' entry is a str")):
        with pytest.raises(ValueError, match=said):
            build_networks({"options": options, "depth_net": {}, "pose_net": {}, "channels": {}})


def test_export_without_shrink_is_the_dense_weights_with_zeros(runs, tmp_path, capsys):
    assert ex.main(["--checkpoint", str(runs["pattern"]), "--out", str(tmp_path / "d.pt")]) == 0
    a = torch.load(tmp_path / "d.pt", weights_only=False)["depth_net"]
    b = torch.load(runs["pattern"] / "last.pt", weights_only=False)["depth_net"]
    assert all(torch.equal(a[k], b[k]) for k in b)
    assert ex.main(["--checkpoint", str(runs["pattern"]), "--out", str(tmp_path / "s.pt"), "--shrink"]) == 1
    assert "--shrink needs a filter-pruned run" in capsys.readouterr().err


def _interrupt(monkeypatch, world, run, stops, **kw):
    """Train ``run`` and stop it at each step of ``stops`` in turn (steps 1..stop-1 ran, the last
    checkpoint is at stop-1), resuming after the first."""
    real = Trainer.train_step
    for stop in stops:
        def failing(self, batch, stop=stop):
            if self.step + 1 == stop:
                raise KeyboardInterrupt
            return real(self, batch)

        monkeypatch.setattr(Trainer, "train_step", failing)
        with pytest.raises(KeyboardInterrupt):
            train(opts(world, run, resume=run.exists(), **kw))
    monkeypatch.setattr(Trainer, "train_step", real)


@pytest.mark.parametrize("method", ["filter", "pattern+connectivity"])
def test_masks_and_admm_state_survive_a_resume_exactly(runs, tmp_path, monkeypatch, method):
    """Interrupted in ADMM (after step 1's checkpoint) and in fine-tuning (after step 3's): equal to one run
    (for the pattern methods the library drawn at ADMM's start must come back too)."""
    world = runs["world"]
    kw = dict(steps=4, prune=method, admm_steps=2, finetune_steps=2, admm_every=1, checkpoint_every=1,
              prune_nets=["depth"], init=str(runs["dense"]))
    full, part = tmp_path / "full", tmp_path / "part"
    train(opts(world, full, **kw))
    _interrupt(monkeypatch, world, part, (2, 4), **kw)
    train(opts(world, part, resume=True, **kw))
    a, b = read_log(full), read_log(part)
    assert [r["step"] for r in b] == ["1", "2", "3", "4"]
    assert [(r["loss"], r["admm_gap"]) for r in a] == [(r["loss"], r["admm_gap"]) for r in b]
    ca, cb = (torch.load(r / "last.pt", weights_only=False) for r in (full, part))
    assert all(torch.equal(ca["depth_net"][k], cb["depth_net"][k]) for k in ca["depth_net"])
    assert all(torch.equal(ca["pruning"]["masks"][k], cb["pruning"]["masks"][k]) for k in ca["pruning"]["masks"])
    if method.startswith("pattern"):
        assert torch.equal(ca["pruning"]["library"], cb["pruning"]["library"])


def test_a_resume_with_other_steps_keeps_the_planned_phases(runs, tmp_path, monkeypatch, capsys):
    """Planned (--steps 5): dense steps 1-3, ADMM 4, hard pruning after 4. Stopped after step 1 and
    resumed with --steps 6, ADMM still runs at step 4 and fine-tuning gets 5-6 (before, the phases
    moved to 5 and 6); a --steps that ends the run before its hard pruning is refused."""
    world = runs["world"]
    kw = dict(prune="filter", admm_steps=1, finetune_steps=1, admm_every=1, checkpoint_every=1,
              prune_nets=["depth"], init=str(runs["dense"]))
    run = tmp_path / "run"
    _interrupt(monkeypatch, world, run, (2,), steps=5, **kw)
    with pytest.raises(ValueError, match=r"--steps 3 would end this run before its hard pruning at step 4"):
        train(opts(world, run, resume=True, steps=3, **kw))
    train(opts(world, run, resume=True, steps=6, **kw))
    rows = read_log(run)
    assert [r["step"] for r in rows] == [str(i) for i in range(1, 7)]
    assert [i + 1 for i, r in enumerate(rows) if r["admm_gap"]] == [4]
    assert torch.load(run / "last.pt", weights_only=False)["pruning"]["phase"] == "finetune"
    capsys.readouterr()
    train(opts(world, run, resume=True, steps=3, **kw))  # past its hard pruning: done (was "would end ... before")
    assert "already at step 6 of --steps 3: nothing to train" in capsys.readouterr().err


def test_a_resume_may_end_the_run_before_admm_plus_finetune_steps(runs, tmp_path, monkeypatch, capsys):
    """Planned (--steps 4, from --init): ADMM 1-2, hard pruning after 2, fine-tuning 3-4. Stopped after
    step 2; --steps 3 ends the run after its hard pruning, which the docs allow (it was refused by the
    fresh run's rule --steps >= --admm-steps + --finetune-steps)."""
    kw = dict(prune="filter", admm_steps=2, finetune_steps=2, admm_every=1, checkpoint_every=1,
              prune_nets=["depth"], init=str(runs["dense"]))
    run = tmp_path / "run"
    _interrupt(monkeypatch, runs["world"], run, (3,), steps=4, **kw)
    train(opts(runs["world"], run, resume=True, steps=3, **kw))
    assert [r["step"] for r in read_log(run)] == ["1", "2", "3"]
    assert torch.load(run / "last.pt", weights_only=False)["pruning"]["phase"] == "finetune"
    assert check_prune_options(opts(runs["world"], run, resume=True, steps=3, **kw)) == []
    assert check_prune_options(opts(runs["world"], run, steps=3, **kw))  # a fresh run keeps the rule


def test_a_resume_does_not_need_the_init_run_any_more(runs, tmp_path, monkeypatch):
    import shutil
    source = tmp_path / "dense_copy"
    shutil.copytree(runs["dense"], source)
    kw = dict(steps=3, prune="filter", admm_steps=1, finetune_steps=1, checkpoint_every=1, prune_nets=["depth"],
              init=str(source))
    run = tmp_path / "run"
    _interrupt(monkeypatch, runs["world"], run, (2,), **kw)
    shutil.rmtree(source)
    train(opts(runs["world"], run, resume=True, **kw))  # was: "--init .../dense_copy: no such checkpoint"
    assert [r["step"] for r in read_log(run)] == ["1", "2", "3"]


def test_init_from_a_shrunk_export_is_a_one_line_error(runs, tmp_path):
    ex.export(runs["filter"], tmp_path / "small.pt", shrink_filters=True)
    with pytest.raises(ValueError, match="export --shrink"):  # was a RuntimeError listing size mismatches
        Trainer(opts(runs["world"], tmp_path / "r", init=str(tmp_path / "small.pt")))


@pytest.mark.parametrize("argv, needle", [
    (["--prune", "filter", "--steps", "10", "--admm-steps", "8", "--finetune-steps", "4"],
     "--steps 10 must be >= --admm-steps 8 + --finetune-steps 4 = 12"),
    (["--prune", "filter", "--prune-nets", "depth,flow"], "--prune-nets must list some of depth,pose"),
    (["--prune", "filter", "--prune-nets", "depth,depth"], "--prune-nets must list some of depth,pose"),
    (["--prune", "random"], "invalid choice"),
    (["--prune", "irregular", "--sparsity", "1.2"], "--sparsity must be in [0, 1)"),
    (["--prune", "pattern", "--patterns", "60"], "--patterns must be in 1..56"),
    (["--prune", "pattern+connectivity", "--connectivity", "1"], "--connectivity must be in [0, 1)"),
    (["--init", "/nonexistent/run"], "--init /nonexistent/run: no such checkpoint"),
    (["--admm-steps", "-1"], "--admm-steps must be >= 0"),
    (["--prune", "irregular", "--sparsity", "nan"], "--sparsity must be a finite number, got nan"),
    (["--prune", "pattern+connectivity", "--connectivity", "inf"], "--connectivity must be a finite number"),
])
def test_bad_pruning_flags_exit_with_a_message(tiny_world, tmp_path, capsys, argv, needle):
    with pytest.raises(SystemExit) as e:
        parse_train(["--data", str(tiny_world), "--out", str(tmp_path / "x")] + argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and needle in err
    if "nan" in argv or "inf" in argv:  # named once (NaN was also "must be in [0, 1)")
        assert err.strip().splitlines()[-1].count(argv[-2]) == 1


def test_init_with_another_encoder_is_refused(runs, tiny_world, tmp_path):
    with pytest.raises(ValueError, match="ResNet18 depth encoder, this run has --num-layers 50"):
        Trainer(opts(tiny_world, tmp_path / "r", init=str(runs["dense"]), num_layers=50))


def test_export_help_shows_every_default(capsys):
    from integrations.sc_depth.__main__ import main as cli

    with pytest.raises(SystemExit):
        cli(["export", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--shrink" in text and text.count("default:") + text.count("(required)") >= 3



def _edited_checkpoint(src: Path, dst: Path, edit) -> Path:
    import shutil

    shutil.copytree(src, dst)
    ckpt = torch.load(dst / "last.pt", weights_only=False)
    edit(ckpt)
    torch.save(ckpt, dst / "last.pt")
    return dst


def _wrong_shaped_mask(ckpt: dict) -> None:
    name = next(iter(ckpt["pruning"]["masks"]))
    ckpt["pruning"]["masks"][name] = ckpt["pruning"]["masks"][name][:3]


@pytest.mark.parametrize("edit, needle", [
    (_wrong_shaped_mask, "the masks of"),  # was a raw IndexError from inside apply_masks
    (lambda c: c["pruning"].update(rho="abc"), "rho and gap ('abc'"),  # was a bare "could not convert string"
    (lambda c: c["pruning"].update(phase=[1]), "unknown pruning phase [1]"),
    (lambda c: c["pruning"]["masks"].pop(next(iter(c["pruning"]["masks"]))), "masks lacks the layers"),
])
def test_resume_names_a_damaged_pruning_state(runs, tmp_path, capsys, edit, needle):
    from integrations.sc_depth.__main__ import main as cli

    run = _edited_checkpoint(runs["filter"], tmp_path / "run", edit)
    argv = ["train", "--data", str(runs["world"]), "--out", str(run), "--resume", "--size", "64x96",
            "--batch-size", "1", "--steps", "6", "--checkpoint-every", "100", "--val-every", "1", "--val-frames", "2",
            "--min-valid", "100", "--no-progress", "--max-frames", "8", "--aug", "none", "--prune", "filter",
            "--admm-steps", "2", "--finetune-steps", "2", "--admm-every", "1", "--init", str(runs["dense"])]
    assert cli(argv) == 1
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert str(run / "last.pt") in err and "'pruning' entry" in err and needle in err, err


def test_export_shrink_names_a_wrong_shaped_mask(runs, tmp_path):
    run = _edited_checkpoint(runs["filter"], tmp_path / "run", _wrong_shaped_mask)
    with pytest.raises(ValueError, match=r"last\.pt: its pruning state: the masks of \S+ is \(3, .*: the file is damaged"):
        ex.export(run, tmp_path / "small.pt", shrink_filters=True)


def test_export_of_an_export_file_is_refused_by_name(runs, tmp_path):
    ex.export(runs["filter"], tmp_path / "small.pt", shrink_filters=True)
    with pytest.raises(ValueError, match=r"small\.pt: already an export file"):  # was a load_state_dict traceback
        ex.export(tmp_path / "small.pt", tmp_path / "again.pt")


def test_export_without_shrink_holds_both_networks_step_and_options(runs, tmp_path):
    """The old test compared depth_net only: a dense export with a freshly initialised pose net passed."""
    out = ex.export(runs["pattern"], tmp_path / "d.pt")
    saved = torch.load(tmp_path / "d.pt", weights_only=False)
    ckpt = torch.load(runs["pattern"] / "last.pt", weights_only=False)
    for net in ("depth_net", "pose_net"):
        assert saved[net].keys() == ckpt[net].keys(), net
        assert all(torch.equal(saved[net][k], ckpt[net][k]) for k in ckpt[net]), net
    assert saved["step"] == ckpt["step"] == 2 and saved["options"] == ckpt["options"]
    assert saved["pruning"] == {"method": "pattern", "phase": "finetune"} and saved["channels"] is None
    assert out["channels"] is None

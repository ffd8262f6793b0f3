"""Tests proposed by the mutation review: the training loop and the run files."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

from integrations.sc_depth.options import TrainOptions
from integrations.sc_depth.trainer import train


def _opts(world: Path, out: Path, **kw) -> TrainOptions:
    base = dict(data=str(world), out=str(out), size=(64, 96), batch_size=1, steps=1, checkpoint_every=100,
                val_every=0, min_valid=100, progress=False, max_frames=8, aug="none")
    base.update(kw)
    return TrainOptions(**base)


def test_a_resume_keeps_a_best_pt_of_last_pts_own_step(tiny_world, tmp_path, capsys):
    """best.pt and last.pt both of step 1: only a best.pt from *after* last.pt's step is removed."""
    run = tmp_path / "r"
    train(_opts(tiny_world, run, val_every=1, val_frames=2))
    assert torch.load(run / "best.pt", weights_only=False)["step"] == 1
    train(_opts(tiny_world, run, val_every=1, val_frames=2, resume=True))
    assert "removed" not in capsys.readouterr().err
    assert (run / "best.pt").is_file() and torch.load(run / "best.pt", weights_only=False)["step"] == 1


def test_resume_drops_val_rows_past_the_checkpoint(tiny_world, tmp_path):
    import csv

    run = tmp_path / "r"
    train(_opts(tiny_world, run, steps=2, val_every=1, val_frames=2))
    with (run / "val.csv").open("a", newline="") as f:  # validated at step 3, killed before its checkpoint
        csv.writer(f).writerow([3] + [0.1] * 8)
    train(_opts(tiny_world, run, steps=3, val_every=1, val_frames=2, resume=True))
    with (run / "val.csv").open() as f:
        assert [r["step"] for r in csv.DictReader(f)] == ["1", "2", "3"]  # each validation once


def test_a_run_without_a_dense_phase_trains_its_first_step_under_admm(tiny_world, tmp_path):
    """--admm-steps + --finetune-steps == --steps: step 1 is an ADMM step (penalty, gap and rho logged)."""
    import csv

    run = tmp_path / "r"
    train(_opts(tiny_world, run, steps=3, prune="irregular", admm_steps=2, finetune_steps=1, admm_every=1,
                prune_nets=["depth"]))
    with (run / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [bool(r["admm_gap"]) for r in rows] == [True, True, False]


def test_read_checkpoint_needs_every_key(tmp_path):
    from integrations.sc_depth.runfiles import read_checkpoint

    path = tmp_path / "last.pt"
    torch.save({"depth_net": {}}, path)
    assert read_checkpoint(path, ("depth_net",)) == {"depth_net": {}}
    with pytest.raises(ValueError, match=r"not an SC-Depth run checkpoint \(needs depth_net, pose_net"):
        read_checkpoint(path, ("depth_net", "pose_net"))


def test_resume_refuses_a_checkpoint_of_another_process_count(tiny_world, tmp_path):
    run = tmp_path / "r"
    train(_opts(tiny_world, run))
    ckpt = torch.load(run / "last.pt", weights_only=False)
    ckpt["world_size"] = 2
    torch.save(ckpt, run / "last.pt")
    with pytest.raises(ValueError, match=r"was written by 2 process\(es\), this run has 1"):
        train(_opts(tiny_world, run, steps=2, resume=True))


def test_a_json_file_that_is_not_an_object_is_named_and_not_done(tmp_path):
    from integrations.sc_depth import ablate
    from integrations.sc_depth.runfiles import read_json

    metrics = tmp_path / "run" / "eval" / "metrics.json"
    metrics.parent.mkdir(parents=True)
    metrics.write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"metrics\.json: holds a JSON list, not an object"):
        read_json(metrics)
    assert not ablate.is_done(tmp_path / "run")


def test_a_checkpoint_from_before_the_skip_count_resumes(tiny_world, tmp_path):
    """Checkpoints' ``optional`` entries (here "skips") may be missing from an older last.pt."""
    import csv

    run = tmp_path / "r"
    train(_opts(tiny_world, run))
    ckpt = torch.load(run / "last.pt", weights_only=False)
    del ckpt["skips"]
    torch.save(ckpt, run / "last.pt")
    train(_opts(tiny_world, run, steps=2, resume=True))
    with (run / "log.csv").open() as f:
        assert [r["step"] for r in csv.DictReader(f)] == ["1", "2"]

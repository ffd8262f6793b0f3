"""Tests proposed by the mutation review: export --shrink of hand-built checkpoints, and the step diagnostics."""
from __future__ import annotations

import math

import pytest
import torch

from integrations.sc_depth import export as ex
from integrations.sc_depth.model.networks import DispResNet, PoseResNet
from integrations.sc_depth.pruning import Pruner
from integrations.sc_depth.pruning.shrink import build_networks
from integrations.sc_depth.stats import diagnostics


def _filter_checkpoint(path, nets=("depth",)):
    """A last.pt as a filter-pruned run after its hard pruning writes it, for the nets of --prune-nets."""
    torch.manual_seed(0)
    depth, pose = DispResNet(18), PoseResNet(18)
    pruner = Pruner({k: v for k, v in (("depth", depth), ("pose", pose)) if k in nets}, "filter", steps=0)
    pruner.advance(0)  # hard pruning
    torch.save({"depth_net": depth.state_dict(), "pose_net": pose.state_dict(), "options": {"num_layers": 18},
                "step": 1, "pruning": pruner.state_dict()}, path)
    return path, depth, pose


def test_export_shrink_of_a_depth_only_run(tmp_path):
    """--prune-nets depth: the masks name the depth net's layers only, and the export shrinks it alone."""
    ckpt, depth, pose = _filter_checkpoint(tmp_path / "last.pt", nets=("depth",))
    out = ex.export(ckpt, tmp_path / "small.pt", shrink_filters=True)  # was "masks lacks the layers ['pose...']"
    assert set(out["channels"]) == {"depth"}
    s_depth, s_pose = build_networks(torch.load(tmp_path / "small.pt", weights_only=False))
    assert sum(p.numel() for p in s_depth.parameters()) < sum(p.numel() for p in depth.parameters())
    assert sum(p.numel() for p in s_pose.parameters()) == sum(p.numel() for p in pose.parameters())


def test_export_shrink_refuses_a_pruning_state_without_masks(tmp_path):
    ckpt, _, _ = _filter_checkpoint(tmp_path / "last.pt")
    c = torch.load(ckpt, weights_only=False)
    c["pruning"]["masks"] = {}
    torch.save(c, ckpt)
    with pytest.raises(ValueError, match="has no masks: the file is damaged"):  # not a dense "shrunk" export
        ex.export(ckpt, tmp_path / "small.pt", shrink_filters=True)
    assert not (tmp_path / "small.pt").exists()


@pytest.mark.parametrize("shrink_filters", [False, True])
def test_export_names_a_pruning_entry_that_is_not_a_dict(tmp_path, shrink_filters):
    ckpt, _, _ = _filter_checkpoint(tmp_path / "last.pt")
    c = torch.load(ckpt, weights_only=False)
    c["pruning"] = ["filter", "finetune"]
    torch.save(c, ckpt)
    with pytest.raises(ValueError, match=r"last\.pt: its 'pruning' entry is a list"):  # not an AttributeError
        ex.export(ckpt, tmp_path / "e.pt", shrink_filters=shrink_filters)


def test_diagnostics_read_the_forward_motion_from_the_frame_order():
    """Refs (t-1, t+1) of a camera moving forward: tz(t -> t-1) > 0 > tz(t -> t+1)."""
    def pose(tz):
        return torch.tensor([[0.0, 0.0, tz, 0.0, 0.0, 0.0]] * 2)

    depth = torch.tensor([1.0, 2, 3, 4, 5, 6, 7, 8, 100]).view(1, 1, 3, 3)
    t_norm, t_fwd, t_blind, d_min, d_med, d_max = diagnostics(depth, [pose(0.3), pose(-0.1)])
    assert float(t_norm) == pytest.approx(0.2)  # mean of |t| over refs and batch
    assert float(t_fwd) == pytest.approx(0.2)  # (0.3 - (-0.1)) / 2 > 0: moving forward
    assert float(t_blind) == pytest.approx(0.1)  # (0.3 + (-0.1)) / 2
    assert (float(d_min), float(d_med), float(d_max)) == (1.0, 5.0, 100.0)  # the median, not the mean 15.1
    one = diagnostics(depth, [pose(0.3)])
    assert math.isnan(float(one[1])) and math.isnan(float(one[2]))


def test_step_stats_are_in_the_order_of_their_names():
    from integrations.sc_depth.stats import STEP_STATS, step_stats

    terms = {"photo": torch.tensor(0.1), "smooth": torch.tensor(0.2), "geometry": torch.tensor(0.3),
             "photo_frac": torch.tensor(0.4), "auto_frac": torch.tensor(0.6)}
    valid = torch.tensor([True, True, True, False]).view(1, 1, 2, 2)
    pose = torch.tensor([[0.0, 0.0, 0.3, 0.0, 0.0, 0.0]])
    row = dict(zip(STEP_STATS, step_stats(torch.tensor(1.5), terms, valid, torch.ones(1, 1, 2, 2),
                                          [pose, -pose]).tolist()))
    assert row["loss"] == pytest.approx(1.5) and row["valid_frac"] == pytest.approx(0.75)
    assert row["photo_frac"] == pytest.approx(0.4) and row["auto_frac"] == pytest.approx(0.6)
    assert (row["photo"], row["smooth"], row["geometry"]) == pytest.approx((0.1, 0.2, 0.3))


def test_trapped_compares_with_the_mean_translation(tmp_path):
    """|mean t_fwd| = 0.0015 against a tenth of mean t_norm (0.01): not trapped (a tenth of the largest
    t_norm, 0.0019, would call it trapped)."""
    from integrations.sc_depth.stats import trapped

    rows = [(0.001, 0.0015), (0.019, 0.0015)] * 30
    log = tmp_path / "log.csv"
    log.write_text("step,t_norm,t_fwd\n" + "".join(f"{i},{n},{f}\n" for i, (n, f) in enumerate(rows, 1)))
    assert trapped(log) is False

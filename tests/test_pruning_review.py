"""Tests proposed by the mutation review: pruning (projections, ADMM, shrink, options)."""
from __future__ import annotations

import copy
import math

import pytest
import torch

from integrations.sc_depth.model.networks import DispResNet, PoseResNet
from integrations.sc_depth.options import TrainOptions
from integrations.sc_depth.pruning import (
    Pruner,
    admm_interval,
    build_pruner,
    check_prune_options,
    pattern_library,
    pattern_mask,
    pattern_ok,
)
from integrations.sc_depth.pruning.shrink import kept_channels, shrink


def test_connectivity_removes_round_c_kernels():
    """round(c * out * in) kernels go (docs/pruning.md): 9 kernels at c = 0.3 -> round(2.7) = 3, not 2."""
    w = torch.randn(3, 3, 3, 3, generator=torch.Generator().manual_seed(0))
    m = pattern_mask(w, pattern_library([w], 4), connectivity=0.3)
    assert int((~m.flatten(2).any(-1)).sum()) == 3


def test_pattern_ok_needs_the_centre():
    mask = torch.zeros(1, 1, 3, 3, dtype=torch.bool)
    mask.view(9)[[0, 1, 2, 3]] = True  # 4 entries, no centre
    assert not pattern_ok(mask)
    mask.view(9)[[0, 1, 2, 4]] = True
    mask.view(9)[3] = False
    assert pattern_ok(mask)


def test_the_penalty_uses_the_grown_rho():
    torch.manual_seed(0)
    pruner = Pruner({"pose": PoseResNet(18)}, "irregular", steps=10, admm_steps=10, finetune_steps=0, rho=0.2,
                    rho_growth=1.5, admm_every=1)
    pruner.layers = pruner.layers[:2]
    pruner.advance(0)
    with torch.no_grad():
        for ly in pruner.layers:
            ly.conv.weight.add_(0.01)
    pruner.after_step(1)  # a Z/U update: rho 0.2 -> 0.3
    assert pruner.rho == pytest.approx(0.3)
    w = {ly.name: ly.conv.weight.detach() for ly in pruner.layers}
    expected = 0.5 * 0.3 * sum((w[k] - pruner.Z[k] + pruner.U[k]).pow(2).sum() for k in w)
    assert torch.allclose(pruner.penalty(), expected)


def test_admm_gap_is_the_relative_frobenius_norm():
    torch.manual_seed(0)
    pruner = Pruner({"pose": PoseResNet(18)}, "filter", steps=4, admm_steps=4, finetune_steps=0, sparsity=0.5)
    pruner.layers = pruner.layers[:3]
    pruner.advance(0)
    num = sum(float((ly.conv.weight.detach() - pruner.Z[ly.name]).pow(2).sum()) for ly in pruner.layers)
    den = sum(float(ly.conv.weight.detach().pow(2).sum()) for ly in pruner.layers)
    assert pruner.admm_gap() == pytest.approx(math.sqrt(num / den), rel=1e-6)  # ~0.6 here, not its square ~0.36


def test_default_admm_interval_is_an_eighth_of_admm():
    assert admm_interval(0, 80) == 10 and admm_interval(0, 7) == 1 and admm_interval(3, 80) == 3
    assert Pruner({"pose": PoseResNet(18)}, "irregular", steps=80, admm_steps=80).every == 10


def test_a_resume_may_end_the_run_exactly_at_its_hard_pruning():
    """--steps equal to the hard pruning's step is what the refusal itself says is allowed (">= N")."""
    torch.manual_seed(0)
    net = PoseResNet(18)
    a = Pruner({"pose": net}, "irregular", steps=10, admm_steps=4, finetune_steps=2, admm_every=1)
    a.layers = a.layers[:1]
    for step in range(6):  # ADMM from step 4
        a.advance(step)
    assert a.phase == "admm" and a.finetune_start == 8
    b = Pruner({"pose": net}, "irregular", steps=8, admm_steps=4, finetune_steps=2, admm_every=1, resume=True)
    b.layers = b.layers[:1]
    b.load_state_dict(a.state_dict())  # was: "--steps 8 would end this run before its hard pruning at step 8"
    assert b.finetune_start == 8
    c = Pruner({"pose": net}, "irregular", steps=7, admm_steps=4, finetune_steps=2, admm_every=1, resume=True)
    c.layers = c.layers[:1]
    with pytest.raises(ValueError, match="--steps 7 would end this run before its hard pruning at step 8"):
        c.load_state_dict(a.state_dict())


def test_patterns_over_56_are_refused_up_front():
    for n, bad in ((56, False), (57, True), (0, True)):
        problems = check_prune_options(TrainOptions(data="d", out="o", prune="pattern", patterns=n, steps=10))
        assert any("--patterns must be in 1..56" in p for p in problems) == bad, (n, problems)


def test_prune_nets_depth_leaves_the_pose_net_dense():
    torch.manual_seed(0)
    nets = {"depth": DispResNet(18), "pose": PoseResNet(18)}
    opts = TrainOptions(data="d", out="o", prune="filter", prune_nets=["depth"], steps=3, admm_steps=1,
                        finetune_steps=1)
    pruner = build_pruner(opts, nets, None, None, writer=False)
    assert pruner.layers and all(ly.name.startswith("depth.") for ly in pruner.layers)


def test_shrink_keeps_the_networks_eval_mode():
    """shrink() in place on an eval-mode network: the new blocks must not fall back to train mode
    (their BatchNorms would use the batch's statistics)."""
    torch.manual_seed(0)
    net = PoseResNet(18).double()
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            with torch.no_grad():
                m.weight.uniform_(0.5, 1.5), m.bias.uniform_(-0.5, 0.5)
                m.running_mean.uniform_(-0.2, 0.2), m.running_var.uniform_(0.5, 2.0)
    pruner = Pruner({"pose": net}, "filter", steps=0)
    pruner.advance(0)  # hard pruning: masks, weights and BatchNorm entries zeroed
    net.eval()
    small = shrink(copy.deepcopy(net), kept_channels(pruner.masks)["pose"])
    assert not any(m.training for m in small.modules())
    x, y = torch.rand(2, 3, 64, 96, dtype=torch.float64), torch.rand(2, 3, 64, 96, dtype=torch.float64)
    with torch.no_grad():
        assert torch.allclose(net(x, y), small(x, y), atol=1e-10)

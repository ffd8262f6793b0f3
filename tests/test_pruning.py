"""Pruning's projections, ADMM and masks, on small layers (integrations/sc_depth/pruning)."""
from __future__ import annotations

import copy
import math

import pytest
import torch

from integrations.sc_depth.model.networks import DispResNet, PoseResNet
from integrations.sc_depth.pruning import Pruner, filter_mask, irregular_mask, pattern_library, pattern_mask, pattern_ok, prunable_layers
from integrations.sc_depth.pruning.projections import all_patterns, project_mask
from integrations.sc_depth.pruning.shrink import kept_channels, shrink


def _w(*shape, seed=0):
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed))


def _nets(seed=0):
    torch.manual_seed(seed)
    return {"depth": DispResNet(18), "pose": PoseResNet(18)}


def test_the_pruned_layers_are_the_16_block_3x3_convs_of_each_resnet18():
    layers = prunable_layers(_nets())
    assert len(layers) == 32 and all(ly.conv.kernel_size == (3, 3) for ly in layers)
    assert sum(ly.name.startswith("depth.") for ly in layers) == 16
    assert "depth.layer1.0.conv1" in {ly.name for ly in layers} and "pose.layer4.1.conv2" in {ly.name for ly in layers}
    r50 = prunable_layers({"depth": DispResNet(50)})
    assert len(r50) == 16 and all(ly.slot == "conv2" for ly in r50)


@pytest.mark.parametrize("shape, s", [((64, 64, 3, 3), 0.556), ((13, 7, 3, 3), 0.3), ((8, 3, 1, 1), 0.9)])
def test_irregular_has_the_exact_sparsity_and_keeps_the_largest(shape, s):
    w = _w(*shape)
    m = irregular_mask(w, s)
    assert int((~m).sum()) == round(s * w.numel())
    assert w[m].abs().min() >= w[~m].abs().max()


def test_irregular_is_exact_with_ties():
    w = torch.ones(4, 4, 3, 3)
    m = irregular_mask(w, 0.5).flatten()
    assert int((~m).sum()) == 72
    assert bool(m[:72].all()) and not bool(m[72:].any())  # ties at the threshold keep the lower index
    f = filter_mask(torch.ones(10, 2, 3, 3), 0.5)
    assert f.flatten(1).any(1).tolist() == [True] * 5 + [False] * 5


@pytest.mark.parametrize("out, s", [(64, 0.556), (10, 0.5), (7, 0.3)])
def test_filter_removes_exactly_round_s_out_filters_of_smallest_norm(out, s):
    w = _w(out, 5, 3, 3)
    m = filter_mask(w, s)
    keep = m.flatten(1).any(1)
    assert bool((m.flatten(1).all(1) == keep).all())  # whole filters
    assert int((~keep).sum()) == round(s * out)
    norms = w.flatten(1).norm(dim=1)
    assert norms[keep].min() >= norms[~keep].max()


def test_pattern_library_patterns_have_4_entries_with_the_centre():
    lib = pattern_library([_w(32, 16, 3, 3), _w(16, 8, 3, 3, seed=1)], 8)
    assert lib.shape == (8, 9) and bool((lib.sum(1) == 4).all()) and bool(lib[:, 4].all())
    assert len({tuple(r.tolist()) for r in lib}) == 8
    assert len(all_patterns()) == 56


def test_pattern_library_is_the_most_frequent_centre_plus_top3():
    w = torch.zeros(10, 1, 3, 3)
    w.view(10, 9)[:, [0, 1, 2]] = 1.0  # every kernel: top-3 off-centre entries are the first row
    w.view(10, 9)[:3, [0, 1, 2]] = 0.0
    w.view(10, 9)[:3, [6, 7, 8]] = 1.0  # three kernels use the last row
    lib = pattern_library([w], 2)
    assert lib[0].nonzero().flatten().tolist() == [0, 1, 2, 4]
    assert lib[1].nonzero().flatten().tolist() == [4, 6, 7, 8]


def test_every_pattern_kernel_has_exactly_4_nonzeros_with_the_centre():
    w = _w(64, 32, 3, 3)
    lib = pattern_library([w], 8)
    m = pattern_mask(w, lib)
    assert pattern_ok(m) and bool((m.flatten(2).sum(-1) == 4).all()) and bool(m[:, :, 1, 1].all())
    assert math.isclose(1 - m.float().mean().item(), 5 / 9, abs_tol=1e-6)
    pruned = w * m
    assert bool(((pruned != 0).flatten(2).sum(-1) == 4).all())
    # the chosen pattern keeps the most energy among the library's
    e = w.flatten(2).pow(2)
    kept = (e * m.flatten(2)).sum(-1)
    assert bool((kept[..., None] >= (e[..., None, :] * lib).sum(-1) - 1e-6).all())


def test_connectivity_removes_the_weakest_kernels_and_keeps_patterns():
    w = _w(16, 16, 3, 3)
    lib = pattern_library([w], 4)
    m = pattern_mask(w, lib, connectivity=0.25)
    removed = ~m.flatten(2).any(-1)
    assert int(removed.sum()) == 64 and pattern_ok(m)
    best = (w.flatten(2).pow(2)[..., None, :] * lib).sum(-1).max(-1).values
    assert best[~removed].min() >= best[removed].max()


def test_errors_name_the_problem():
    with pytest.raises(ValueError, match="3x3"):
        pattern_mask(_w(4, 4, 1, 1), all_patterns()[:2])
    with pytest.raises(ValueError, match="1..56"):
        pattern_library([_w(4, 4, 3, 3)], 57)
    with pytest.raises(ValueError, match="--steps 10 must be >= --admm-steps 8 \\+ --finetune-steps 4"):
        Pruner(_nets(), "filter", steps=10, admm_steps=8, finetune_steps=4)
    with pytest.raises(ValueError, match="--prune must be one of"):
        Pruner(_nets(), "random")


def _admm_gaps(method: str, steps: int = 120) -> list[float]:
    """A small problem: two 3x3 convs of a ResNet, a weak pull towards their dense values, ADMM with Adam."""
    torch.manual_seed(0)
    net = PoseResNet(18)
    layers = prunable_layers({"pose": net})[:2]
    targets = {ly.name: ly.conv.weight.detach().clone() for ly in layers}
    opt = torch.optim.Adam([ly.conv.weight for ly in layers], lr=3e-3)
    pruner = Pruner({"pose": net}, method, steps=steps, admm_steps=steps, finetune_steps=0, rho=0.05,
                    rho_growth=1.5, admm_every=10, optimizer=opt)
    pruner.layers = layers  # only the two layers of the problem
    pruner.advance(0)
    gaps = [pruner.admm_gap()]
    for step in range(1, steps):
        task = 0.01 * sum((ly.conv.weight - targets[ly.name]).pow(2).sum() for ly in layers)
        opt.zero_grad()
        (task + pruner.penalty()).backward()
        opt.step()
        pruner.after_step(step)
        gaps.append(pruner.admm_gap())
    return gaps


@pytest.mark.parametrize("method", ["irregular", "filter", "pattern", "pattern+connectivity"])
def test_admm_drives_the_gap_down(method):
    gaps = _admm_gaps(method)
    assert gaps[-1] < 0.3 * gaps[0], gaps[::10]


def test_admm_penalty_is_squared_and_duals_are_updated():
    torch.manual_seed(0)
    net = PoseResNet(18)
    pruner = Pruner({"pose": net}, "irregular", steps=10, admm_steps=10, finetune_steps=0, rho=0.2, admm_every=1)
    pruner.advance(0)
    w = {ly.name: ly.conv.weight.detach() for ly in pruner.layers}
    expected = 0.1 * sum((w[k] - pruner.Z[k] + pruner.U[k]).pow(2).sum() for k in w)
    assert torch.allclose(pruner.penalty(), expected)
    assert all(float(u.abs().sum()) == 0 for u in pruner.U.values())
    with torch.no_grad():
        for ly in pruner.layers:
            ly.conv.weight.add_(0.01)
    pruner.after_step(1)
    assert all(float(u.abs().sum()) > 0 for u in pruner.U.values())  # U += W - Z, kept in the pruner
    assert pruner.rho == pytest.approx(0.2 * 1.5)


@pytest.mark.parametrize("method", ["irregular", "filter", "pattern+connectivity"])
def test_one_z_u_update_is_eq_3_13_and_3_14_with_the_rescaled_dual(method):
    """With a known non-zero U: Z = Proj(W + U) (not Proj(W)), U = (U + W - Z) / growth, rho *= growth."""
    torch.manual_seed(1)
    net = PoseResNet(18)
    pruner = Pruner({"pose": net}, method, steps=10, admm_steps=10, finetune_steps=0, rho=0.2, rho_growth=1.5,
                    admm_every=1, sparsity=0.5)
    pruner.layers = pruner.layers[:2]
    pruner.advance(0)
    u0 = {ly.name: 0.05 * torch.randn_like(ly.conv.weight) for ly in pruner.layers}
    for k, u in u0.items():
        pruner.U[k].copy_(u)
    w = {ly.name: ly.conv.weight.detach().clone() for ly in pruner.layers}
    pruner.after_step(1)
    for k in w:
        v = w[k] + u0[k]
        z = v * project_mask(method, v, 0.5, pruner.library, pruner.connectivity)
        assert torch.equal(pruner.Z[k], z)
        assert not torch.equal(z, w[k] * project_mask(method, w[k], 0.5, pruner.library, pruner.connectivity))
        assert torch.allclose(pruner.U[k], (u0[k] + w[k] - z) / 1.5, atol=1e-7)
    assert pruner.rho == pytest.approx(0.3)


@pytest.mark.parametrize("method", ["irregular", "filter", "pattern", "pattern+connectivity"])
@pytest.mark.parametrize("make_opt", [lambda p: torch.optim.Adam(p, lr=1e-2, weight_decay=0.1),
                                      lambda p: torch.optim.AdamW(p, lr=1e-2, weight_decay=0.1, amsgrad=True)])
def test_masks_survive_adam_with_weight_decay(method, make_opt):
    torch.manual_seed(0)
    net = PoseResNet(18)
    opt = make_opt(list(net.parameters()))
    pruner = Pruner({"pose": net}, method, steps=5, admm_steps=0, finetune_steps=5, optimizer=opt)
    pruner.layers = pruner.layers[:2] + pruner.layers[-1:]  # 64 and 512 channels: enough, and fast
    pruner.advance(0)
    zero = {ly.name: ly.conv.weight.detach() == 0 for ly in pruner.layers}
    for step in range(1, 5):  # a loss whose gradient pulls every pruned weight and BatchNorm entry away from 0
        opt.zero_grad()
        sum((ly.conv.weight - 1).square().sum() + (ly.bn.weight - 2).square().sum() + (ly.bn.bias - 2).square().sum()
            for ly in pruner.layers).backward()
        opt.step()
        pruner.after_step(step)
        for ly in pruner.layers:
            w = ly.conv.weight.detach()
            assert bool((w[zero[ly.name]] == 0).all()) and bool((w[~zero[ly.name]] != 0).all())
            state = opt.state[ly.conv.weight]
            assert all(bool((v[zero[ly.name]] == 0).all()) for v in state.values() if torch.is_tensor(v) and v.dim())
    if method == "filter":
        for ly in pruner.layers:
            keep = pruner.masks[ly.name].flatten(1).any(1)
            assert bool((ly.bn.weight[~keep] == 0).all()) and bool((ly.bn.bias[~keep] == 0).all())


@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-10), (torch.float32, 1e-5)])
def test_shrunk_filter_net_gives_the_masked_nets_outputs(dtype, tol):
    torch.manual_seed(0)
    nets = {"depth": DispResNet(18).to(dtype), "pose": PoseResNet(18).to(dtype)}
    for net in nets.values():  # fresh BatchNorms (1, 0, 0, 1) would zero a removed channel without any masking
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                with torch.no_grad():
                    m.weight.uniform_(0.5, 1.5), m.bias.uniform_(-0.5, 0.5)
                    m.running_mean.uniform_(-0.2, 0.2), m.running_var.uniform_(0.5, 2.0)
    pruner = Pruner(nets, "filter", steps=0, admm_steps=0, finetune_steps=0)
    pruner.advance(0)
    small = {k: copy.deepcopy(n) for k, n in nets.items()}
    for k, kept in kept_channels(pruner.masks).items():
        shrink(small[k], kept)
    x, y = torch.rand(2, 3, 64, 96, dtype=dtype), torch.rand(2, 3, 64, 96, dtype=dtype)
    for mode in ("eval", "train"):
        with torch.no_grad():
            for n in (*nets.values(), *small.values()):
                getattr(n, mode)()
            a, b = nets["depth"](x), small["depth"](x)
            assert all(torch.allclose(u, v, atol=tol, rtol=tol) for u, v in zip(a, b))
            assert torch.allclose(nets["pose"](x, y), small["pose"](x, y), atol=tol, rtol=tol)
    count = lambda n: sum(p.numel() for p in n.encoder.parameters())  # noqa: E731
    assert count(small["depth"]) < 0.5 * count(nets["depth"])


@pytest.mark.parametrize("connectivity", [0.0, 0.25])
def test_library_use_counts_every_kept_kernel_once(connectivity):
    net = PoseResNet(18)
    pruner = Pruner({"pose": net}, "pattern+connectivity" if connectivity else "pattern", patterns=4,
                    connectivity=connectivity)
    pruner.hard_prune()
    report = pruner.report()
    kernels = sum(ly.conv.weight[:, :, 0, 0].numel() for ly in pruner.layers)
    removed = sum(entry["kernels_removed"] for entry in report["layers"].values())
    assert len(report["library_use"]) == 4 and min(report["library_use"]) >= 0
    assert sum(report["library_use"]) == kernels - removed
    assert (removed > 0) == (connectivity > 0)


def test_plot_pruning_draws_sparsity_gap_and_library(tmp_path):
    import json

    from integrations.sc_depth.plots import plot_pruning

    runs = {}
    for method in ("filter", "pattern"):
        run = tmp_path / method
        run.mkdir()
        pruner = Pruner({"depth": DispResNet(18)}, method, out=run)
        pruner.hard_prune()  # writes sparsity.json
        (run / "log.csv").write_text("step,admm_gap,rho\n1,,\n2,0.5,0.01\n3,0.25,0.015\n4,,\n")
        runs[method] = run
    (tmp_path / "dense").mkdir()
    runs["dense"] = tmp_path / "dense"  # no sparsity.json, no log: left out
    from integrations.sc_depth.plots import _admm_gaps

    assert _admm_gaps(runs["filter"] / "log.csv") == ([2, 3], [0.5, 0.25])  # the gap panel's points: ADMM rows only
    assert _admm_gaps(runs["dense"] / "log.csv") == ([], [])
    out = plot_pruning(tmp_path / "fig" / "pruning.png", runs, title="t")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((runs["pattern"] / "sparsity.json").read_text())["library_use"]
    with pytest.raises(ValueError, match="sparsity.json"):
        plot_pruning(tmp_path / "x.png", {"dense": runs["dense"]})


def test_z_u_updates_are_counted_from_the_start_of_admm():
    """ADMM from step 3 (10 steps, 6 of ADMM, 1 of fine-tuning), a Z/U update every 2 steps: rho grows
    at steps 5 and 7 (counted from step 0 they would fall at 4, 6 and 8)."""
    from integrations.sc_depth.model.networks import PoseResNet
    from integrations.sc_depth.pruning import Pruner

    torch.manual_seed(0)
    pruner = Pruner({"pose": PoseResNet(18)}, "irregular", steps=10, admm_steps=6, finetune_steps=1, admm_every=2,
                    rho=1.0, rho_growth=2.0)
    pruner.layers = pruner.layers[:1]
    grew, rho = [], None
    for step in range(10):
        pruner.advance(step)
        if pruner.phase == "admm" and rho is not None and pruner.rho != rho:
            grew.append(step)
        rho = pruner.rho if pruner.phase == "admm" else None
    assert grew == [5, 7]


def test_filter_pruning_keeps_at_least_one_filter():
    from integrations.sc_depth.pruning import filter_mask

    assert filter_mask(torch.randn(1, 3, 3, 3), 0.556).any()


def test_a_shrunk_resnet50_depth_net_gives_the_masked_nets_outputs():
    """--num-layers 50: the bottlenecks' 3x3 conv2 lose filters, and conv2's BatchNorm and conv3's
    inputs shrink with them (no test built a shrunk bottleneck before)."""
    from integrations.sc_depth.pruning.shrink import ShrunkBottleneck

    torch.manual_seed(0)
    net = DispResNet(50).double()
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            with torch.no_grad():
                m.weight.uniform_(0.5, 1.5), m.bias.uniform_(-0.5, 0.5)
                m.running_mean.uniform_(-0.2, 0.2), m.running_var.uniform_(0.5, 2.0)
    pruner = Pruner({"depth": net}, "filter", steps=0, admm_steps=0, finetune_steps=0)
    pruner.advance(0)
    small = copy.deepcopy(net)
    shrink(small, kept_channels(pruner.masks)["depth"])
    assert sum(isinstance(m, ShrunkBottleneck) for m in small.modules()) == 16
    x = torch.rand(1, 3, 64, 96, dtype=torch.float64)
    with torch.no_grad():
        net.eval(), small.eval()
        assert all(torch.allclose(u, v, atol=1e-10, rtol=1e-10) for u, v in zip(net(x), small(x)))
    count = lambda n: sum(p.numel() for p in n.encoder.parameters())  # noqa: E731
    assert count(small) < count(net)

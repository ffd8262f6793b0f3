"""Tests of integrations.sc_depth.model.networks / resnet: torchvision key parity, pretrained loading, outputs."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from integrations.sc_depth.model.losses import total_loss
from integrations.sc_depth.model.networks import (
    DepthDecoder,
    DispResNet,
    PoseResNet,
    ResNetEncoder,
    load_pretrained,
    normalize_image,
    resnet18,
    resnet50,
)

# ---------------------------------------------------------------- torchvision parity

def _bn(prefix: str, c: int) -> list[tuple[str, tuple[int, ...]]]:
    return [(f"{prefix}.weight", (c,)), (f"{prefix}.bias", (c,)), (f"{prefix}.running_mean", (c,)),
            (f"{prefix}.running_var", (c,)), (f"{prefix}.num_batches_tracked", ())]


def _torchvision_resnet18_state() -> list[tuple[str, tuple[int, ...]]]:
    """torchvision.models.resnet18().state_dict() key order and shapes, from its published architecture."""
    keys = [("conv1.weight", (64, 3, 7, 7))] + _bn("bn1", 64)
    in_ch = 64
    for stage, planes in enumerate([64, 128, 256, 512], start=1):
        for blk in range(2):
            p, cin = f"layer{stage}.{blk}", in_ch if blk == 0 else planes
            keys += [(f"{p}.conv1.weight", (planes, cin, 3, 3))] + _bn(f"{p}.bn1", planes)
            keys += [(f"{p}.conv2.weight", (planes, planes, 3, 3))] + _bn(f"{p}.bn2", planes)
            if blk == 0 and stage > 1:
                keys += [(f"{p}.downsample.0.weight", (planes, in_ch, 1, 1))] + _bn(f"{p}.downsample.1", planes)
        in_ch = planes
    return keys + [("fc.weight", (1000, 512)), ("fc.bias", (1000,))]


def test_resnet18_state_dict_matches_torchvision_names_order_and_shapes():
    got = [(k, tuple(v.shape)) for k, v in resnet18().state_dict().items()]
    assert got == _torchvision_resnet18_state()
    assert len(got) == 122 and len(list(resnet18().parameters())) == 62


def test_parameter_counts_match_torchvision():
    assert sum(p.numel() for p in resnet18().parameters()) == 11_689_512
    assert sum(p.numel() for p in resnet50().parameters()) == 25_557_032


def test_resnet50_layout_is_torchvision_v1_5():
    net = resnet50()
    sd = net.state_dict()
    assert len(list(net.parameters())) == 161
    assert sd["layer1.0.downsample.0.weight"].shape == (256, 64, 1, 1)  # stride-1 downsample in layer1
    assert sd["layer1.0.conv3.weight"].shape == (256, 64, 1, 1)
    assert sd["layer4.2.conv3.weight"].shape == (2048, 512, 1, 1)
    assert sd["fc.weight"].shape == (1000, 2048)
    assert net.layer2[0].conv2.stride == (2, 2) and net.layer2[0].conv1.stride == (1, 1)  # stride on the 3x3
    assert "layer1.1.downsample.0.weight" not in sd


def test_init_is_torchvision_kaiming_fan_out():
    w = resnet18().layer3[0].conv2.weight  # 256 out channels, 3x3: fan_out = 256 * 9
    assert w.std().item() == pytest.approx((2.0 / (256 * 9)) ** 0.5, rel=0.05)
    assert torch.equal(resnet18().bn1.weight, torch.ones(64))


@pytest.mark.parametrize("num_layers, channels", [(18, (64, 64, 128, 256, 512)), (50, (64, 256, 512, 1024, 2048))])
def test_encoder_features(num_layers, channels):
    enc = ResNetEncoder(num_layers).eval()
    assert enc.num_ch_enc == channels
    with torch.no_grad():
        feats = enc(torch.rand(1, 3, 64, 96))
    assert [tuple(f.shape) for f in feats] == [(1, c, 64 // 2 ** (k + 1), 96 // 2 ** (k + 1)) for k, c in enumerate(channels)]


def test_bad_num_layers_is_a_value_error():
    with pytest.raises(ValueError, match="num_layers"):
        ResNetEncoder(34)


# ---------------------------------------------------------------- pretrained loading

def _imagenet_file(tmp_path, net=None, drop_batches_tracked=True, name="resnet18.pth"):
    net = net or resnet18()
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):  # make buffers distinguishable from a fresh init
                m.running_mean.uniform_(-1, 1)
                m.running_var.uniform_(0.5, 2)
                m.weight.uniform_(0.5, 1.5)
    sd = net.state_dict()
    if drop_batches_tracked:  # older torchvision files have no num_batches_tracked
        sd = {k: v for k, v in sd.items() if not k.endswith("num_batches_tracked")}
    path = tmp_path / name
    torch.save(sd, path)
    return path, sd


def test_load_pretrained_round_trip_into_depth_net(tmp_path):
    path, sd = _imagenet_file(tmp_path)
    sd["fc.weight"] = torch.zeros(10, 512)  # a different head is ignored
    sd["fc.bias"] = torch.zeros(10)
    torch.save(sd, path)
    net = DispResNet(18, pretrained=str(path))
    got = net.encoder.encoder.state_dict()
    for k, v in sd.items():
        if not k.startswith("fc."):
            assert torch.equal(got[k], v), k
    assert got["fc.weight"].shape == (1000, 512)


def test_load_pretrained_pose_net_repeats_and_halves_conv1(tmp_path):
    path, sd = _imagenet_file(tmp_path, drop_batches_tracked=False)
    net = PoseResNet(18, pretrained=path)
    enc = net.encoder.encoder
    torch.testing.assert_close(enc.conv1.weight, torch.cat([sd["conv1.weight"]] * 2, 1) / 2)
    assert torch.equal(enc.layer4[1].conv2.weight, sd["layer4.1.conv2.weight"])
    single = resnet18()
    load_pretrained(single, path)
    x = torch.rand(1, 3, 32, 32)
    torch.testing.assert_close(enc.conv1(torch.cat([x, x], 1)), single.conv1(x), rtol=1e-5, atol=1e-5)


def test_load_pretrained_accepts_encoder_and_leaves_decoder(tmp_path):
    path, sd = _imagenet_file(tmp_path)
    net = DispResNet(18)
    before = {k: v.clone() for k, v in net.decoder.state_dict().items()}
    load_pretrained(net.encoder, path)
    assert torch.equal(net.encoder.encoder.conv1.weight, sd["conv1.weight"])
    assert all(torch.equal(v, before[k]) for k, v in net.decoder.state_dict().items())


def test_load_pretrained_missing_file_names_the_path(tmp_path):
    path = tmp_path / "nope.pth"
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        DispResNet(18, pretrained=str(path))


def test_load_pretrained_missing_key_is_an_error(tmp_path):
    path, sd = _imagenet_file(tmp_path)
    del sd["layer3.1.bn2.weight"]
    torch.save(sd, path)
    with pytest.raises(ValueError, match=r"resnet18\.pth.*layer3\.1\.bn2\.weight"):
        load_pretrained(DispResNet(18), path)


def test_load_pretrained_unexpected_key_is_an_error(tmp_path):
    path, sd = _imagenet_file(tmp_path)
    sd["layer5.0.conv1.weight"] = torch.zeros(1)
    torch.save(sd, path)
    with pytest.raises(ValueError, match="unexpected.*layer5"):
        load_pretrained(ResNetEncoder(18), path)


def test_load_pretrained_wrong_architecture_is_an_error(tmp_path):
    path, _ = _imagenet_file(tmp_path, resnet50(), name="r50.pth")
    with pytest.raises(ValueError, match="r50.pth"):
        load_pretrained(DispResNet(18), path)


def test_load_pretrained_rejects_non_state_dict(tmp_path):
    path = tmp_path / "list.pth"
    torch.save([torch.zeros(1)], path)
    with pytest.raises(ValueError, match="list.pth"):
        load_pretrained(DispResNet(18), path)
    with pytest.raises(TypeError, match="module"):
        load_pretrained(torch.nn.Linear(2, 2), path)


# ---------------------------------------------------------------- the release's checkpoint layout

def test_disp_resnet_keys_follow_the_release_layout():
    sd = DispResNet(18).state_dict()
    enc = {k[len("encoder.encoder."):] for k in sd if k.startswith("encoder.encoder.")}
    assert enc == {k for k, _ in _torchvision_resnet18_state()}
    # the release's DepthDecoder ModuleList: (upconv, i, 0), (upconv, i, 1) for i = 4..0, then dispconv 0..3
    expected = [(256, 512), (256, 512), (128, 256), (128, 256), (64, 128), (64, 128), (32, 64), (32, 96), (16, 32), (16, 16)]
    for idx, (out_ch, in_ch) in enumerate(expected):
        assert sd[f"decoder.decoder.{idx}.conv.conv.weight"].shape == (out_ch, in_ch, 3, 3), idx
    for s, in_ch in enumerate([16, 32, 64, 128]):
        assert sd[f"decoder.decoder.{10 + s}.conv.weight"].shape == (1, in_ch, 3, 3)
    assert len([k for k in sd if k.startswith("decoder.")]) == 28


def test_pose_resnet_keys_follow_the_release_layout():
    sd = PoseResNet(18).state_dict()
    assert sd["encoder.encoder.conv1.weight"].shape == (64, 6, 7, 7)
    shapes = [(256, 512, 1, 1), (256, 256, 3, 3), (256, 256, 3, 3), (6, 256, 1, 1)]
    assert [tuple(sd[f"decoder.net.{i}.weight"].shape) for i in range(4)] == shapes
    assert len([k for k in sd if k.startswith("decoder.")]) == 8


# ---------------------------------------------------------------- outputs

def test_disp_resnet_train_and_eval_outputs():
    net = DispResNet(18)
    x = torch.rand(2, 3, 64, 224)
    disps = net(x)
    assert [tuple(d.shape) for d in disps] == [(2, 1, 64 // 2 ** s, 224 // 2 ** s) for s in range(4)]
    for d in disps:
        assert d.min() >= 0.01 and d.max() <= 10.01
    net.eval()
    with torch.no_grad():
        out = net(x)
    assert isinstance(out, list) and len(out) == 1 and out[0].shape == (2, 1, 64, 224)


def test_eval_skips_the_coarse_heads_and_keeps_the_finest_disparity():
    net = DispResNet(18).eval()
    x = torch.rand(2, 3, 64, 96)
    calls = []
    for s in range(4):  # the eval path runs the heads by taps (forward_taps), not through forward
        head = net.decoder.decoder[10 + s]
        head.register_forward_hook(lambda m, i, o, s=s: calls.append(s))
        head.forward_taps = lambda x, s=s, f=head.forward_taps: (calls.append(s), f(x))[1]
    with torch.no_grad():
        features = net.encoder(normalize_image(x))
        every = net.decoder(features)
        calls.clear()
        out = net(x)
    assert calls == [0]  # the scale-1..3 heads did not run
    assert torch.equal(out[0], every[0])


@pytest.mark.parametrize("bias, value", [(50.0, 10.01), (-50.0, 0.01)])
def test_disparity_is_10_sigmoid_plus_0_01(bias, value):
    net = DispResNet(18)
    with torch.no_grad():
        for s in range(4):
            head = net.decoder.decoder[10 + s].conv
            head.weight.zero_()
            head.bias.fill_(bias)
        disps = net(torch.rand(1, 3, 64, 64))
    for d in disps:
        torch.testing.assert_close(d, torch.full_like(d, value))


def test_disp_resnet50_shapes():
    net = DispResNet(50).eval()
    with torch.no_grad():
        out = net(torch.rand(1, 3, 64, 64))
    assert out[0].shape == (1, 1, 64, 64)


def test_networks_normalise_inputs_like_the_release():
    torch.manual_seed(1)
    a = DispResNet(18).eval()
    b = DispResNet(18, normalize_input=False).eval()
    b.load_state_dict(a.state_dict())
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(a(x)[0], b(normalize_image(x))[0])
        assert (a(x)[0] - b(x)[0]).abs().max() > 1e-4
    torch.testing.assert_close(normalize_image(torch.tensor(0.45)), torch.tensor(0.0))


def test_pose_resnet_output_scale_and_order():
    net = PoseResNet(18)
    x1, x2 = torch.rand(2, 3, 64, 96), torch.rand(2, 3, 64, 96)
    out = net(x1, x2)
    assert out.shape == (2, 6) and torch.isfinite(out).all()
    assert not torch.allclose(out, net(x2, x1))  # order of the frames matters
    with torch.no_grad():
        net.decoder.net[3].weight.zero_()
        net.decoder.net[3].bias.copy_(torch.arange(1.0, 7.0))
        torch.testing.assert_close(net(x1, x2), 0.01 * torch.arange(1.0, 7.0).expand(2, 6))


@pytest.mark.parametrize("shape", [(1, 3, 60, 96), (1, 3, 32, 96), (1, 1, 64, 96), (3, 64, 96)])
def test_networks_reject_bad_images(shape):
    with pytest.raises(ValueError, match="img"):
        DispResNet(18)(torch.rand(shape))
    with pytest.raises(ValueError, match="img1"):
        PoseResNet(18)(torch.rand(shape), torch.rand(shape))


def test_one_training_step_reaches_every_network():
    """DispResNet + PoseResNet + total_loss: gradients reach the encoders and all decoder heads."""
    torch.manual_seed(2)
    disp_net, pose_net = DispResNet(18), PoseResNet(18)
    b, h, w = 2, 64, 96
    tgt, refs = torch.rand(b, 3, h, w), [torch.rand(b, 3, h, w) for _ in range(2)]
    K = torch.tensor([[60.0, 0, w / 2], [0, 60.0, h / 2], [0, 0, 1]]).expand(b, 3, 3)
    tgt_depth = [1 / d for d in disp_net(tgt)]
    ref_depths = [[1 / d for d in disp_net(r)] for r in refs]
    poses = [pose_net(tgt, r) for r in refs]
    poses_inv = [pose_net(r, tgt) for r in refs]
    loss, terms = total_loss(tgt, refs, tgt_depth, ref_depths, poses, poses_inv, K, min_valid=100, max_scales=4)
    loss.backward()
    assert torch.isfinite(loss) and all(v > 0 for v in terms.values())
    for name, p in [("enc", disp_net.encoder.encoder.conv1.weight), ("disp0", disp_net.decoder.decoder[10].conv.weight),
                    ("disp3", disp_net.decoder.decoder[13].conv.weight), ("pose_enc", pose_net.encoder.encoder.conv1.weight),
                    ("pose_dec", pose_net.decoder.net[3].weight)]:
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("nan_every", [0, 97])  # no NaN; a few, so most windows still compare numbers
@pytest.mark.parametrize("shape", [(2, 64, 32, 104), (2, 3, 7, 9), (1, 1, 1, 1), (1, 2, 1, 5), (3, 4, 6, 1)])
def test_stem_maxpool_without_autograd_is_bit_identical(shape, nan_every):
    from integrations.sc_depth.model.resnet import MaxPool3x3

    x = torch.randn(shape)
    if nan_every:
        x.view(-1)[::nan_every] = float("nan")
    with torch.no_grad():
        fast, ref = MaxPool3x3()(x), F.max_pool2d(x, 3, 2, 1)
    assert fast.shape == ref.shape
    assert torch.equal(fast.isnan(), ref.isnan()) and torch.equal(fast.nan_to_num(), ref.nan_to_num())


def test_stem_maxpool_in_training_routes_the_gradient_as_aten():
    from integrations.sc_depth.model.resnet import MaxPool3x3

    x = torch.zeros(1, 1, 4, 4, requires_grad=True)  # every window ties
    MaxPool3x3()(x).sum().backward()
    y = torch.zeros(1, 1, 4, 4, requires_grad=True)
    F.max_pool2d(y, 3, 2, 1).sum().backward()
    assert torch.equal(x.grad, y.grad)  # one argmax per window, not a split between ties


def test_eval_depth_equals_the_network_with_atens_maxpool():
    torch.manual_seed(0)
    net = DispResNet(18).eval()
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        fast = net(x)[0]
        net.encoder.encoder.maxpool = torch.nn.MaxPool2d(3, 2, 1)
        assert torch.equal(fast, net(x)[0])


# ---------------------------------------------------------------- eval-path decoder (phase convolutions)

def _release_decoder(dec, features):
    """The release's DepthDecoder forward: upsample, concatenate, convolve; all four heads."""
    x, disps = features[-1], []
    for k, i in enumerate(range(4, -1, -1)):
        x = F.elu(F.conv2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), dec.decoder[2 * k].conv.conv.weight,
                           dec.decoder[2 * k].conv.conv.bias))
        x = F.interpolate(x, scale_factor=2, mode="nearest")
        if i > 0:
            x = torch.cat([x, features[i - 1]], dim=1)
        blk = dec.decoder[2 * k + 1].conv.conv
        x = F.elu(F.conv2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), blk.weight, blk.bias))
        head = dec.decoder[10 + i].conv if i < 4 else None
        if head is not None:
            disps.append(10 * torch.sigmoid(F.conv2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), head.weight, head.bias)) + 0.01)
    return disps[::-1]


def _phase_decoder(dtype=torch.float32, **kwargs):
    """A DepthDecoder whose eval path takes the phases at every level, however small the map."""
    dec = DepthDecoder((64, 64, 128, 256, 512), **kwargs).to(dtype)
    dec.phase_min_pixels = 0
    return dec


def _assert_eval_is_release(dec, feats, atol):
    """The eval path's finest disparity against the release's operations (no autograd)."""
    with torch.no_grad():
        torch.testing.assert_close(dec(feats, finest_only=True)[0], _release_decoder(dec, feats)[0], rtol=0, atol=atol)


def _random_features(b, h, w, dtype, seed=0):
    g = torch.Generator().manual_seed(seed)
    chans = (64, 64, 128, 256, 512)
    return [torch.randn(b, c, h // 2 ** (s + 1), w // 2 ** (s + 1), generator=g, dtype=dtype) for s, c in enumerate(chans)]


@pytest.mark.parametrize("size", [(64, 64), (64, 224), (96, 160)])
def test_eval_decoder_equals_the_release_operations_in_float64(size):
    torch.manual_seed(1)
    dec = _phase_decoder(torch.float64)
    with torch.no_grad():
        for m in dec.modules():  # biases away from zero, so a misplaced bias or phase shows
            if isinstance(m, torch.nn.Conv2d):
                m.bias.uniform_(-0.5, 0.5)
        feats = _random_features(2, *size, torch.float64)
        fast = dec(feats)
        ref = _release_decoder(dec, feats)
    assert [t.shape for t in fast] == [t.shape for t in ref]
    for a, b in zip(fast, ref):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)


def test_eval_decoder_float32_is_within_rounding_and_training_runs_the_release_operations():
    torch.manual_seed(2)
    dec = _phase_decoder()
    feats = _random_features(1, 64, 224, torch.float32, seed=3)
    with torch.no_grad():
        fast = dec(feats, finest_only=True)[0]
        ref = _release_decoder(dec, feats)[0]
    torch.testing.assert_close(fast, ref, rtol=0, atol=2e-5)
    trained = dec(feats)  # autograd on: the release's operations, bit for bit
    assert torch.equal(trained[0].detach(), ref)


def test_eval_decoder_follows_weight_changes():
    torch.manual_seed(4)
    dec = _phase_decoder(torch.float64)
    feats = _random_features(1, 64, 96, torch.float64)
    with torch.no_grad():
        before = dec(feats, finest_only=True)[0]
        for m in dec.modules():  # in place, as an optimiser step or load_state_dict does
            if isinstance(m, torch.nn.Conv2d):
                m.weight.mul_(-1.5)
        after = dec(feats, finest_only=True)[0]
        assert not torch.allclose(before, after)
        _assert_eval_is_release(dec, feats, 1e-12)
        for block in dec.decoder[1:10:2]:  # a new parameter object; then a swapped storage
            block.conv.conv.weight = torch.nn.Parameter(torch.randn_like(block.conv.conv.weight))
        _assert_eval_is_release(dec, feats, 1e-12)
        for block in dec.decoder[1:10:2]:
            block.conv.conv.weight.data = torch.randn_like(block.conv.conv.weight)
        _assert_eval_is_release(dec, feats, 1e-12)


@pytest.mark.parametrize("shape", [(2, 16, 8, 12), (1, 3, 5, 7)])
def test_a_head_by_taps_is_the_3x3_convolution(shape):
    from integrations.sc_depth.model.networks import _Conv3x3

    torch.manual_seed(16)
    head = _Conv3x3(shape[1], 1).double()
    with torch.no_grad():
        head.conv.bias.fill_(0.7)  # a misplaced bias or tap shows
        x = torch.randn(*shape, dtype=torch.float64)
        torch.testing.assert_close(head.forward_taps(x), head(x), rtol=0, atol=1e-12)


def test_a_head_by_taps_keeps_the_dtype_of_the_convolution():
    from integrations.sc_depth.model.networks import _Conv3x3

    torch.manual_seed(17)
    head = _Conv3x3(16, 1)
    x = torch.randn(2, 16, 12, 20)
    with torch.no_grad():
        ref = head(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            auto, conv = head.forward_taps(x), head(x)
        assert auto.dtype == conv.dtype == torch.bfloat16  # was float32: the float32 bias promoted the sum
        torch.testing.assert_close(auto.float(), ref, rtol=0, atol=0.05)
        half = _Conv3x3(16, 1).half()
        half.load_state_dict(head.state_dict())
        out = half.forward_taps(x.half())
        assert out.dtype == torch.float16
        torch.testing.assert_close(out.float(), ref, rtol=0, atol=1e-2)


def test_fast_eval_off_runs_the_release_operations_bit_for_bit():
    torch.manual_seed(6)
    dec = _phase_decoder()  # phases everywhere if fast_eval were ignored
    feats = _random_features(1, 64, 96, torch.float32, seed=7)
    dec.fast_eval = False
    with torch.no_grad():
        out = dec(feats)
    assert all(torch.equal(a, b) for a, b in zip(out, _release_decoder(dec, feats)))


def test_bilinear_decoder_keeps_the_release_operations():
    torch.manual_seed(8)
    dec = _phase_decoder(torch.float64, upsample_mode="bilinear")
    feats = _random_features(1, 64, 96, torch.float64, seed=9)
    with torch.no_grad():
        fast = dec(feats)
        dec.fast_eval = False
        ref = dec(feats)
    assert all(torch.equal(a, b) for a, b in zip(fast, ref))


def test_eval_decoder_of_a_network_built_under_inference_mode():
    torch.manual_seed(10)
    with torch.inference_mode():  # inference-tensor weights, cached through a copy made outside that mode
        dec = _phase_decoder()
        feats = _random_features(1, 64, 96, torch.float32, seed=11)
        _assert_eval_is_release(dec, feats, 2e-5)


def test_eval_decoder_after_fused_adam_steps_and_data_edits():
    # a fused Adam step and an edit through .data change the values without raising the version counter
    torch.manual_seed(12)
    dec = _phase_decoder()
    feats = _random_features(1, 64, 96, torch.float32, seed=13)
    opt = torch.optim.Adam(dec.parameters(), lr=1e-3, fused=True)
    for _ in range(2):
        _assert_eval_is_release(dec, feats, 2e-5)
        opt.zero_grad()
        (dec(feats)[0] - 3).pow(2).mean().backward()
        opt.step()
    with torch.no_grad():
        before = dec(feats, finest_only=True)[0]
        for block in dec.decoder[1:10:2]:
            block.conv.conv.weight.data.mul_(0.5)
        after = dec(feats, finest_only=True)[0]
    assert not torch.allclose(before, after)
    _assert_eval_is_release(dec, feats, 2e-5)


def test_eval_decoder_survives_deepcopy_after_a_step_and_autocast():
    import copy

    torch.manual_seed(14)
    dec = _phase_decoder()
    feats = _random_features(1, 64, 64, torch.float32, seed=15)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        dec(feats, finest_only=True)  # the cache must not keep bfloat16 kernels for float32 weights
    _assert_eval_is_release(dec, feats, 2e-5)
    opt = torch.optim.SGD(dec.parameters(), lr=0.1)
    dec(feats)[0].mean().backward()
    opt.step()
    twin = copy.deepcopy(dec)  # raised when a cached kernel was a no-grad view of a weight stepped in place
    _assert_eval_is_release(twin, feats, 2e-5)


def test_eval_decoder_takes_the_phases_only_on_maps_of_phase_min_pixels_or_more():
    dec = DepthDecoder((64, 64, 128, 256, 512))
    seen = []
    for block in dec.decoder[1:10:2]:
        block.forward_upsampled = lambda x, skip, f=block.forward_upsampled: (seen.append(x.shape[-2] * x.shape[-1]), f(x, skip))[1]
    with torch.no_grad():
        dec(_random_features(1, 64, 224, torch.float32))
    assert seen == [8 * 28, 16 * 56, 32 * 112]  # the 2x7 and 4x14 maps run the release's operations
    assert all(p >= DepthDecoder.phase_min_pixels for p in seen)


def test_eval_path_elu_is_elu_to_float_rounding():
    from integrations.sc_depth.model.networks import _elu_

    x = torch.cat([torch.linspace(-30, 5, 200_001), -torch.logspace(-30, 1, 10_001), torch.randn(100_000)])
    out = _elu_(x.clone())
    assert (out - F.elu(x)).abs().max().item() <= 2.0 ** -24
    assert torch.equal(out[x >= 0], x[x >= 0])  # exact where ELU is the identity
    special = torch.tensor([float("nan"), float("inf"), -float("inf"), 0.0, -50.0])
    torch.testing.assert_close(_elu_(special.clone()), F.elu(special), equal_nan=True, rtol=0, atol=0)
    y = torch.randn(3, 4)
    assert _elu_(y) is y  # in place, as the block's nn.ELU(inplace=True)


def _bn_eval(x, sd, p):
    return F.batch_norm(x, sd[f"{p}.running_mean"], sd[f"{p}.running_var"], sd[f"{p}.weight"], sd[f"{p}.bias"],
                        training=False, eps=1e-5)


def _torchvision_features(sd, x, bottleneck):
    """torchvision's ResNet forward written out from its published architecture (eval-mode BN)."""
    f0 = F.relu(_bn_eval(F.conv2d(x, sd["conv1.weight"], stride=2, padding=3), sd, "bn1"))
    x, feats = F.max_pool2d(f0, 3, 2, 1), [f0]
    for stage, n in enumerate((3, 4, 6, 3) if bottleneck else (2, 2, 2, 2), start=1):
        for blk in range(n):
            p, stride = f"layer{stage}.{blk}", (2 if stage > 1 and blk == 0 else 1)
            if bottleneck:
                out = F.relu(_bn_eval(F.conv2d(x, sd[f"{p}.conv1.weight"]), sd, f"{p}.bn1"))
                out = F.relu(_bn_eval(F.conv2d(out, sd[f"{p}.conv2.weight"], stride=stride, padding=1), sd, f"{p}.bn2"))
                out = _bn_eval(F.conv2d(out, sd[f"{p}.conv3.weight"]), sd, f"{p}.bn3")
            else:
                out = F.relu(_bn_eval(F.conv2d(x, sd[f"{p}.conv1.weight"], stride=stride, padding=1), sd, f"{p}.bn1"))
                out = _bn_eval(F.conv2d(out, sd[f"{p}.conv2.weight"], padding=1), sd, f"{p}.bn2")
            if f"{p}.downsample.0.weight" in sd:
                x = _bn_eval(F.conv2d(x, sd[f"{p}.downsample.0.weight"], stride=stride), sd, f"{p}.downsample.1")
            x = F.relu(out + x)
        feats.append(x)
    return feats


@pytest.mark.parametrize("num_layers", [18, 50])
def test_encoder_features_are_torchvisions_forward(num_layers):
    """Only names, shapes and counts were compared with torchvision: a block without its residual
    add, or a ReLU left out, passed every test."""
    torch.manual_seed(0)
    enc = ResNetEncoder(num_layers).double().eval()
    with torch.no_grad():
        for m in enc.modules():  # BN statistics away from the identity, so a skipped BN shows
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.bias.uniform_(-0.5, 0.5)
        x = torch.randn(1, 3, 64, 96, dtype=torch.float64)
        got = enc(x)
        ref = _torchvision_features(enc.encoder.state_dict(), x, bottleneck=num_layers == 50)
    for k, (a, b) in enumerate(zip(got, ref)):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9, msg=f"feature {k}")


def test_pose_net_stacks_img1_first_and_normalises_both():
    """pose_net(A, B): conv1 channels 0..2 see A (the release's cat([img1, img2])); the old order test
    (out != net(x2, x1)) also passes with the frames swapped."""
    torch.manual_seed(3)
    net = PoseResNet(18).eval()
    x1, x2, x3 = (torch.rand(1, 3, 64, 96) for _ in range(3))
    with torch.no_grad():
        net.encoder.encoder.conv1.weight[:, 3:].zero_()  # only the first frame's channels left
        assert torch.equal(net(x1, x2), net(x1, x3))
        assert not torch.allclose(net(x1, x2), net(x3, x2))
        raw = PoseResNet(18, normalize_input=False).eval()
        raw.load_state_dict(net.state_dict())
        torch.testing.assert_close(net(x1, x2), raw(normalize_image(x1), normalize_image(x2)))


def test_pose_decoder_is_the_releases_operations():
    torch.manual_seed(4)
    net = PoseResNet(18).eval()
    dec = net.decoder.net
    with torch.no_grad():
        for m in dec:  # biases below zero, so that each ReLU clips something
            m.bias.uniform_(-0.3, 0.1)
        f = [torch.randn(2, 512, 2, 3)]
        x = F.relu(F.conv2d(f[-1], dec[0].weight, dec[0].bias))
        x = F.relu(F.conv2d(x, dec[1].weight, dec[1].bias, padding=1))
        x = F.relu(F.conv2d(x, dec[2].weight, dec[2].bias, padding=1))
        ref = 0.01 * F.conv2d(x, dec[3].weight, dec[3].bias).mean((2, 3))
        torch.testing.assert_close(net.decoder(f), ref, rtol=1e-5, atol=1e-9)

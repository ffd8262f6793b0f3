"""Each transform against a reference written here (or kornia), p semantics, presets, hygiene."""
from __future__ import annotations

import math
from functools import partial

import pytest
import torch
import torch.nn.functional as F
from conftest import make_batch as _make_batch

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

try:  # a dev extra (make test installs it); the tests against it skip where it is missing (GPU images)
    import kornia.color as kc
    import kornia.enhance as ke
except ImportError:
    kc = ke = None
needs_kornia = pytest.mark.skipif(kc is None, reason="kornia is not installed")

B, H, W = 4, 64, 224
LUMA = torch.tensor([0.2989, 0.587, 0.114])  # torchvision's rgb_to_grayscale (kornia's is 0.299)


def gray(x: torch.Tensor) -> torch.Tensor:
    return (x * LUMA.to(x)[None, :, None, None]).sum(1, keepdim=True)


# conftest's one builder with this file's batch: 4 x 64x224, a smooth colourful image, depth 1-31 m,
# 5% sparse points, fx = fy = 200
make_batch = partial(_make_batch, b=B, size=(H, W), refs=0, depth=(1.0, 31.0), sparse=0.05, smooth=True, focal=200.0)


def one(transform, batch, seed=0):
    out, record = augundo.Pipeline([transform])(batch, generator=seed)
    return out, record, record.ops[0].params


# --------------------------------------------------------------------------- photometric references


def test_brightness_reference_and_kornia() -> None:
    batch = make_batch()
    out, _, params = one(Brightness((0.5, 1.5), p=1.0), batch)
    f = params["factor"].float()
    assert bool(params["applied"].all()) and len(set(f.tolist())) == B
    ref = (batch["image"] * f[:, None, None, None]).clamp(0, 1)
    assert torch.allclose(out["image"], ref, atol=1e-6)
    if ke is not None:  # kornia's adjust_contrast is the multiplicative one (its adjust_brightness adds)
        assert torch.allclose(out["image"], ke.adjust_contrast(batch["image"], f), atol=1e-6)


def test_contrast_reference_and_kornia() -> None:
    batch = make_batch()
    out, _, params = one(Contrast((0.5, 1.5), p=1.0), batch)
    c = params["factor"].float()[:, None, None, None]
    x = batch["image"]
    ref = (c * x + (1 - c) * gray(x).mean(dim=(2, 3), keepdim=True)).clamp(0, 1)
    assert torch.allclose(out["image"], ref, atol=1e-5)
    if ke is not None:  # kornia's grey uses 0.299 for red: within 1e-4 of torchvision's
        assert torch.allclose(out["image"], ke.adjust_contrast_with_mean_subtraction(x, params["factor"].float()),
                              atol=2e-4)


def test_saturation_reference_and_kornia() -> None:
    batch = make_batch()
    out, _, params = one(Saturation((0.0, 2.0), p=1.0), batch)
    s = params["factor"].float()[:, None, None, None]
    x = batch["image"]
    ref = (s * x + (1 - s) * gray(x)).clamp(0, 1)
    assert torch.allclose(out["image"], ref, atol=1e-5)
    if ke is not None:
        assert torch.allclose(out["image"], ke.adjust_saturation_with_gray_subtraction(x, params["factor"].float()),
                              atol=2e-4)
    grey, _, _ = one(Saturation((0.0, 0.0), p=1.0), batch)  # factor 0 gives the luma in all channels
    assert torch.allclose(grey["image"], gray(x).expand_as(x), atol=1e-5)


def test_gamma_reference_and_kornia() -> None:
    batch = make_batch()
    out, _, params = one(Gamma((0.5, 2.0), p=1.0), batch)
    gm = params["gamma"].float()
    ref = batch["image"].clamp(0, 1) ** gm[:, None, None, None]
    assert torch.allclose(out["image"], ref, atol=1e-6)
    if ke is not None:
        assert torch.allclose(out["image"], ke.adjust_gamma(batch["image"], gm), atol=1e-6)


def _hsv_hue_change(before: torch.Tensor, after: torch.Tensor) -> torch.Tensor:
    """Change of HSV hue in fractions of the circle, wrapped to [-1/2, 1/2)."""
    d = kc.rgb_to_hsv(after)[:, 0] - kc.rgb_to_hsv(before)[:, 0]
    return torch.remainder(d + math.pi, 2 * math.pi) / (2 * math.pi) - 0.5


def _mid_colours() -> torch.Tensor:
    """Moderately saturated colours that no hue rotation pushes out of [0, 1] (so nothing clamps)."""
    return make_batch(low=0.35, high=0.65)["image"]


def test_hsv_red_shifted_by_a_tenth() -> None:
    """The HSV hue shift, not a YIQ rotation: pure red + 0.1 of the circle is (1.0, 0.6, 0.0)
    (YIQ gave (0.768, 0.25, 0.0))."""
    red = torch.tensor([1.0, 0.0, 0.0]).view(1, 3, 1, 1).expand(1, 3, 2, 2).contiguous()
    out, _, _ = one(Hue((0.1, 0.1), p=1.0), {"image": red})
    assert torch.allclose(out["image"][0, :, 0, 0], torch.tensor([1.0, 0.6, 0.0]), atol=1e-6)


def _saturated(seed: int, b: int = B) -> torch.Tensor:
    """Images on the faces of the RGB cube: a channel at 0 or 1 and greys, where HSV branches."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(b, 3, 16, 24, generator=g)
    pick = torch.randint(0, 4, (b, 3, 16, 24), generator=g)
    x = torch.where(pick == 0, 0.0, torch.where(pick == 1, 1.0, x))
    x[:, :, :2] = x[:, :1, :2]  # grey rows: every channel equal
    x[:, 1, 2] = x[:, 0, 2]  # ties between the two largest channels
    return x


@needs_kornia
@pytest.mark.parametrize("images", ["random", "saturated", "smooth"])
def test_hue_matches_kornia_adjust_hue(images: str) -> None:
    x = {"random": torch.rand(B, 3, 16, 24, generator=torch.Generator().manual_seed(1)),
         "saturated": _saturated(2), "smooth": make_batch()["image"]}[images]
    for lo, hi in ((-0.5, 0.5), (-0.1, 0.1), (0.5, 0.5), (-0.5, -0.5)):
        out, _, params = one(Hue((lo, hi), p=1.0), {"image": x}, seed=3)
        ref = ke.adjust_hue(x, (2 * math.pi * params["shift"]).float())
        assert (out["image"] - ref).abs().max() < 1e-5


def test_hue_blocks_do_not_change_the_numbers(monkeypatch) -> None:
    """The CPU kernel works in blocks with reused buffers; the block size (and a last, shorter
    block) must not change a single bit, and non-contiguous input must give the same numbers."""
    from augundo import _functional as fn
    x = torch.rand(3, 3, 37, 53, generator=torch.Generator().manual_seed(5))  # 1961 pixels, not a multiple
    shift = torch.tensor([0.3, -0.05, 0.5], dtype=torch.float64)
    monkeypatch.setattr(fn, "HUE_BLOCK", 10**9)
    whole = fn.hue_(x.clone(), shift)
    for block in (3 * 1024, 3 * 1500):
        monkeypatch.setattr(fn, "HUE_BLOCK", block)
        assert torch.equal(fn.hue_(x.clone(), shift), whole)
    strided = x.clone().permute(0, 1, 3, 2).contiguous().permute(0, 1, 3, 2)  # same values, other strides
    assert torch.equal(fn.hue_(strided, shift), whole)
    if ke is not None:
        ref = ke.adjust_hue(x, (2 * math.pi * shift).float())
        assert (whole - ref).abs().max() < 1e-5


@needs_kornia
def test_hue_keeps_value_and_saturation_and_is_identity_at_zero() -> None:
    x = make_batch()["image"]
    out, _, _ = one(Hue((0.0, 0.0), p=1.0), {"image": x})
    assert torch.allclose(out["image"], x, atol=1e-6)
    out, _, _ = one(Hue((0.23, 0.23), p=1.0), {"image": x})
    hsv_x, hsv_y = kc.rgb_to_hsv(x), kc.rgb_to_hsv(out["image"])
    assert torch.allclose(hsv_x[:, 1:], hsv_y[:, 1:], atol=1e-5)
    change = torch.remainder(hsv_y[:, 0] - hsv_x[:, 0], 2 * math.pi) / (2 * math.pi)
    assert torch.allclose(change[hsv_x[:, 1] > 0.05], torch.tensor(0.23), atol=1e-4)


def test_hue_only_touches_applied_samples() -> None:
    x = make_batch(b=8)["image"]
    out, _, params = one(Hue((-0.5, 0.5), p=0.5), {"image": x}, seed=4)
    applied = params["applied"]
    assert 0 < int(applied.sum()) < 8
    assert torch.equal(out["image"][~applied], x[~applied])
    assert bool(((out["image"][applied] - x[applied]).abs().amax(dim=(1, 2, 3)) > 0.01).all())


@pytest.mark.parametrize("make", [partial(Brightness, p=1.0), partial(Contrast, p=1.0), partial(Saturation, p=1.0),
                                  partial(Hue, p=1.0), partial(Hue, p=0.5), partial(Gamma, p=1.0),
                                  lambda: augundo.preset("kitti-mono"),
                                  lambda: augundo.Pipeline([Gamma(p=1.0), GaussianNoise(p=1.0), PatchRemoval(p=1.0),
                                                            Gamma(p=1.0), Contrast(p=1.0)])])
def test_colour_ops_on_an_image_that_requires_grad(make) -> None:
    """An image that autograd watches gets the same numbers, bit for bit (the kernels' out= and in-place forms
    are refused by autograd: Contrast, Saturation and Hue used to raise, depending on the draws, and
    an op after Gamma wrote into the output its pow saved), and the gradient is the right one
    (``gradcheck`` against finite differences, on a small image away from the clamps' kinks)."""
    small = 0.05 + 0.9 * torch.rand(2, 3, 4, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    pipe = make()
    pipe = pipe if isinstance(pipe, augundo.Pipeline) else augundo.Pipeline([pipe])
    for seed in range(3):
        for dtype in (torch.float32, torch.float64):  # bit for bit (the hue's sums were in another order: 6e-8)
            x = torch.rand(4, 3, 16, 24, dtype=dtype, generator=torch.Generator().manual_seed(2))
            plain, _ = pipe({"image": x}, generator=seed)
            out, _ = pipe({"image": x.clone().requires_grad_(True)}, generator=seed)
            assert out["image"].requires_grad and torch.equal(out["image"].detach(), plain["image"])
        assert torch.autograd.gradcheck(lambda t: pipe({"image": t}, generator=seed)[0]["image"],
                                        (small.clone().requires_grad_(True),), eps=1e-7, atol=1e-5)


def test_gamma_on_black_pixels_keeps_the_gradient_finite() -> None:
    """x ** 0.8 has an infinite derivative at 0: a black pixel made the backward pass inf, and NaN
    through a later Contrast. Its gradient is 0 now; the values and the other pixels' gradients stay."""
    x = torch.rand(2, 3, 6, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    x[:, :, :2] = 0.0
    pipe = augundo.Pipeline([Gamma((0.8, 0.8), p=1.0), Contrast((1.5, 1.5), p=1.0)])
    t = x.clone().requires_grad_(True)
    out, _ = pipe({"image": t}, generator=0)
    assert torch.equal(out["image"].detach(), pipe({"image": x}, generator=0)[0]["image"])
    out["image"].square().sum().backward()
    assert bool(torch.isfinite(t.grad).all()) and bool((t.grad[:, :, :2] == 0).all())
    alone = x.clone().requires_grad_(True)  # Gamma alone: the lit pixels' gradient is x ** g's, unchanged
    Gamma((0.8, 0.8), p=1.0).apply(alone, {"gamma": torch.tensor([0.8, 0.8], dtype=torch.float64)}).sum().backward()
    assert torch.allclose(alone.grad[:, :, 2:], 0.8 * x[:, :, 2:] ** -0.2) and bool((alone.grad[:, :, :2] == 0).all())


# torchvision's definitions on float images, written out (torchvision itself does not install here)
def tv_brightness(x, f):
    return (f * x).clamp(0, 1)


def tv_contrast(x, c):
    return (c * x + (1 - c) * gray(x).mean(dim=(-3, -2, -1), keepdim=True)).clamp(0, 1)


def tv_saturation(x, s):
    return (s * x + (1 - s) * gray(x)).clamp(0, 1)


def tv_hue(x, h):
    return ke.adjust_hue(x, 2 * math.pi * h)


def test_grey_is_torchvisions() -> None:
    """Saturation 0 of pure red is torchvision's grey, 0.2989 (ITU-R 601 and kornia: 0.299)."""
    red = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64).view(1, 3, 1, 1).expand(1, 3, 2, 2).contiguous()
    out, _, _ = one(Saturation((0.0, 0.0), p=1.0), {"image": red})
    assert torch.allclose(out["image"], torch.tensor(0.2989, dtype=torch.float64), atol=1e-12)


def test_brightness_then_contrast_clamps_in_between() -> None:
    """Brightness 1.5 then Contrast 0.5 on the pixel pair (0.9, 0.1): torchvision clamps after the
    brightness, (1.0, 0.15), then blends with their mean: (0.7875, 0.3625); one fused matrix
    clamped once would give (1.0, 0.45)."""
    x = torch.tensor([0.9, 0.1]).view(1, 1, 1, 2).expand(1, 3, 1, 2).contiguous()
    out, _ = augundo.Pipeline([Brightness((1.5, 1.5), p=1.0), Contrast((0.5, 0.5), p=1.0)])({"image": x}, generator=0)
    # (torchvision's grey weights sum to 0.9999, hence 3e-5 from the figures computed with weights summing to 1)
    assert torch.allclose(out["image"][0, 0, 0], torch.tensor([0.7875, 0.3625]), atol=1e-4)
    assert not torch.allclose(out["image"][0, 0, 0], torch.tensor([1.0, 0.45]), atol=0.05)


@needs_kornia
@pytest.mark.parametrize("seed", range(4))
def test_random_colour_chains_match_torchvision_in_sequence(seed: int) -> None:
    """BRI, CON, SAT, HUE with wide per-sample ranges and p = 0.5, against the four definitions
    applied one after the other with their clamps, sample by sample."""
    x = torch.rand(6, 3, 20, 30, generator=torch.Generator().manual_seed(seed))
    refs = [(Brightness, tv_brightness, (0.3, 2.0)), (Contrast, tv_contrast, (0.2, 2.0)),
            (Saturation, tv_saturation, (0.0, 2.5)), (Hue, tv_hue, (-0.5, 0.5))]
    order = torch.randperm(4, generator=torch.Generator().manual_seed(seed)).tolist()
    chain = [refs[i] for i in order] * 2  # every op twice, in a random order
    out, record = augundo.Pipeline([cls(r, p=0.5) for cls, _, r in chain])({"image": x}, generator=seed)
    for b in range(x.shape[0]):
        y = x[b:b + 1]
        for (cls, ref, _), op in zip(chain, record.ops):
            if bool(op.params["applied"][b]):
                y = ref(y, op.params[cls.param][b:b + 1].float().view(1, 1, 1, 1) if cls is not Hue
                        else op.params["shift"][b:b + 1].float())
        assert (out["image"][b:b + 1] - y).abs().max() < 1e-5


def test_colour_ops_with_the_identity_value_are_exact() -> None:
    """A sample that is not applied gets factor 1: the cheap ops run on the whole batch, so their
    identity must be exact, bit for bit."""
    x = make_batch()["image"]
    for cls in (Brightness, Contrast, Saturation):
        out, _, _ = one(cls((1.0, 1.0), p=1.0), {"image": x})
        assert torch.equal(out["image"], x), cls.__name__


def test_fused_colour_chain_equals_sequential() -> None:
    """BRI, CON, SAT, HUE with per-sample values fused == the four applied one by one (in range)."""
    x = _mid_colours()
    ranges = [(0.8, 1.2), (0.7, 1.3), (0.6, 1.4), (-0.1, 0.1)]
    classes = [Brightness, Contrast, Saturation, Hue]
    pipe = augundo.Pipeline([c(r, p=1.0) for c, r in zip(classes, ranges)])
    out, record = pipe({"image": x}, generator=9)
    for b in range(B):
        y = x[b:b + 1]
        for cls, op in zip(classes, record.ops):
            v = float(op.params[cls.param][b])
            y, _ = augundo.Pipeline([cls((v, v), p=1.0)])({"image": y}, generator=0)
            y = y["image"]
            assert 0.0 < float(y.min()) and float(y.max()) < 1.0  # no intermediate clamping happened
        assert torch.allclose(out["image"][b:b + 1], y, atol=1e-5), f"sample {b}"


def test_pixel_op_between_colour_ops_splits_the_fusion() -> None:
    """BRI, GAM, CON: contrast must use the mean luma of the gamma-corrected image."""
    batch = make_batch(low=0.1, high=0.6)
    x = batch["image"]
    pipe = augundo.Pipeline([Brightness((1.3, 1.3), p=1.0), Gamma((2.0, 2.0), p=1.0), Contrast((0.5, 0.5), p=1.0)])
    out, _ = pipe(batch, generator=0)
    y = (1.3 * x).clamp(0, 1) ** 2.0
    ref = (0.5 * y + 0.5 * gray(y).mean(dim=(2, 3), keepdim=True)).clamp(0, 1)
    assert torch.allclose(out["image"], ref, atol=1e-5)


def test_contrast_after_pixel_op_uses_the_new_mean() -> None:
    """CON, GAM, CON: the second contrast needs the mean luma of the gamma-corrected image."""
    batch = make_batch(low=0.1, high=0.6)
    x = batch["image"]
    pipe = augundo.Pipeline([Contrast((1.2, 1.2), p=1.0), Gamma((2.5, 2.5), p=1.0), Contrast((0.5, 0.5), p=1.0)])
    out, _ = pipe(batch, generator=0)
    y = (1.2 * x - 0.2 * gray(x).mean(dim=(2, 3), keepdim=True)).clamp(0, 1) ** 2.5
    ref = (0.5 * y + 0.5 * gray(y).mean(dim=(2, 3), keepdim=True)).clamp(0, 1)
    assert torch.allclose(out["image"], ref, atol=1e-5)


def test_gaussian_noise_statistics() -> None:
    b = 8
    x = torch.full((b, 3, H, W), 0.5)
    out, _, params = one(GaussianNoise((0.02, 0.08), p=1.0), {"image": x}, seed=3)
    n = out["image"] - x
    std = params["std"].float()
    assert len(set(std.tolist())) == b
    got = n.flatten(1).std(dim=1)
    assert torch.allclose(got, std, rtol=0.03)
    assert bool((n.flatten(1).mean(dim=1).abs() < 4 * std / math.sqrt(3 * H * W)).all())
    # independent noise per sample and per channel
    z = n / std[:, None, None, None]
    assert abs(float((z[0] * z[1]).mean())) < 0.02 and abs(float((z[0, 0] * z[0, 1]).mean())) < 0.03
    # clamped to [0, 1] near black
    out, _, _ = one(GaussianNoise((0.1, 0.1), p=1.0), {"image": torch.full((2, 3, H, W), 0.01)})
    assert float(out["image"].min()) == 0.0 and float(out["image"].max()) <= 1.0


@pytest.mark.parametrize("size,density", [(5, 0.004), (3, 0.01), (5, 0.001)])
def test_patch_removal_area_and_shape(size: int, density: float) -> None:
    batch = make_batch(low=0.1, high=1.0)  # no pixel is 0 before removal
    x = batch["image"]
    out, _, params = one(PatchRemoval((density, density), size=size, p=1.0), batch, seed=1)
    y = out["image"]
    removed = (y == 0).all(dim=1)  # (B,H,W)
    changed = (y != x).any(dim=1)
    assert torch.equal(removed, changed), "only whole pixels are zeroed, nothing else changes"
    assert torch.equal(y[~changed.unsqueeze(1).expand_as(y)], x[~changed.unsqueeze(1).expand_as(x)])
    for key in ("sparse_depth", "depth", "intrinsics"):
        assert torch.equal(out[key], batch[key])
    frac = removed.float().mean(dim=(1, 2))
    nominal = density * size * size
    expected = 1 - math.exp(-nominal)  # uniform centres with overlaps (and a little lost at the border)
    assert bool((frac <= nominal + 1e-9).all()), "never more than density * size^2"
    assert bool((frac > 0.8 * expected).all()) and bool((frac < 1.1 * expected).all()), frac
    # the removed set is a union of size x size squares (outside the image counts as removed)
    m = F.pad(removed.float()[:, None], (size,) * 4, value=1.0)
    opened = F.max_pool2d(-F.max_pool2d(-m, size, 1, size // 2), size, 1, size // 2)
    assert torch.equal(opened, m), "removed pixels do not form size x size patches"
    # smaller squares could not explain it: opening with size + 2 loses pixels
    opened_big = F.max_pool2d(-F.max_pool2d(-m, size + 2, 1, size // 2 + 1), size + 2, 1, size // 2 + 1)
    assert not torch.equal(opened_big, m)


def test_patch_removal_per_sample_density_and_p() -> None:
    batch = make_batch(b=8, low=0.1)
    out, _, params = one(PatchRemoval((0.001, 0.008), p=0.5), batch, seed=4)
    applied = params["applied"]
    assert 0 < int(applied.sum()) < 8
    frac = (out["image"] == 0).all(dim=1).float().mean(dim=(1, 2))
    for b in range(8):
        if not applied[b]:
            assert torch.equal(out["image"][b], batch["image"][b])
        else:
            assert float(frac[b]) <= 25 * float(params["density"][b]) + 1e-9
            assert float(frac[b]) > 0.8 * (1 - math.exp(-25 * float(params["density"][b])))


def test_point_removal_rate() -> None:
    batch = make_batch(b=B)
    sp = batch["sparse_depth"]
    out, _, params = one(PointRemoval((0.6, 0.6), p=1.0), batch, seed=2)
    o = out["sparse_depth"]
    kept = (o > 0).flatten(1).sum(1).float() / (sp > 0).flatten(1).sum(1).float()
    assert bool(((kept - 0.4).abs() < 0.05).all()), kept
    assert torch.equal(o[o > 0], sp[o > 0]), "kept points keep their place and value"
    assert torch.equal(out["image"], batch["image"]) and torch.equal(out["depth"], batch["depth"])
    out, _, params = one(PointRemoval((0.0, 1.0), p=1.0), batch, seed=5)
    rate = params["rate"]
    kept = (out["sparse_depth"] > 0).flatten(1).sum(1).float() / (sp > 0).flatten(1).sum(1).float()
    assert torch.allclose(kept.double(), 1 - rate, atol=0.05)


# --------------------------------------------------------------------------- p and codes


ALL_TRANSFORMS = {
    "Brightness": lambda p: Brightness((0.5, 1.5), p=p),
    "Contrast": lambda p: Contrast((0.5, 1.5), p=p),
    "Saturation": lambda p: Saturation((0.5, 1.5), p=p),
    "Hue": lambda p: Hue((-0.1, 0.1), p=p),
    "Gamma": lambda p: Gamma((0.7, 1.3), p=p),
    "GaussianNoise": lambda p: GaussianNoise((0.01, 0.05), p=p),
    "PatchRemoval": lambda p: PatchRemoval((0.002, 0.005), p=p),
    "PointRemoval": lambda p: PointRemoval((0.6, 0.7), p=p),
    "HorizontalFlip": lambda p: HorizontalFlip(p=p),
    "VerticalFlip": lambda p: VerticalFlip(p=p),
    "Translate": lambda p: Translate(0.2, p=p),
    "Rotate": lambda p: Rotate((-20.0, 20.0), p=p),
    "ResizeDown": lambda p: ResizeDown((0.6, 0.9), p=p),
    "ResizeUp": lambda p: ResizeUp((1.1, 1.4), p=p),
    "Resize": lambda p: Resize((0.7, 1.3), p=p),
}
EXPECTED_CODES = {
    "Brightness": "BRI", "Contrast": "CON", "Saturation": "SAT", "Hue": "HUE", "Gamma": "GAM",
    "GaussianNoise": "NOI", "PatchRemoval": "RMI", "PointRemoval": "RMP", "HorizontalFlip": "FLP",
    "VerticalFlip": "FLP", "Translate": "TRN", "Rotate": "ROT", "ResizeDown": "RZD", "ResizeUp": "RZU",
    "Resize": "RZD+RZU",
}


def test_every_code() -> None:
    for name, make in ALL_TRANSFORMS.items():
        t = make(0.5)
        assert type(t).__name__ == name and t.code == EXPECTED_CODES[name]
        assert getattr(augundo, name) is type(t)
    assert set(augundo.CODES) == {c for v in EXPECTED_CODES.values() for c in v.split("+")}


@pytest.mark.parametrize("name", list(ALL_TRANSFORMS))
def test_p0_identity_p1_always(name: str) -> None:
    batch = make_batch()
    out, record = augundo.Pipeline([ALL_TRANSFORMS[name](0.0)])(batch, generator=0)
    assert not bool(record.ops[0].params["applied"].any())
    for key in batch:
        assert torch.equal(out[key], batch[key]), key
    assert torch.equal(record.matrix, torch.eye(3, dtype=torch.float64).expand(B, 3, 3))
    out, record = augundo.Pipeline([ALL_TRANSFORMS[name](1.0)])(batch, generator=0)
    assert bool(record.ops[0].params["applied"].all())
    key = "sparse_depth" if name == "PointRemoval" else "image"
    for b in range(B):
        assert not torch.equal(out[key][b], batch[key][b]), f"sample {b} not augmented"
    assert record.ops[0].code == EXPECTED_CODES[name] and record.ops[0].name == name


@pytest.mark.parametrize("name", list(ALL_TRANSFORMS))
def test_p_half_applies_to_about_half(name: str) -> None:
    t = ALL_TRANSFORMS[name](0.5)
    params = t.sample(2000, torch.Generator().manual_seed(0))
    applied = params["applied"]
    assert applied.shape == (2000,) and applied.dtype == torch.bool
    assert 0.45 < float(applied.double().mean()) < 0.55
    for key, value in params.items():  # per-sample tensors, not Python loops or scalars
        if key != "seed":
            assert value.shape[0] == 2000, key
    t = ALL_TRANSFORMS[name](0.2)
    assert 0.16 < float(t.sample(2000, torch.Generator().manual_seed(1))["applied"].double().mean()) < 0.24


def test_sampled_values_cover_the_range_and_identity_where_not_applied() -> None:
    g = torch.Generator().manual_seed(0)
    t = Rotate((-20.0, 10.0), p=0.5)
    params = t.sample(4000, g)
    a, applied = params["angle"], params["applied"]
    assert float(a[applied].min()) >= -20.0 and float(a[applied].max()) <= 10.0
    assert float(a[applied].min()) < -19.0 and float(a[applied].max()) > 9.0
    assert bool((a[~applied] == 0).all())
    t = ResizeUp((1.1, 1.4), p=0.5)
    s = t.sample(4000, g)
    assert bool((s["scale"][~s["applied"]] == 1).all()) and float(s["scale"][s["applied"]].min()) >= 1.1


# --------------------------------------------------------------------------- presets


EXPECTED_PRESETS = {
    "kitti-mono": ["BRI", "CON", "SAT", "HUE", "FLP", "TRN", "ROT"],
    "void-mono": ["BRI", "CON", "SAT", "HUE", "FLP", "ROT", "RZD"],
    "kitti-completion": ["BRI", "CON", "SAT", "HUE", "RMI", "RMP", "FLP", "TRN", "RZD+RZU", "ROT"],
    "void-completion": ["BRI", "CON", "SAT", "HUE", "RMI", "RMP", "FLP", "FLP", "TRN", "ROT", "RZD+RZU"],
    "voiced-completion": ["BRI", "CON", "SAT", "HUE", "RMI", "RMP", "FLP", "FLP", "TRN", "ROT", "RZD+RZU"],
    "void-completion-mondi": ["BRI", "CON", "SAT", "HUE", "RMI", "RMP", "FLP", "FLP", "TRN", "ROT", "RZD+RZU"],
    "standard": ["BRI", "CON", "SAT", "HUE", "FLP"],
    "void-standard": ["BRI", "CON", "SAT", "HUE", "FLP", "FLP"],
}
VOID = {"void-completion", "voiced-completion", "void-completion-mondi", "void-standard"}


def test_every_preset_is_tested() -> None:
    assert set(augundo.PRESETS) == set(EXPECTED_PRESETS)


@pytest.mark.parametrize("name", list(EXPECTED_PRESETS))
def test_preset_contents(name: str) -> None:
    pipe = augundo.preset(name)
    assert isinstance(pipe, augundo.Pipeline)
    assert pipe.codes == EXPECTED_PRESETS[name]
    assert all(t.p == 0.5 for t in pipe.transforms)  # "all augmentations are applied with a 50% probability"
    by_code = {t.code: t for t in pipe.transforms}
    for code in ("BRI", "CON", "SAT"):
        assert by_code[code].range == (0.5, 1.5)
    assert by_code["HUE"].range == (-0.1, 0.1)
    flips = [type(t).__name__ for t in pipe.transforms if t.code == "FLP"]
    assert ("VerticalFlip" in flips) == (name in VOID)  # vertical flips hurt on KITTI


def test_preset_ranges_follow_the_supplement() -> None:
    def rng(name, code):
        return [t for t in augundo.preset(name).transforms if code in t.codes][0]
    assert rng("kitti-mono", "ROT").range == (-30.0, 30.0) and rng("kitti-mono", "TRN").fraction == 0.3
    assert rng("void-mono", "ROT").range == (-10.0, 10.0) and rng("void-mono", "RZD").range == (0.8, 1.0)
    assert rng("kitti-completion", "ROT").range == (-20.0, 20.0)
    assert rng("kitti-completion", "RZD").range == (0.8, 1.2)  # one resize over the whole range
    for name in ("void-completion", "voiced-completion", "void-completion-mondi"):
        assert rng(name, "ROT").range == (-25.0, 25.0)
    assert rng("void-completion", "RZU").range == (0.6, 1.1)
    assert rng("voiced-completion", "RZU").range == (0.7, 1.1)
    assert rng("void-completion-mondi", "RZD").range == (0.6, 1.1)
    for name in ("kitti-completion", "void-completion", "voiced-completion", "void-completion-mondi"):
        assert rng(name, "RMI").range == (0.001, 0.005) and rng(name, "RMI").size == 5
        assert rng(name, "RMP").range == ((0.6, 0.95) if name == "void-completion-mondi" else (0.6, 0.7))
        assert rng(name, "TRN").fraction == 0.1


def _scales(pipe: augundo.Pipeline, n: int = 20000) -> torch.Tensor:
    out, record = pipe({"image": torch.rand(n, 3, 1, 1)}, generator=5)
    return record.zoom


def test_resize_is_one_decision_with_p_one_half() -> None:
    """kitti-completion's "resizing factors between 0.8 to 1.2": half the samples are resized, by a
    factor uniform over 0.8-1.2 (two independent ops resized 75%, and 25% got a product)."""
    pipe = augundo.Pipeline([t for t in augundo.preset("kitti-completion").transforms if "RZD" in t.codes])
    assert len(pipe) == 1
    s = _scales(pipe)
    resized = s[(s - 1).abs() > 1e-12]
    assert abs(len(resized) / len(s) - 0.5) < 0.015
    assert 0.8 <= float(resized.min()) < 0.801 and 1.199 < float(resized.max()) <= 1.2
    assert abs(float((resized < 1).double().mean()) - 0.5) < 0.02  # uniform: half of (0.8, 1.2) is below 1
    assert abs(float(resized.mean()) - 1.0) < 0.005


def test_disabling_one_resize_code_keeps_the_other_side() -> None:
    for off, lo, hi in (("RZD", 1.0, 1.2), ("RZU", 0.8, 1.0)):
        pipe = augundo.preset("kitti-completion", disable=[off, "ROT", "TRN", "FLP"])
        s = _scales(augundo.Pipeline([t for t in pipe.transforms if t.code in ("RZD", "RZU")]))
        resized = s[(s - 1).abs() > 1e-12]
        assert abs(len(resized) / len(s) - 0.5) < 0.015  # still one decision with p = 0.5
        assert lo <= float(resized.min()) and float(resized.max()) <= hi
    assert not any(t.code.startswith("RZ") for t in augundo.preset("kitti-completion", disable="RZD,RZU").transforms)


def test_preset_disable() -> None:
    pipe = augundo.preset("void-completion", disable=["FLP"])
    assert "FLP" not in pipe.codes
    assert not any(isinstance(t, (HorizontalFlip, VerticalFlip)) for t in pipe.transforms)
    assert pipe.codes == [c for c in EXPECTED_PRESETS["void-completion"] if c != "FLP"]
    pipe = augundo.preset("kitti-completion", disable=["ROT", "RMP", "BRI"])
    assert pipe.codes == ["CON", "SAT", "HUE", "RMI", "FLP", "TRN", "RZD+RZU"]
    assert augundo.preset("standard", disable=[]).codes == EXPECTED_PRESETS["standard"]
    # disabling everything leaves an identity pipeline
    pipe = augundo.preset("standard", disable=["BRI", "CON", "SAT", "HUE", "FLP"])
    assert len(pipe) == 0
    batch = make_batch()
    out, record = pipe(batch, generator=0)
    assert all(torch.equal(out[k], batch[k]) for k in batch)
    # disabling a code the preset doesn't use disables nothing, and says so (e.g. RZU in kitti-mono)
    with pytest.warns(UserWarning, match=r"preset 'kitti-mono' has no NOI, RZU: nothing disabled"):
        assert augundo.preset("kitti-mono", disable=["RZU", "NOI"]).codes == EXPECTED_PRESETS["kitti-mono"]
    with pytest.raises(ValueError, match="XYZ"):
        augundo.preset("kitti-mono", disable=["XYZ"])
    # each call builds fresh transforms
    assert augundo.preset("standard").transforms[0] is not augundo.preset("standard").transforms[0]


# --------------------------------------------------------------------------- hygiene


def _everything(first: str | None = None) -> augundo.Pipeline:
    ts = [Brightness((0.5, 1.5), p=1.0), Contrast((0.5, 1.5), p=1.0), Saturation((0.5, 1.5), p=1.0),
          Hue((-0.1, 0.1), p=1.0), Gamma((0.7, 1.3), p=1.0), GaussianNoise((0.01, 0.05), p=1.0),
          PatchRemoval((0.002, 0.005), p=1.0), PointRemoval((0.6, 0.7), p=1.0), HorizontalFlip(p=0.5),
          VerticalFlip(p=0.5), Translate(0.1, p=1.0), Rotate(p=1.0), ResizeDown(p=0.5), ResizeUp(p=0.5)]
    if first is not None:
        ts = [ALL_TRANSFORMS[first](1.0)] + ts
    return augundo.Pipeline(ts)


@pytest.mark.parametrize("first", [None, "Gamma", "GaussianNoise", "PatchRemoval", "HorizontalFlip"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.float64])
def test_inputs_not_modified_in_place(first, dtype) -> None:
    batch = make_batch()
    batch["image"] = batch["image"].to(dtype)
    batch["name"] = ["a", "b", "c", "d"]
    batch["extra"] = torch.arange(B)
    before = {k: (v.clone() if isinstance(v, torch.Tensor) else list(v)) for k, v in batch.items()}
    out, record = _everything(first)(batch, generator=1)
    for k, v in batch.items():
        if isinstance(v, torch.Tensor):
            assert torch.equal(v, before[k]), f"{k} modified in place"
            assert out[k].data_ptr() != v.data_ptr() or k == "extra"
        else:
            assert v == before[k]
    # other keys pass through untouched (the very objects)
    assert out["name"] is batch["name"] and out["extra"] is batch["extra"]
    # same keys, shapes and dtypes
    assert set(out) == set(batch)
    for k, v in batch.items():
        if isinstance(v, torch.Tensor):
            assert out[k].shape == v.shape and out[k].dtype == v.dtype, k
    pred = torch.rand(B, 1, H // 2, W // 2)
    pred_before = pred.clone()
    record.undo(pred)
    assert torch.equal(pred, pred_before)


def test_output_in_unit_range_and_finite() -> None:
    batch = make_batch()
    for seed in range(3):
        out, _ = _everything()(batch, generator=seed)
        y = out["image"]
        assert bool(torch.isfinite(y).all()) and float(y.min()) >= 0.0 and float(y.max()) <= 1.0
        assert bool((out["sparse_depth"] >= 0).all()) and bool((out["depth"] >= 0).all())


@pytest.mark.parametrize("size", [(32, 64), (33, 47), (96, 320)])
def test_output_size_equals_input_size(size) -> None:
    h, w = size
    batch = {"image": torch.rand(3, 3, h, w), "sparse_depth": torch.zeros(3, 1, h, w), "depth": torch.rand(3, 1, h, w)}
    out, record = _everything()(batch, generator=0)
    for k in batch:
        assert out[k].shape == batch[k].shape
    assert record.size == (h, w) and record.batch_size == 3


def test_contiguity_layouts_accepted() -> None:
    """channels_last and sliced (non-contiguous) inputs augment like their contiguous copies."""
    batch = make_batch()
    pipe = _everything()
    ref, _ = pipe(batch, generator=3)
    cl = dict(batch, image=batch["image"].contiguous(memory_format=torch.channels_last))
    out, _ = pipe(cl, generator=3)
    assert torch.allclose(out["image"], ref["image"], atol=1e-6)
    wide = torch.zeros(B, 3, H, 2 * W)
    wide[..., ::2] = batch["image"]
    sliced = dict(batch, image=wide[..., ::2])
    assert not sliced["image"].is_contiguous()
    out, _ = pipe(sliced, generator=3)
    assert torch.allclose(out["image"], ref["image"], atol=1e-6)


def test_patch_removal_accepts_permuted_layout() -> None:
    batch = make_batch()
    image_t = batch["image"].transpose(2, 3).contiguous().transpose(2, 3)  # same values, permuted strides
    pipe = augundo.Pipeline([PatchRemoval((0.004, 0.004), p=1.0)])
    ref, _ = pipe(batch, generator=0)
    out, _ = pipe(dict(batch, image=image_t), generator=0)
    assert torch.equal(out["image"], ref["image"])


def test_no_global_rng_state_touched() -> None:
    batch = make_batch()
    pipe = _everything()
    state = torch.get_rng_state()
    out1, _ = pipe(batch, generator=0)
    out2, _ = pipe(batch)  # fresh entropy, still no global RNG
    out3, _ = pipe(batch)
    assert torch.equal(torch.get_rng_state(), state)
    assert not torch.equal(out2["image"], out3["image"]), "generator=None must draw fresh parameters"


def test_record_is_immutable_from_outside() -> None:
    batch = make_batch()
    _, record = _everything()(batch, generator=0)
    m = record.matrix
    m.zero_()
    assert float(record.matrix.abs().sum()) > 0
    with pytest.raises(Exception):
        record.size = (1, 1)


def test_degenerate_batches() -> None:
    """One sample, and sparse maps with no points at all."""
    pipe = augundo.preset("void-completion")
    one_sample = make_batch(b=1)
    out, record = pipe(one_sample, generator=0)
    assert out["image"].shape == (1, 3, H, W) and record.batch_size == 1
    empty = dict(make_batch(), sparse_depth=torch.zeros(B, 1, H, W))
    out, _ = pipe(empty, generator=0)
    assert torch.equal(out["sparse_depth"], torch.zeros(B, 1, H, W))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu() -> None:
    pipe = augundo.Pipeline([Brightness(p=1.0), Contrast(p=1.0), Saturation(p=1.0), Hue(p=1.0), Gamma(p=1.0),
                             HorizontalFlip(p=0.5), Rotate(p=1.0), ResizeUp(p=0.5), PointRemoval(p=0.5)])
    batch = make_batch()
    cuda = {k: v.cuda() for k, v in batch.items()}
    out_c, rec_c = pipe(cuda, generator=3)
    out, rec = pipe(batch, generator=3)
    assert torch.equal(rec.matrix, rec_c.matrix)
    for k in batch:
        assert out_c[k].device.type == "cuda"
    assert torch.allclose(out_c["image"].cpu(), out["image"], atol=1e-4)
    assert torch.allclose(out_c["intrinsics"].cpu(), out["intrinsics"], atol=1e-4)
    replay = pipe.replay(cuda, rec_c)
    assert all(torch.equal(replay[k], out_c[k]) for k in batch)
    pred = torch.rand(B, 1, H // 2, W // 2)
    u_c, v_c = rec_c.undo(pred.cuda())
    u, v = rec.undo(pred)
    assert torch.allclose(u_c.cpu(), u, atol=1e-5) and float((v_c.cpu() != v).float().mean()) < 1e-3


# ---------------------------------------------------------------- mixed precision


def test_under_autocast_the_pipeline_computes_as_without_it() -> None:
    """Under torch.autocast (bf16-mixed training) Contrast raised "expected dtype c10::BFloat16 for
    `end`" whenever it was applied, and K' came back rounded to bfloat16 (fx 721.54 -> 720.0)."""
    k = torch.tensor([[721.54, 0, 609.6], [0, 721.54, 172.9], [0, 0, 1]]).repeat(2, 1, 1)
    for seed in range(6):
        batch = {"image": torch.rand(2, 3, 64, 224, generator=torch.Generator().manual_seed(seed)), "intrinsics": k}
        pipe = augundo.preset("kitti-completion")
        want, want_rec = pipe(batch, generator=seed)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            got, rec = pipe(batch, generator=seed)
            undone, valid = rec.undo(got["image"][:, :1])
        assert all(torch.equal(got[key], want[key]) for key in want), seed
        assert torch.equal(undone, want_rec.undo(want["image"][:, :1])[0]) and undone.dtype == torch.float32


def test_half_precision_intrinsics_are_computed_in_float32_and_rounded_once() -> None:
    _, record = augundo.Pipeline([Rotate(p=1.0), Resize(p=1.0), Translate(p=1.0)])(
        {"image": torch.rand(2, 3, 64, 224)}, generator=1)
    k = torch.tensor([[721.54, 0, 609.6], [0, 721.54, 172.9], [0, 0, 1]]).repeat(2, 1, 1)
    for dtype in (torch.float16, torch.bfloat16):
        kd = k.to(dtype)
        assert torch.equal(record.intrinsics(kd), record.intrinsics(kd.float()).to(dtype)), dtype

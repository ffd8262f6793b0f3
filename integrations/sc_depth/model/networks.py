"""SC-Depth v1's networks: ``DispResNet`` (depth) and ``PoseResNet`` (relative pose).

Both follow SC-SfMLearner-Release (``models/DispResNet.py``, ``models/PoseResNet.py``), whose
encoder and decoders come from Monodepth2, with the same module tree, so a released SC-Depth
checkpoint's ``state_dict`` loads with ``strict=True``:

- ``encoder.encoder.<torchvision ResNet key>`` (the ``fc`` layer is kept, unused, as released);
- ``DispResNet``: ``decoder.decoder.{0..9}.conv.conv.*`` (``upconv`` i = 4..0, two per level),
  ``decoder.decoder.{10..13}.conv.*`` (``dispconv`` scales 0..3);
- ``PoseResNet``: ``decoder.net.{0..3}.*`` (``squeeze``, ``pose 0``, ``pose 1``, ``pose 2``).

Input normalisation: the release normalises images in its data transform,
``(x - 0.45) / 0.225`` per channel, and feeds the networks the normalised tensors. Here the
networks take images in [0, 1] and apply that same normalisation first (``normalize_input=True``),
so ``net(x)`` equals the released ``net((x - 0.45) / 0.225)``. Pass ``normalize_input=False``
to feed already-normalised tensors. (The losses do the same on their side: see ``losses.py``.)
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .resnet import ResNet, ResNetEncoder, load_pretrained, resnet18, resnet50

__all__ = [
    "IMAGE_MEAN", "IMAGE_STD", "normalize_image", "ResNet", "ResNetEncoder", "resnet18", "resnet50",
    "load_pretrained", "DepthDecoder", "PoseDecoder", "DispResNet", "PoseResNet",
]

IMAGE_MEAN = 0.45
"""Per-channel mean of SC-Depth's input normalisation (all three channels)."""
IMAGE_STD = 0.225
"""Per-channel std of SC-Depth's input normalisation (all three channels)."""


def normalize_image(img: Tensor) -> Tensor:
    """SC-Depth's input normalisation ``(img - 0.45) / 0.225`` (img in [0, 1]; any shape)."""
    return (img - IMAGE_MEAN) / IMAGE_STD


def _check_images(img: Tensor, name: str, channels: int) -> None:
    if not isinstance(img, Tensor) or img.dim() != 4 or img.shape[1] != channels:
        shape = tuple(img.shape) if isinstance(img, Tensor) else type(img).__name__
        raise ValueError(f"`{name}` must be a (B, {channels}, H, W) tensor, got {shape}")
    h, w = img.shape[2], img.shape[3]
    if h % 32 or w % 32 or h < 64 or w < 64:  # the decoder reflection-pads the 1/32 features by 1
        raise ValueError(f"`{name}` height and width must be multiples of 32 and at least 64, got {(h, w)}")


class _Conv3x3(nn.Module):
    """Reflection-pad by 1, then a 3x3 convolution with bias (Monodepth2's ``Conv3x3``)."""

    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(in_ch, out_ch, 3)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(self.pad(x))

    def forward_taps(self, x: Tensor) -> Tensor:
        """``forward(x)`` for a one-output-channel convolution (the disparity heads), by taps.

        A 3x3 convolution to one channel is nine 1x1 convolutions (one per kernel tap) whose
        outputs are summed at the tap's offset. The nine tap maps come from one 1x1 convolution
        to nine channels, which the CPU kernels run near their full rate (a convolution to a
        single channel runs at a tenth of it), and the reflection padding is applied to the nine
        tap maps instead of the input channels (padding commutes with a 1x1 convolution). Same
        sums of products in another order: float rounding only. The nine maps are summed in at
        least float32 and the result has the dtype ``forward`` would give (half and bfloat16
        modules, autocast).
        """
        conv = self.conv
        b, c, h, w = x.shape
        taps = conv.weight[0].permute(1, 2, 0).reshape(9, c, 1, 1)  # tap 3 * i + j = kernel (i, j)
        z = F.conv2d(x, taps)
        y = F.pad(z, (1, 1, 1, 1), mode="reflect")  # (autocast runs the padding in float32)
        acc = torch.promote_types(z.dtype, torch.float32)
        out = y[:, 0:1, 0:h, 0:w].to(acc) + conv.bias.to(acc).view(1, 1, 1, 1)
        for t in range(1, 9):
            i, j = divmod(t, 3)
            out += y[:, t:t + 1, i:i + h, j:j + w]
        return out.to(z.dtype)


# Rows (or columns) of the 2x2 kernels that a 3x3 kernel becomes on a x2 nearest-upsampled input:
# an even output row reads input rows (i-1, i) with kernel rows [k0, k1 + k2], an odd one rows
# (i, i+1) with [k0 + k1, k2].
_PHASE_ROWS = ((1.0, 0.0, 0.0), (0.0, 1.0, 1.0)), ((1.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _elu_(x: Tensor) -> Tensor:
    """ELU of ``x`` in place (alpha 1), as ``exp(min(x, 0)) - 1 + max(x, 0)``: the eval path's ELU.

    PyTorch's CPU ELU evaluates ``expm1``, several times slower than ``exp``: ``F.elu`` takes 2.1 ms
    on the 16x128x416 map of the finest level, this 1.5 ms with its clamps and adds (1 thread, Zen 3).
    The difference from ``F.elu`` is ``exp``'s rounding near 1: at most 2^-24 (6e-8) absolute for
    x < 0 (measured over 3e6 values), none for x >= 0; NaN and +-inf map as in ``F.elu``.
    """
    neg = x.clamp(max=0).exp_().sub_(1)
    return x.clamp_(min=0).add_(neg)


class _ConvBlock(nn.Module):
    """``_Conv3x3`` followed by ELU (Monodepth2's ``ConvBlock``)."""

    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.conv = _Conv3x3(in_ch, out_ch)
        self.nonlin = nn.ELU(inplace=True)
        self._phase_cache: tuple[Tensor, Tensor, Tensor | None] | None = None  # weight copy, phases, skip

    def forward(self, x: Tensor) -> Tensor:
        return self.nonlin(self.conv(x))

    def forward_eval(self, x: Tensor) -> Tensor:
        """``forward(x)`` with the eval path's ELU (:func:`_elu_`); for use without autograd."""
        return _elu_(self.conv(x))

    def forward_upsampled(self, x: Tensor, skip: Tensor | None) -> Tensor:
        """``forward(cat([nearest_x2(x), skip]))`` without building the upsampled tensor.

        A 3x3 convolution of a x2 nearest-upsampled map is, at each of the four output phases
        (row and column parity), a 2x2 convolution of the map itself (``_PHASE_ROWS``), and the
        reflection padding of the upsampled map is the replicate padding of the map. So the
        upsampled channels cost 16 multiply-accumulates per pixel of the (h+1) x (w+1) padded map
        and output channel, instead of 36 per input pixel, and the concatenation is not built.
        The skip channels go through their part of the 3x3 kernel as before. Same sums of products
        in another order: float rounding (relative ~1e-7 in float32, 1e-12 absolute in float64 in
        tests/test_networks.py).
        """
        conv = self.conv.conv
        b, ca, h, w = x.shape
        o = conv.out_channels
        phase_w, skip_w = self._split_weight(conv.weight, ca)
        padded = F.pad(x, (1, 1, 1, 1), mode="replicate")
        if skip is None:  # each output pixel is one phase's: the bias goes into the phases, copied once
            phases = F.conv2d(padded, phase_w, conv.bias.repeat(4))
            out = x.new_empty(b, o, 2 * h, 2 * w)
        else:
            phases = F.conv2d(padded, phase_w)
            out = F.conv2d(F.pad(skip, (1, 1, 1, 1), mode="reflect"), skip_w, conv.bias)
        grid = out.view(b, o, h, 2, w, 2)
        put = Tensor.copy_ if skip is None else Tensor.add_
        for a in (0, 1):
            for c in (0, 1):
                k = 2 * a + c
                put(grid[:, :, :, a, :, c], phases[:, k * o:(k + 1) * o, a:a + h, c:c + w])
        return _elu_(out)

    def _split_weight(self, weight: Tensor, ca: int) -> tuple[Tensor, Tensor | None]:
        """The four 2x2 kernels of the upsampled channels, (4 * out, ca, 2, 2), and the skip channels'
        3x3 kernel (None without skip channels); cached while the weight holds the same values.

        The cache keeps a copy of the weight and compares it with ``torch.equal`` on every call: a
        fused optimiser step or an edit through ``weight.data`` changes the values without raising
        the tensor's version counter, so no cheaper key would be safe.
        """
        cache = self._phase_cache
        fresh = (cache is not None and cache[1].shape[1] == ca and cache[0].shape == weight.shape
                 and cache[0].dtype == weight.dtype and cache[0].device == weight.device
                 and torch.equal(cache[0], weight))
        if not fresh:
            with torch.inference_mode(False), torch.no_grad(), torch.autocast(weight.device.type, enabled=False):
                w = weight.detach().clone()
                rows = torch.tensor(_PHASE_ROWS, dtype=w.dtype, device=w.device)  # (2, 2, 3)
                k = torch.einsum("ary,ocyx,bsx->abocrs", rows, w[:, :ca], rows)
                phase = k.reshape(4 * w.shape[0], ca, 2, 2).contiguous()
                skip = w[:, ca:].clone() if ca < w.shape[1] else None
            self._phase_cache = cache = (w, phase, skip)
        return cache[1], cache[2]


class DepthDecoder(nn.Module):
    """Monodepth2 disparity decoder as used by SC-Depth: ``disp = 10 * sigmoid(z) + 0.01``.

    Five levels i = 4..0: ConvBlock, x2 upsampling, concatenation with encoder feature i-1
    (skip), ConvBlock; a 1-channel ``_Conv3x3`` head at levels 0..3. Disparity lies in
    (0.01, 10.01), so depth = 1 / disp lies in (0.0999, 100).

    Args:
        num_ch_enc: encoder channels (five ints).
        upsample_mode: ``"nearest"`` as in SC-SfMLearner-Release (``"bilinear"`` is sc_depth_pl's).

    Shape:
        - Input: the five encoder features of an (B, 3, H, W) image.
        - Output: four disparities, finest first: (B, 1, H / 2^s, W / 2^s), s = 0..3; with
          ``finest_only=True`` the first alone, ``[(B, 1, H, W)]``: the three coarser heads are
          not computed (the release computes them in eval mode too and drops them).

    Without autograd (``torch.is_grad_enabled()`` false: ``torch.no_grad``, ``inference_mode``;
    whatever ``module.training`` says), with nearest upsampling and ``fast_eval`` true (the
    default), each upsample + concatenate + ConvBlock runs as :meth:`_ConvBlock.forward_upsampled`,
    on the CPU each disparity head as :meth:`_Conv3x3.forward_taps` (the same sums of products in
    another order), and every ELU as :func:`_elu_` (through ``exp``): the results differ from the
    release's operations by float rounding only. With autograd on (training), and always with
    ``decoder.fast_eval = False``, the release's operations run, bit-identical to it. Forward hooks
    on the ConvBlocks and on the heads do not fire on the eval path (those modules are not called;
    the convolutions inside the ``upconv (i, 0)`` blocks are).
    """

    alpha = 10.0
    beta = 0.01
    phase_min_pixels = 200
    """Smallest map (h * w, before upsampling) whose upconv takes the eval path's phase convolutions:
    on the coarser maps the phase convolutions and the cache's weight comparison cost more than
    they save (measured per block, batch 1, 1 thread, Zen 3: the 8x26 map of 128x416 saves 1.6 of
    9.9 ms, the 8x28 map of 64x224 0.3 of 2.4 ms, the 4x13 and 4x14 maps lose 0.3-0.9 ms)."""
    num_ch_dec = (16, 32, 64, 128, 256)
    scales = (0, 1, 2, 3)

    def __init__(self, num_ch_enc: tuple[int, ...] | list[int], upsample_mode: str = "nearest") -> None:
        super().__init__()
        if len(num_ch_enc) != 5:
            raise ValueError(f"num_ch_enc must list 5 channel counts, got {num_ch_enc!r}")
        if upsample_mode not in ("nearest", "bilinear"):
            raise ValueError(f"upsample_mode must be 'nearest' or 'bilinear', got {upsample_mode!r}")
        self.upsample_mode = upsample_mode
        self.fast_eval = True
        enc, dec = [int(c) for c in num_ch_enc], self.num_ch_dec
        blocks: list[nn.Module] = []
        for i in range(4, -1, -1):  # order = the release's OrderedDict order, hence its keys
            blocks.append(_ConvBlock(enc[-1] if i == 4 else dec[i + 1], dec[i]))  # ("upconv", i, 0)
            blocks.append(_ConvBlock(dec[i] + (enc[i - 1] if i > 0 else 0), dec[i]))  # ("upconv", i, 1)
        blocks += [_Conv3x3(dec[s], 1) for s in self.scales]  # ("dispconv", s)
        self.decoder = nn.ModuleList(blocks)

    def _upsample(self, x: Tensor) -> Tensor:
        if self.upsample_mode == "nearest":
            return F.interpolate(x, scale_factor=2, mode="nearest")
        return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)

    def forward(self, features: list[Tensor], finest_only: bool = False) -> list[Tensor]:
        x, disps = features[-1], []
        phases = self.fast_eval and self.upsample_mode == "nearest" and not torch.is_grad_enabled()  # class doc
        taps = phases and x.device.type == "cpu"  # the heads' fast path closes a gap of the CPU kernels
        for k, i in enumerate(range(4, -1, -1)):
            first, second = self.decoder[2 * k], self.decoder[2 * k + 1]
            x = first.forward_eval(x) if phases else first(x)
            skip = features[i - 1] if i > 0 else None
            if phases and x.shape[-2] * x.shape[-1] >= self.phase_min_pixels:
                x = second.forward_upsampled(x, skip)
            else:
                x = self._upsample(x)
                x = x if skip is None else torch.cat([x, skip], dim=1)
                x = second.forward_eval(x) if phases else second(x)
            if i in self.scales and (i == 0 or not finest_only):
                head = self.decoder[10 + i]
                z = head.forward_taps(x) if taps else head(x)
                disps.append(self.alpha * torch.sigmoid(z) + self.beta)
        return disps[::-1]


class PoseDecoder(nn.Module):
    """Monodepth2 / SC-Depth pose decoder: 6 numbers ``0.01 * mean_HW(conv(...))``.

    ``squeeze`` 1x1 (C -> 256) + ReLU, ``pose 0`` 3x3 + ReLU, ``pose 1`` 3x3 + ReLU,
    ``pose 2`` 1x1 (256 -> 6), global mean over H and W, times 0.01.

    Shape:
        - Input: the five features of the 2-image encoder (only the last is used).
        - Output: (B, 6) = [tx, ty, tz, rx, ry, rz] (Euler angles in radians).
    """

    def __init__(self, num_ch_enc: tuple[int, ...] | list[int]) -> None:
        super().__init__()
        self.net = nn.ModuleList([
            nn.Conv2d(int(num_ch_enc[-1]), 256, 1),  # squeeze
            nn.Conv2d(256, 256, 3, 1, 1),  # pose 0
            nn.Conv2d(256, 256, 3, 1, 1),  # pose 1
            nn.Conv2d(256, 6, 1),  # pose 2
        ])

    def forward(self, features: list[Tensor]) -> Tensor:
        out = F.relu(self.net[0](features[-1]))
        out = F.relu(self.net[1](out))
        out = F.relu(self.net[2](out))
        out = self.net[3](out).mean(3).mean(2)
        return 0.01 * out.view(-1, 6)


class DispResNet(nn.Module):
    """SC-Depth's depth network: ResNet encoder + :class:`DepthDecoder`.

    Args:
        num_layers: 18 or 50 (encoder depth).
        pretrained: optional path to a torchvision ImageNet ``state_dict`` file for the encoder
            (nothing is downloaded; ``None`` = random init, the release's ``--with-pretrain 0``).
        normalize_input: apply ``(x - 0.45) / 0.225`` first (inputs in [0, 1]); see the module doc.
        upsample_mode: decoder upsampling, ``"nearest"`` as released.

    Shape:
        - Input: (B, 3, H, W) float in [0, 1], H and W multiples of 32, at least 64.
        - Output: a list of disparities in (0.01, 10.01). In training mode the four scales
          [(B, 1, H, W), (B, 1, H/2, W/2), (B, 1, H/4, W/4), (B, 1, H/8, W/8)]; in eval mode only
          the finest, ``[(B, 1, H, W)]`` (the release returns that tensor bare; a one-element
          list keeps the return type fixed). Depth is ``1 / disp``.
    """

    def __init__(
        self, num_layers: int = 18, pretrained: str | None = None, *,
        normalize_input: bool = True, upsample_mode: str = "nearest",
    ) -> None:
        super().__init__()
        self.normalize_input = normalize_input
        self.encoder = ResNetEncoder(num_layers, num_input_images=1, pretrained=pretrained)
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, upsample_mode=upsample_mode)

    def forward(self, img: Tensor) -> list[Tensor]:
        _check_images(img, "img", 3)
        x = normalize_image(img) if self.normalize_input else img
        return self.decoder(self.encoder(x), finest_only=not self.training)


class PoseResNet(nn.Module):
    """SC-Depth's pose network: 2-image ResNet encoder (6 input channels) + :class:`PoseDecoder`.

    ``pose_net(A, B)`` is the rigid motion taking 3D points from camera A's frame to camera B's
    (``pose_vec2mat`` of it is [R | t] with X_B = R X_A + t); SC-Depth uses it to warp B into A.
    The release always trains the pose net with ResNet-18.

    Args:
        num_layers: 18 or 50.
        pretrained: optional torchvision ImageNet ``state_dict`` file; ``conv1`` is repeated for
            the two frames and halved (see :func:`load_pretrained`).
        normalize_input: apply ``(x - 0.45) / 0.225`` to both frames first (inputs in [0, 1]).

    Shape:
        - Input: img1, img2 each (B, 3, H, W) float in [0, 1], H and W multiples of 32, at least 64.
        - Output: (B, 6) = [tx, ty, tz, rx, ry, rz] (already scaled by 0.01).
    """

    def __init__(self, num_layers: int = 18, pretrained: str | None = None, *, normalize_input: bool = True) -> None:
        super().__init__()
        self.normalize_input = normalize_input
        self.encoder = ResNetEncoder(num_layers, num_input_images=2, pretrained=pretrained)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc)

    def forward(self, img1: Tensor, img2: Tensor) -> Tensor:
        _check_images(img1, "img1", 3)
        _check_images(img2, "img2", 3)
        if img1.shape != img2.shape:
            raise ValueError(f"`img1` and `img2` must have the same shape, got {tuple(img1.shape)} and {tuple(img2.shape)}")
        x = torch.cat([img1, img2], dim=1)
        if self.normalize_input:
            x = normalize_image(x)
        return self.decoder(self.encoder(x))

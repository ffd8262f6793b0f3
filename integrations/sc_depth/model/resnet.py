"""ResNet-18/50 in plain torch, with torchvision's parameter names, and its ImageNet loader.

SC-Depth builds its depth and pose encoders from torchvision's ``resnet18`` / ``resnet50``
(Monodepth2's ``ResnetEncoder``). This project does not depend on torchvision, so the two
architectures are written out here with *exactly* torchvision's module tree, hence its
state-dict keys (``conv1``, ``bn1``, ``layer1.0.conv1``, ..., ``layer2.0.downsample.0``,
``downsample.1``, ``fc``) and its initialisation (Kaiming-normal fan-out convolutions,
BatchNorm weight 1 / bias 0). An ImageNet checkpoint saved by torchvision (a plain
``state_dict`` file) therefore loads 1:1 with :func:`load_pretrained`; nothing is downloaded.

The bottleneck puts its stride on the 3x3 convolution ("ResNet v1.5"), as torchvision does.
"""
from __future__ import annotations

import os
from collections.abc import Mapping

import torch
from torch import Tensor, nn

__all__ = ["MaxPool3x3", "BasicBlock", "Bottleneck", "ResNet", "ResNetEncoder", "resnet18", "resnet50", "load_pretrained"]

# num_layers -> (block type, blocks per stage); only the two depths SC-Depth trains with.
_ARCHS: dict[int, tuple[str, tuple[int, int, int, int]]] = {
    18: ("basic", (2, 2, 2, 2)),
    50: ("bottleneck", (3, 4, 6, 3)),
}


class MaxPool3x3(nn.MaxPool2d):
    """torchvision's stem pooling, ``nn.MaxPool2d(3, stride=2, padding=1)``, faster without autograd.

    With no gradient to record (``torch.no_grad``, ``inference_mode``, or an input that does not
    require one) the 3x3 maximum is taken as a row maximum then a column maximum over strided
    slices: the same elements compared, so bit-identical outputs (NaN included), faster than the
    ATen kernel on a contiguous CPU tensor (64x64x208, 1 thread: 9.7 -> 1.0 ms on an Intel Xeon,
    about 4x on an AMD EPYC Zen 3). In
    training the ATen kernel runs, so the backward routes each gradient to one argmax as the
    release's does (an elementwise maximum would split it between ties).
    """

    def __init__(self) -> None:
        super().__init__(kernel_size=3, stride=2, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        if (torch.is_grad_enabled() and x.requires_grad) or x.dim() != 4:
            return super().forward(x)
        return _max3_stride2(_max3_stride2(x, 2), 3)


def _max3_stride2(x: Tensor, dim: int) -> Tensor:
    """max(x[2i-1], x[2i], x[2i+1]) along ``dim``, out-of-range neighbours left out (padding 1)."""
    even, odd = x[(slice(None),) * dim + (slice(0, None, 2),)], x[(slice(None),) * dim + (slice(1, None, 2),)]
    n, m = even.shape[dim], odd.shape[dim]  # n = m, or m + 1 for an odd length
    out = even.clone()
    head = out.narrow(dim, 0, m)  # x[2i] against x[2i+1]
    torch.maximum(head, odd, out=head)
    rest = out.narrow(dim, 1, n - 1)  # and against x[2i-1]
    torch.maximum(rest, odd.narrow(dim, 0, n - 1), out=rest)
    return out


def _conv3x3(in_ch: int, out_ch: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_ch, out_ch, kernel_size=3, stride=stride, padding=1, bias=False)


def _conv1x1(in_ch: int, out_ch: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_ch, out_ch, kernel_size=1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual connection (ResNet-18/34)."""

    expansion = 1

    def __init__(self, in_ch: int, planes: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = _conv3x3(in_ch, planes, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1x1 -> 3x3 (strided) -> 1x1 x4 with a residual connection (ResNet-50+)."""

    expansion = 4

    def __init__(self, in_ch: int, planes: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = _conv1x1(in_ch, planes)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = _conv3x3(planes, planes, stride)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = _conv1x1(planes, planes * self.expansion)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """torchvision's ResNet (same modules, names and init), with ``3 * num_input_images`` input channels.

    ``num_input_images > 1`` is Monodepth2's ``ResNetMultiImageInput``: only ``conv1`` is wider.

    Args:
        num_layers: 18 or 50.
        num_input_images: frames stacked along channels (1 for depth, 2 for pose).
        num_classes: size of the (unused by SC-Depth, but kept for key parity) ``fc`` layer.

    Shape:
        - Input: (B, 3 * num_input_images, H, W).
        - Output: (B, num_classes) logits (the encoders call the stages directly instead).
    """

    def __init__(self, num_layers: int = 18, num_input_images: int = 1, num_classes: int = 1000) -> None:
        super().__init__()
        if num_layers not in _ARCHS:
            raise ValueError(f"num_layers must be one of {sorted(_ARCHS)}, got {num_layers!r}")
        if not isinstance(num_input_images, int) or num_input_images < 1:
            raise ValueError(f"num_input_images must be a positive int, got {num_input_images!r}")
        kind, blocks = _ARCHS[num_layers]
        block: type[BasicBlock] | type[Bottleneck] = BasicBlock if kind == "basic" else Bottleneck
        self.num_layers = num_layers
        self.num_input_images = num_input_images
        self._in_ch = 64
        self.conv1 = nn.Conv2d(3 * num_input_images, 64, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = MaxPool3x3()
        self.layer1 = self._make_layer(block, 64, blocks[0], stride=1)
        self.layer2 = self._make_layer(block, 128, blocks[1], stride=2)
        self.layer3 = self._make_layer(block, 256, blocks[2], stride=2)
        self.layer4 = self._make_layer(block, 512, blocks[3], stride=2)
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.fc = nn.Linear(512 * block.expansion, num_classes)
        for m in self.modules():  # torchvision's init (fc keeps nn.Linear's default)
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.constant_(m.weight, 1.0)
                nn.init.constant_(m.bias, 0.0)

    def _make_layer(self, block: type[BasicBlock] | type[Bottleneck], planes: int, n: int, stride: int) -> nn.Sequential:
        out_ch = planes * block.expansion
        downsample = None
        if stride != 1 or self._in_ch != out_ch:  # R50's layer1 has a stride-1 downsample
            downsample = nn.Sequential(_conv1x1(self._in_ch, out_ch, stride), nn.BatchNorm2d(out_ch))
        layers: list[nn.Module] = [block(self._in_ch, planes, stride, downsample)]
        self._in_ch = out_ch
        layers += [block(out_ch, planes) for _ in range(1, n)]
        return nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.fc(torch.flatten(self.avgpool(x), 1))


def resnet18(num_input_images: int = 1) -> ResNet:
    """torchvision-compatible ResNet-18 (11,689,512 parameters for one input image)."""
    return ResNet(18, num_input_images)


def resnet50(num_input_images: int = 1) -> ResNet:
    """torchvision-compatible ResNet-50 (25,557,032 parameters for one input image)."""
    return ResNet(50, num_input_images)


class ResNetEncoder(nn.Module):
    """Monodepth2 / SC-Depth ``ResnetEncoder``: the five feature maps of a ResNet.

    The ResNet is held as ``self.encoder`` so the state-dict keys are SC-Depth's
    (``encoder.<torchvision key>`` here, ``encoder.encoder.<torchvision key>`` inside the nets).
    No input normalisation happens here (SC-Depth normalises outside the encoder).

    Args:
        num_layers: 18 or 50.
        num_input_images: frames stacked along channels.
        pretrained: optional path to a torchvision ImageNet ``state_dict`` file (see :func:`load_pretrained`).

    Attributes:
        num_ch_enc: channels of the five features, ``(64, 64, 128, 256, 512)`` for R18 and
            ``(64, 256, 512, 1024, 2048)`` for R50.

    Shape:
        - Input: (B, 3 * num_input_images, H, W).
        - Output: five tensors (B, num_ch_enc[k], H / 2^(k+1), W / 2^(k+1)), k = 0..4
          (exact halvings when H, W are multiples of 32).
    """

    def __init__(self, num_layers: int = 18, num_input_images: int = 1, pretrained: str | None = None) -> None:
        super().__init__()
        self.encoder = ResNet(num_layers, num_input_images)
        mult = 4 if num_layers == 50 else 1
        self.num_ch_enc: tuple[int, ...] = (64, 64 * mult, 128 * mult, 256 * mult, 512 * mult)
        if pretrained is not None:
            load_pretrained(self, pretrained)

    def forward(self, x: Tensor) -> list[Tensor]:
        e = self.encoder
        f0 = e.relu(e.bn1(e.conv1(x)))
        f1 = e.layer1(e.maxpool(f0))
        f2 = e.layer2(f1)
        f3 = e.layer3(f2)
        return [f0, f1, f2, f3, e.layer4(f3)]


def _find_resnet(module: nn.Module) -> ResNet:
    """The ResNet inside a ResNet, a ResNetEncoder, or a net whose ``.encoder`` is a ResNetEncoder."""
    if isinstance(module, ResNet):
        return module
    if isinstance(module, ResNetEncoder):
        return module.encoder
    inner = getattr(module, "encoder", None)
    if isinstance(inner, ResNetEncoder):
        return inner.encoder
    raise TypeError(
        "load_pretrained: module must be a ResNet, a ResNetEncoder or a network with an `.encoder` "
        f"ResNetEncoder (DispResNet, PoseResNet), got {type(module).__name__}"
    )


def _read_state_dict(path: str | os.PathLike[str]) -> dict[str, Tensor]:
    if not os.path.isfile(path):
        raise FileNotFoundError(f"load_pretrained: no checkpoint file at {os.fspath(path)!r}")
    try:
        loaded = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling errors come in many types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""  # torch adds paragraphs of advice
        raise ValueError(f"load_pretrained: cannot read {os.fspath(path)!r} as a torch state_dict "
                         f"({type(exc).__name__}: {first})") from exc
    if not isinstance(loaded, Mapping) or not all(isinstance(v, Tensor) for v in loaded.values()):
        raise ValueError(
            f"load_pretrained: {os.fspath(path)!r} must hold a plain state_dict (a mapping of names to tensors), "
            f"as torchvision's ImageNet files do; got {type(loaded).__name__}"
        )
    return dict(loaded)


def load_pretrained(module: nn.Module, path: str | os.PathLike[str]) -> None:
    """Load a torchvision-named ImageNet ResNet ``state_dict`` file into an encoder, in place.

    Strict about the encoder: every key except ``fc.*`` must be present with the right shape
    and no unknown key may appear (``*.num_batches_tracked`` may be absent, as in older torchvision
    files). ``fc.*`` is ignored. For a multi-image encoder (the pose net, 6 input channels) the
    3-channel ``conv1.weight`` is repeated ``num_input_images`` times along the input channels
    and divided by ``num_input_images``, as Monodepth2 / SC-Depth do.

    Args:
        module: a :class:`ResNet`, a :class:`ResNetEncoder`, or a network with an ``.encoder``
            ResNetEncoder (``DispResNet``, ``PoseResNet``).
        path: file written by ``torch.save(torchvision_resnet.state_dict(), path)``.

    Raises:
        FileNotFoundError: ``path`` does not exist (the message names it).
        ValueError: the file is unreadable or its keys/shapes do not match (names the path and the keys).
        TypeError: ``module`` holds no ResNet encoder.
    """
    net = _find_resnet(module)
    state = {k: v for k, v in _read_state_dict(path).items() if not k.startswith("fc.")}
    target = {k: v for k, v in net.state_dict().items() if not k.startswith("fc.")}
    n = net.num_input_images
    w = state.get("conv1.weight")
    if n > 1 and w is not None and w.dim() == 4 and w.shape[1] == 3:
        state["conv1.weight"] = torch.cat([w] * n, dim=1) / n
    missing = [k for k in target if k not in state and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in state if k not in target]
    wrong = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(target[k].shape)}"
             for k in target if k in state and state[k].shape != target[k].shape]
    if missing or unexpected or wrong:
        parts = [f"missing {missing[:8]}" if missing else "", f"unexpected {unexpected[:8]}" if unexpected else "",
                 f"shape mismatch {wrong[:8]}" if wrong else ""]
        raise ValueError(
            f"load_pretrained: {os.fspath(path)!r} does not match a torchvision resnet{net.num_layers}: "
            + "; ".join(p for p in parts if p)
        )
    net.load_state_dict(state, strict=False)

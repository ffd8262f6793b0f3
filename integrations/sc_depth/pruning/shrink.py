"""Physically smaller networks from filter pruning, and the export files (``export --shrink``).

A filter-pruned 3x3 convolution's removed output channels are exactly zero after its BatchNorm
(the fine-tuning masks the BatchNorm weight and bias of a removed filter too, :mod:`.admm`). So:

- ``conv1`` of a basic block: the removed filters, their BatchNorm entries and the matching input
  channels of ``conv2`` are deleted (ReLU(0) = 0, so ``conv2`` read only zeros from them);
- ``conv2`` of a basic block feeds the residual sum, whose width the next block expects. The shrunk
  block computes only the kept channels and adds them into the identity at their indices,
  ``identity.index_add(1, kept, out)``; a removed channel is ``identity + 0`` in the masked network,
  i.e. exactly the identity, so the block's output is unchanged and the next block stays as it is.
- ``conv2`` of a bottleneck (ResNet-50): its filters, BatchNorm entries and ``conv3``'s input channels.

The outputs equal the masked network's up to the summation order of the smaller convolutions
(tests/test_pruning.py: identical in float64 to 1e-10, float32 to 1e-5; tests/test_pruning_train.py
checks ``export --shrink`` files the same way).
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from ..model.networks import DispResNet, PoseResNet
from ..model.resnet import BasicBlock, Bottleneck
from ..runfiles import checkpoint_layers
from .layers import encoder_of

__all__ = ["ShrunkBasicBlock", "ShrunkBottleneck", "kept_channels", "shrink", "build_networks", "NET_KEYS"]

NET_KEYS = {"depth": "depth_net", "pose": "pose_net"}


def _conv(src: nn.Conv2d, out_idx: Tensor | None, in_idx: Tensor | None) -> nn.Conv2d:
    w = src.weight.detach()
    w = w if out_idx is None else w[out_idx]
    w = w if in_idx is None else w[:, in_idx]
    conv = nn.Conv2d(w.shape[1], w.shape[0], src.kernel_size, src.stride, src.padding, bias=False)
    conv.weight = nn.Parameter(w.clone())
    return conv.to(src.weight.device, src.weight.dtype)


def _bn(src: nn.BatchNorm2d, idx: Tensor) -> nn.BatchNorm2d:
    bn = nn.BatchNorm2d(len(idx), eps=src.eps, momentum=src.momentum).to(src.weight.device, src.weight.dtype)
    with torch.no_grad():
        for name in ("weight", "bias"):
            getattr(bn, name).copy_(getattr(src, name)[idx])
        for name in ("running_mean", "running_var"):
            getattr(bn, name).copy_(getattr(src, name)[idx])
        bn.num_batches_tracked.copy_(src.num_batches_tracked)
    return bn


class ShrunkBasicBlock(nn.Module):
    """A BasicBlock without its removed filters; the output keeps the block's full width (module doc)."""

    def __init__(self, block: BasicBlock, keep1: Tensor, keep2: Tensor) -> None:
        super().__init__()
        self.conv1 = _conv(block.conv1, keep1, None)
        self.bn1 = _bn(block.bn1, keep1)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv(block.conv2, keep2, keep1)
        self.bn2 = _bn(block.bn2, keep2)
        self.downsample = block.downsample
        self.width = block.conv2.out_channels
        self.register_buffer("kept", keep2.clone(), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.bn2(self.conv2(self.relu(self.bn1(self.conv1(x)))))
        if len(self.kept) == self.width:
            return self.relu(out + identity)
        return self.relu(identity.index_add(1, self.kept, out))


class ShrunkBottleneck(nn.Module):
    """A Bottleneck whose 3x3 ``conv2`` lost filters: conv2, bn2 and conv3's inputs shrink."""

    def __init__(self, block: Bottleneck, keep2: Tensor) -> None:
        super().__init__()
        self.conv1, self.bn1 = block.conv1, block.bn1
        self.conv2 = _conv(block.conv2, keep2, None)
        self.bn2 = _bn(block.bn2, keep2)
        self.conv3 = _conv(block.conv3, None, keep2)
        self.bn3 = block.bn3
        self.relu = nn.ReLU(inplace=True)
        self.downsample = block.downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        return self.relu(self.bn3(self.conv3(out)) + identity)


def kept_channels(masks: dict[str, Tensor]) -> dict[str, dict[str, list[int]]]:
    """``{"depth.layer1.0.conv1": mask, ...}`` -> ``{"depth": {"layer1.0.conv1": [kept filters], ...}}``."""
    out: dict[str, dict[str, list[int]]] = {}
    for name, mask in masks.items():
        net, key = name.split(".", 1)
        out.setdefault(net, {})[key] = torch.nonzero(mask.flatten(1).any(1)).flatten().tolist()
    return out


def shrink(net: nn.Module, channels: dict[str, list[int]]) -> nn.Module:
    """Replace, in place, every block named in ``channels`` (``"layer1.0.conv1": kept, ...``) by its shrunk form."""
    res = encoder_of(net)
    blocks: dict[str, dict[str, list[int]]] = {}
    for key, kept in channels.items():
        stage_block, slot = key.rsplit(".", 1)
        blocks.setdefault(stage_block, {})[slot] = kept
    for stage_block, slots in blocks.items():
        stage, i = stage_block.split(".")
        block = getattr(res, stage)[int(i)]
        dev = next(block.parameters()).device

        def idx(slot: str, width: int) -> Tensor:
            return torch.tensor(slots.get(slot, range(width)), dtype=torch.long, device=dev)

        if isinstance(block, BasicBlock):
            new: nn.Module = ShrunkBasicBlock(block, idx("conv1", block.conv1.out_channels),
                                              idx("conv2", block.conv2.out_channels))
        elif isinstance(block, Bottleneck):
            new = ShrunkBottleneck(block, idx("conv2", block.conv2.out_channels))
        else:
            raise TypeError(f"{stage_block}: cannot shrink a {type(block).__name__}")
        getattr(res, stage)[int(i)] = new.train(block.training)
    return net


def build_networks(export: dict, device: torch.device | str = "cpu") -> tuple[DispResNet, PoseResNet]:
    """The depth and pose networks of an export file's dict (shrunk or dense), weights loaded, in eval mode.

    ValueError when its options name a depth encoder other than ResNet18 or ResNet50.
    """
    depth_net = DispResNet(checkpoint_layers(export, "the export dict"))
    pose_net = PoseResNet(18)
    channels = export.get("channels") or {}
    for net_name, net in (("depth", depth_net), ("pose", pose_net)):
        if channels.get(net_name):
            shrink(net, channels[net_name])
    depth_net.load_state_dict(export["depth_net"])
    pose_net.load_state_dict(export["pose_net"])
    return depth_net.to(device).eval(), pose_net.to(device).eval()

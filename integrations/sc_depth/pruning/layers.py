"""Which layers are pruned: the 3x3 convolutions of the ResNet encoders, each with the BatchNorm after it.

For ResNet-18 these are the 16 convolutions of the basic blocks (``layerN.i.conv1`` and ``conv2``),
the layers the thesis prunes; for ResNet-50 the 16 3x3 ``conv2`` of the bottlenecks. The 7x7 stem,
the 1x1 downsample convolutions and the decoders stay dense.
"""
from __future__ import annotations

from dataclasses import dataclass

from torch import nn

from ..model.resnet import BasicBlock, Bottleneck, ResNet

__all__ = ["NETS", "PrunedLayer", "prunable_layers", "encoder_of"]

NETS = ("depth", "pose")  # the names --prune-nets accepts


@dataclass(frozen=True)
class PrunedLayer:
    """One pruned convolution: its weight's owner, the BatchNorm that follows it, and where it sits."""

    name: str  # e.g. "depth.layer1.0.conv1"
    conv: nn.Conv2d
    bn: nn.BatchNorm2d
    block: nn.Module  # the BasicBlock / Bottleneck holding it
    slot: str  # "conv1" or "conv2"


def encoder_of(net: nn.Module) -> ResNet:
    """The ResNet of a DispResNet / PoseResNet (``net.encoder.encoder``)."""
    res = getattr(getattr(net, "encoder", None), "encoder", None)
    if not isinstance(res, ResNet):
        raise TypeError(f"expected a network with a ResNetEncoder at .encoder, got {type(net).__name__}")
    return res


def prunable_layers(nets: dict[str, nn.Module]) -> list[PrunedLayer]:
    """The 3x3 block convolutions of each net's encoder, in module order, named ``<net>.<torchvision key>``."""
    out = []
    for net_name, net in nets.items():
        res = encoder_of(net)
        for stage in ("layer1", "layer2", "layer3", "layer4"):
            for i, block in enumerate(getattr(res, stage)):
                slots = ("conv1", "conv2") if isinstance(block, BasicBlock) else ("conv2",)
                assert isinstance(block, (BasicBlock, Bottleneck))
                for slot in slots:
                    conv, bn = getattr(block, slot), getattr(block, "bn" + slot[-1])
                    out.append(PrunedLayer(f"{net_name}.{stage}.{i}.{slot}", conv, bn, block, slot))
    return out

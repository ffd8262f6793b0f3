"""How close the SC-Depth step's convolutions already run to this CPU's arithmetic ceiling.

A training-step speed-up can only come from doing the same arithmetic faster or from doing less
of it. This script measures the first on the machine it runs on:

1. the **ceiling**: the multiply-accumulates per second of a large float32 matrix product
   (``torch.mm``, 2048 x 2048, MKL), at the same thread count, timed after each layer's
   timings (so in the same stretch of the machine's noise as the layers), median over all;
2. **every convolution of one training step** (the depth net on 3 frames, the pose net on 4 pairs,
   train mode, ``--size`` and ``--batch-size`` as the trainer would use them), found with forward
   hooks on the project's networks: each distinct layer is timed alone, forward and forward +
   backward (weight gradient, and input gradient where the step needs one; gradients cleared
   before each backward, as the trainer's ``zero_grad`` does), medians of ``--repeats``, its
   multiply-accumulates counted exactly (output pixels x in/groups x out x kh x kw; backward = 2x
   forward, or 1x where no input gradient is needed). The depth net's three coarse disparity heads
   run forward only: the step's loss reads the finest scale alone (SC-Depth v1, ``num_scales`` 1),
   so no gradient reaches them;
3. the **estimate**: the step's convolution time at the measured rates against the same arithmetic
   at the ``torch.mm`` rate. ``best possible`` is the factor a convolution kernel running at that
   rate would give the convolutions, and ``step estimate`` what that would give the whole step of
   ``--step-seconds`` (a measured step time, e.g. from ``train_step.py``). These are estimates, not
   bounds: the ``torch.mm`` rate is not the hardware's peak (some layers were measured above it),
   the layers are timed alone with warm caches, and the step comes from another process. When the
   layers alone take more than 90% of the step, no step estimate is printed.

    OMP_NUM_THREADS=2 python benchmarks/conv_efficiency.py --size 64x224 --batch-size 4 --threads 2 \
        --step-seconds 2.957
"""
from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from integrations.args import default_threads, size_arg  # noqa: E402
from integrations.sc_depth.model.networks import DispResNet, PoseResNet  # noqa: E402

DEPTH_CALLS, POSE_CALLS = 3, 4  # SC-Depth v1's step: depth of tgt + 2 refs; pose both ways for 2 refs


def gemm_times(n: int = 2048, repeats: int = 5) -> list[float]:
    """Seconds of each of ``repeats`` n x n float32 ``torch.mm`` calls at torch's threads (after one warm-up)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        torch.mm(a, b)
        times.append(time.perf_counter() - t)
    return times


def step_convolutions(size: tuple[int, int], batch: int) -> list[dict]:
    """Each conv layer of one step: its module, input shape, whether it needs an input gradient, whether
    the step runs its backward at all (not for the depth net's coarse heads: the loss reads the finest
    disparity alone), calls."""
    found: list[dict] = []

    def record(calls: int):
        def hook(module: nn.Module, inputs: tuple, output: torch.Tensor) -> None:
            x = inputs[0]
            found.append({"conv": module, "shape": tuple(x.shape), "grad_input": x.requires_grad,
                          "out": tuple(output.shape), "calls": calls})
        return hook

    h, w = size
    nets = ((DispResNet(18).train(), DEPTH_CALLS, (torch.rand(batch, 3, h, w),)),
            (PoseResNet(18).train(), POSE_CALLS, (torch.rand(batch, 3, h, w), torch.rand(batch, 3, h, w))))
    for net, calls, inputs in nets:
        handles = [m.register_forward_hook(record(calls)) for m in net.modules() if isinstance(m, nn.Conv2d)]
        out = net(*inputs)
        for handle in handles:
            handle.remove()
        (out[0] if isinstance(out, list) else out).sum().backward()  # the step's loss: the finest disparity
    for layer in found:
        layer["backward"] = layer["conv"].weight.grad is not None
    for net, _, _ in nets:
        net.zero_grad(set_to_none=True)
    return found


def conv_macs(conv: nn.Conv2d, out_shape: tuple[int, ...]) -> int:
    """Multiply-accumulates of one forward of ``conv`` giving an output of ``out_shape`` (B, C_out, H, W)."""
    b, c_out, oh, ow = out_shape
    kh, kw = conv.kernel_size
    return b * oh * ow * c_out * (conv.in_channels // conv.groups) * kh * kw


def forward_macs(net: nn.Module, *inputs: torch.Tensor) -> int:
    """Multiply-accumulates of the convolutions and matrix products one forward of ``net`` runs (no gradient).

    Counted at the operator level (``torch.utils.flop_counter``, flops / 2), so what runs is what
    is counted: without autograd the depth decoder's upsampled convolutions run as 2x2 phase
    convolutions (docs/sc_depth_model.md), not as the modules' 3x3s.
    A first, uncounted call builds what the network caches (the decoder's phase kernels).
    """
    with torch.no_grad():
        net(*inputs)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        net(*inputs)
    return counter.get_total_flops() // 2


def time_layer(layer: dict, repeats: int) -> tuple[float, float]:
    """Median seconds of the layer's forward alone (no graph), and of a forward + backward (its
    forward recording the graph, for a layer whose backward the step does not run)."""
    conv: nn.Conv2d = layer["conv"]
    x = torch.randn(layer["shape"], requires_grad=layer["grad_input"])
    grad = torch.randn(layer["out"])
    backward = layer["backward"]
    fwd, both = [], []
    for r in range(repeats + 1):
        x.grad = None  # each backward writes fresh gradients, as after the trainer's zero_grad
        conv.zero_grad(set_to_none=True)
        t = time.perf_counter()
        with torch.no_grad():
            conv(x)
        t1 = time.perf_counter()
        y = conv(x)
        if backward:
            y.backward(grad)
        t2 = time.perf_counter()
        if r:  # the first round warms up
            fwd.append(t1 - t)
            both.append(t2 - t1)
    conv.zero_grad(set_to_none=True)
    return statistics.median(fwd), statistics.median(both)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=size_arg, default=(64, 224), help="H x W of the frames (default: 64x224)")
    ap.add_argument("--batch-size", type=int, default=4, help="frames per batch (default: 4)")
    ap.add_argument("--threads", type=int, default=default_threads(),
                    help="torch threads (default: OMP_NUM_THREADS, else 2)")
    ap.add_argument("--repeats", type=int, default=7, help="timed repeats per layer (default: 7)")
    ap.add_argument("--ceiling-size", type=int, default=2048,
                    help="N of the N x N x N torch.mm that measures the ceiling (default: 2048)")
    ap.add_argument("--step-seconds", type=float, default=None,
                    help="a measured training-step time at this size, batch and thread count, for the step estimate")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    layers = step_convolutions(args.size, args.batch_size)
    print(f"{platform.processor() or platform.machine()}, torch {torch.__version__}, {args.threads} thread(s), "
          f"{args.size[0]}x{args.size[1]}, batch {args.batch_size}")
    print(f"{'layer (in -> out, kernel, input)':54s} {'calls':>5s} {'fwd GMAC/s':>10s} {'bwd GMAC/s':>10s}")
    conv_time = total_macs = 0.0
    mm_times: list[float] = []
    for layer in layers:
        conv = layer["conv"]
        fwd_s, both_s = time_layer(layer, args.repeats)
        mm_times += gemm_times(args.ceiling_size, 1)  # the ceiling, in the same stretch of time as the layer
        m = conv_macs(conv, layer["out"])
        bwd_m = m * (2 if layer["grad_input"] else 1) if layer["backward"] else 0
        conv_time += layer["calls"] * both_s  # a step call: the forward (recording the graph), then the backward
        total_macs += layer["calls"] * (m + bwd_m)
        name = f"{conv.in_channels}->{conv.out_channels} {conv.kernel_size[0]}x{conv.kernel_size[1]} {layer['shape']}"
        bwd_rate = f"{bwd_m / max(both_s - fwd_s, 1e-9) / 1e9:10.1f}" if bwd_m else f"{'(none)':>10s}"
        print(f"{name:54s} {layer['calls']:5d} {m / fwd_s / 1e9:10.1f} {bwd_rate}")
    ceiling = args.ceiling_size ** 3 / statistics.median(mm_times)
    print(f"ceiling: torch.mm {args.ceiling_size}^3 float32 = {ceiling / 1e9:.1f} GMAC/s "
          f"(median of {len(mm_times)}, one after each layer)")
    at_ceiling = total_macs / ceiling
    print(f"step's convolutions: {total_macs / 1e9:.2f} GMAC in {conv_time:.3f} s measured "
          f"= {total_macs / conv_time / 1e9:.1f} GMAC/s, {total_macs / conv_time / ceiling:.0%} of the ceiling")
    print(f"the same arithmetic at the ceiling: {at_ceiling:.3f} s; best possible for the convolutions: "
          f"{conv_time / at_ceiling:.2f}x")
    if args.step_seconds:
        rest = args.step_seconds - conv_time
        if rest < 0.1 * args.step_seconds:  # the layers timed alone take (nearly) the whole step: no estimate
            print(f"step estimate: not meaningful (the layers timed alone take {conv_time / args.step_seconds:.0%} "
                  f"of the {args.step_seconds:.3f} s step)")
        else:  # an estimate, not a bound: layers timed alone, and the step in another process
            print(f"step estimate: {args.step_seconds:.3f} s -> {rest + at_ceiling:.3f} s = "
                  f"{args.step_seconds / (rest + at_ceiling):.2f}x with the convolutions at the torch.mm rate")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Depth-network inference time: dense against each pruned variant, same inputs, one process.

The variants prune the 16 3x3 block convolutions of the ResNet-18 encoder (integrations/sc_depth/pruning):

- ``irregular`` / ``filter`` / ``pattern``: masked dense weights (zeros in a dense tensor): the same
  convolutions, so no faster, whatever the sparsity;
- ``filter shrunk``: the filter-pruned network with its removed filters and the channels that read
  them deleted (``export --shrink``); the only variant whose convolutions are smaller.

Each variant is timed in eval mode under ``torch.inference_mode``; repeats are interleaved
round-robin, so the noise of a shared machine hits every variant alike; medians are printed with
their ratio to dense, for the whole depth network and for its encoder alone (the decoder is not
pruned, and costs about as much as the dense encoder). CUDA rows follow when a GPU is present (synchronised timing).
The networks run the default eval path (``DepthDecoder`` with ``fast_eval``: upsampled convolutions
as 2x2 phase convolutions); one more line times the dense network with the release's
operations (``fast_eval = False``), the same weights, in the same rounds.

On the CPU a last line estimates what the shrunk network can give with its decoder as it is: the
convolutions' multiply-accumulates (counted per operator as they run), the ``torch.mm`` rate (a 1024^3 float32
product, timed in the same interleaved rounds as the networks), and dense / (the decoder's measured time + the
shrunk encoder's convolutions at that rate, with nothing else in the encoder). An estimate, not a bound: the
``torch.mm`` rate is not the CPU's peak (some convolutions run above it), and the decoder's time is the
difference of two medians.

    OMP_NUM_THREADS=1 python benchmarks/prune_speed.py --size 128x416 --batch-size 1 --repeats 30

(BENCHMARKS.md's tables are 1 thread; torch's default on a 2-core machine is 2 threads, which gives
a lower ratio.)

``--onednn`` adds dense and filter shrunk with oneDNN's kernel forced on the encoders' 3x3
convolutions (BENCHMARKS.md: what PyTorch's kernel choice does to the ratio at small sizes).
"""
from __future__ import annotations

import argparse
import copy
import os
import platform
import statistics
import sys
import time

import torch
from torch import nn

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repository root
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from conv_efficiency import forward_macs  # noqa: E402

from integrations.args import csv_arg, size_arg  # noqa: E402
from integrations.sc_depth.model.networks import DispResNet  # noqa: E402
from integrations.sc_depth.pruning import Pruner  # noqa: E402
from integrations.sc_depth.pruning.shrink import kept_channels, shrink  # noqa: E402

GEMM_N = 1024  # the ceiling: multiply-accumulates per second of an N x N float32 torch.mm


def variants(sparsity: float, seed: int = 0) -> dict[str, DispResNet]:
    """dense, irregular, filter, pattern (masked) and filter shrunk, from one set of weights."""
    torch.manual_seed(seed)
    dense = DispResNet(18)
    out = {"dense": dense}
    for method in ("irregular", "filter", "pattern"):
        net = copy.deepcopy(dense)
        pruner = Pruner({"depth": net}, method, sparsity=sparsity)
        pruner.hard_prune()
        out[method] = net
        if method == "filter":
            out["filter shrunk"] = shrink(copy.deepcopy(net), kept_channels(pruner.masks)["depth"])
    return {k: v.eval() for k, v in out.items()}


def with_onednn(net: DispResNet) -> DispResNet:
    """A copy of ``net`` whose encoder 3x3 convolutions always run oneDNN's kernel.

    At batch 1 PyTorch sends a 3x3 convolution with at most 20,480 input elements to its im2col +
    GEMM kernel instead; on small maps (``layer4`` at 64x224) that kernel is about 2x slower.
    """
    net = copy.deepcopy(net)
    for m in net.encoder.modules():
        if isinstance(m, nn.Conv2d) and m.kernel_size == (3, 3):
            m.forward = lambda x, m=m: torch.mkldnn_convolution(
                x, m.weight, m.bias, list(m.padding), list(m.stride), list(m.dilation), m.groups)
    return net


def time_all(calls: dict[str, object], cuda: bool, repeats: int, warmup: int = 3) -> dict[str, float]:
    """Median ms of each call; repeats interleaved round-robin, the order rotated each round (so
    that no variant always follows the same one)."""
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    times: dict[str, list[float]] = {k: [] for k in calls}
    names = list(calls)
    with torch.inference_mode():
        for r in range(warmup + repeats):
            for name in names[r % len(names):] + names[:r % len(names)]:
                call = calls[name]
                sync()
                t = time.perf_counter()
                call()
                sync()
                if r >= warmup:
                    times[name].append((time.perf_counter() - t) * 1e3)
    return {k: statistics.median(v) for k, v in times.items()}


def report(device: str, nets: dict[str, DispResNet], x: torch.Tensor, repeats: int, onednn: bool = False) -> None:
    """The table: whole depth network and its encoder alone (the pruned part), ms and dense / variant."""
    nets = {k: v.to(device) for k, v in nets.items()}
    x = x.to(device)
    tf32 = torch.backends.cudnn.allow_tf32
    torch.backends.cudnn.allow_tf32 = False  # the check in float32: TF32 rounds each network its own way on CUDA
    try:
        with torch.inference_mode():  # the shrunk net computes what the masked one does
            a, b = nets["filter"](x)[0], nets["filter shrunk"](x)[0]
            assert torch.allclose(a, b, atol=1e-4, rtol=1e-4), float((a - b).abs().max())
    finally:
        torch.backends.cudnn.allow_tf32 = tf32
    calls = {}
    for k, n in nets.items():
        calls[k] = lambda n=n: n(x)
        calls[k + " (encoder)"] = lambda n=n: n.encoder(x)
    release = copy.deepcopy(nets["dense"])  # the same weights, the release's decoder operations (fast_eval off)
    release.decoder.fast_eval = False
    calls["dense, release ops"] = lambda: release(x)
    if onednn:
        forced = {k: with_onednn(nets[k]) for k in ("dense", "filter shrunk")}
        for k, n in forced.items():
            calls[k + ", oneDNN"] = lambda n=n: n(x)
    if device == "cpu":  # the arithmetic ceiling, timed in the same rounds as the networks (same noise)
        a, b = torch.randn(GEMM_N, GEMM_N), torch.randn(GEMM_N, GEMM_N)
        calls["torch.mm"] = lambda: torch.mm(a, b)
    ms = time_all(calls, x.is_cuda, repeats)  # on CUDA with cuDNN's default TF32 setting (printed below)
    params = {k: sum(p.numel() for p in n.parameters()) for k, n in nets.items()}
    tf32 = f", cuDNN TF32 {'on' if torch.backends.cudnn.allow_tf32 else 'off'}" if x.is_cuda else ""
    print(f"\n{device}: input {tuple(x.shape)}, medians of {repeats} interleaved repeats{tf32}")
    print("| variant | parameters | depth net ms | dense / variant | encoder ms | dense / variant |")
    print("|---|---|---|---|---|---|")
    for k in nets:
        e = k + " (encoder)"
        print(f"| {k} | {params[k] / 1e6:.2f} M | {ms[k]:.1f} | {ms['dense'] / ms[k]:.2f}x | {ms[e]:.1f} | "
              f"{ms['dense (encoder)'] / ms[e]:.2f}x |")
    print(f"the dense network with the release's decoder operations (decoder.fast_eval = False): "
          f"{ms['dense, release ops']:.1f} ms; the default eval path is {ms['dense, release ops'] / ms['dense']:.2f}x faster")
    if onednn:
        d, f = ms["dense, oneDNN"], ms["filter shrunk, oneDNN"]
        print(f"oneDNN forced on the encoders' 3x3 convolutions: dense {d:.1f} ms, filter shrunk {f:.1f} ms, "
              f"dense / filter shrunk {d / f:.2f}x (default kernels: {ms['dense'] / ms['filter shrunk']:.2f}x)")
    if device == "cpu":
        estimate(nets, x, ms)


def estimate(nets: dict[str, DispResNet], x: torch.Tensor, ms: dict[str, float]) -> None:
    """An estimate of what the shrunk network could give with its decoder as it is (BENCHMARKS.md)."""
    ceiling = GEMM_N ** 3 / (ms["torch.mm"] / 1e3)
    mac = {k: (forward_macs(nets[k], x), forward_macs(nets[k].encoder, x)) for k in ("dense", "filter shrunk")}
    decoder_ms = ms["filter shrunk"] - ms["filter shrunk (encoder)"]
    best = decoder_ms + mac["filter shrunk"][1] / ceiling * 1e3
    print(f"arithmetic (GMAC, whole / encoder): dense {mac['dense'][0] / 1e9:.2f} / {mac['dense'][1] / 1e9:.2f}, "
          f"filter shrunk {mac['filter shrunk'][0] / 1e9:.2f} / {mac['filter shrunk'][1] / 1e9:.2f}; "
          f"torch.mm ceiling {ceiling / 1e9:.1f} GMAC/s")
    print(f"estimate: the shrunk encoder's convolutions at the torch.mm rate and nothing else in it, the decoder as measured "
          f"({decoder_ms:.1f} ms): {best:.1f} ms, dense / filter shrunk ~ {ms['dense'] / best:.2f}x")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=size_arg, default=(128, 416), metavar="HxW")
    p.add_argument("--batch-size", type=int, default=1)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--sparsity", type=float, default=0.556)
    p.add_argument("--onednn", action="store_true",
                   help="CPU: also time dense and filter shrunk with oneDNN forced on the encoders' 3x3 convolutions")
    p.add_argument("--devices", type=csv_arg, default=["cpu", "cuda"], metavar="D1,D2",
                   help="the tables to time: cpu, cuda (default: cpu,cuda; cuda only where a GPU is present)")
    a = p.parse_args(argv)
    bad = [d for d in a.devices if d not in ("cpu", "cuda")]
    if bad or not a.devices:
        p.error(f"--devices: choose from cpu, cuda (got {','.join(a.devices) or 'none'})")
    if a.devices == ["cuda"] and not torch.cuda.is_available():
        p.error("--devices cuda: no CUDA device here")
    print(f"torch {torch.__version__}, {platform.machine()}, {os.cpu_count()} CPUs, "
          f"torch threads {torch.get_num_threads()} (OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}), "
          f"sparsity {a.sparsity}")
    nets = variants(a.sparsity)
    x = torch.rand(a.batch_size, 3, *a.size, generator=torch.Generator().manual_seed(0))
    if "cpu" in a.devices:
        report("cpu", nets, x, a.repeats, onednn=a.onednn and torch.backends.mkldnn.is_available())
    if "cuda" in a.devices and torch.cuda.is_available():
        report("cuda", nets, x, a.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())

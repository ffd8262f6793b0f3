"""Data-parallel training without DistributedDataParallel: the four collective operations a step needs.

:class:`DataParallel` is built once per run from the ``torchrun`` environment. In one process
(``world_size == 1``) every operation is a no-op, so the trainer's step reads the same either way.
(``world`` in this project means the synthetic world; the number of processes is ``world_size``.)

Why not ``DistributedDataParallel``: its autograd hooks expect one forward pass per backward, and
an SC-Depth step runs seven (three depth, four pose, as released) with decoder heads that get no
gradient. So gradients are averaged explicitly, with one flattened all-reduce after backward.

:class:`SkipNonFinite` skips a step whose loss is not finite on some rank, on every rank (a rank that
stepped alone would wait forever in the gradient all-reduce).
"""
from __future__ import annotations

import math
import os
import re
import warnings
from collections.abc import Iterable

import torch
import torch.distributed as dist
from torch import nn

__all__ = ["DataParallel", "SkipNonFinite", "device_for"]


class DataParallel:
    """The run's process group: rank, world_size and the collective operations of one step."""

    def __init__(self, device: str = "cpu") -> None:
        self.world_size = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = 0
        check_device(device)  # before NCCL's own error, a traceback per rank
        if self.world_size > 1:
            if not dist.is_initialized():
                dist.init_process_group("nccl" if device == "cuda" else "gloo")
            self.rank, self.world_size = dist.get_rank(), dist.get_world_size()

    @property
    def active(self) -> bool:
        """More than one process."""
        return self.world_size > 1

    def all_finite(self, loss: torch.Tensor) -> bool:
        """True when the loss is finite on every rank (all must agree to skip, or the all-reduce hangs)."""
        finite = torch.isfinite(loss.detach()).float()
        if self.active:
            dist.all_reduce(finite, op=dist.ReduceOp.MIN)
        return bool(finite.item() == 1)

    def average_gradients(self, nets: Iterable[nn.Module]) -> None:
        """One all-reduce of every gradient, flattened, divided by world_size (missing grads count as 0).

        Each averaged gradient is written back in its parameter's memory layout: the fused Adam on the
        CPU pairs a parameter with its gradient in memory order, so a contiguous gradient of a
        channels_last weight (``--channels-last``) would update the wrong elements."""
        if not self.active:
            return
        params = [p for net in nets for p in net.parameters()]
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.world_size
        offset = 0
        for p in params:
            n = p.numel()
            p.grad = torch.empty_like(p).copy_(flat[offset:offset + n].view(p.shape))  # p's strides
            offset += n

    def broadcast(self, nets: Iterable[nn.Module], with_parameters: bool) -> None:
        """Rank 0's buffers (BatchNorm statistics, as DDP does) and optionally parameters to every rank."""
        if not self.active:
            return
        for net in nets:
            tensors = list(net.buffers()) + (list(net.parameters()) if with_parameters else [])
            for t in tensors:
                dist.broadcast(t.data, src=0)

    def mean(self, values: torch.Tensor) -> torch.Tensor:
        """Average a tensor over ranks (the step statistics)."""
        if self.active:
            dist.all_reduce(values)
            values /= self.world_size
        return values

    def gather_object(self, obj: object) -> list:
        """Every rank's ``obj`` (a collective: all ranks call it); ``[obj]`` in one process."""
        if not self.active:
            return [obj]
        everyone = [None] * self.world_size
        dist.all_gather_object(everyone, obj)
        return everyone

    def check_replicas(self, nets: Iterable[nn.Module], device: torch.device) -> None:
        """Every rank must end with the same weights (gradients were averaged); fail loudly if not."""
        if not self.active:
            return
        params = [p for net in nets for p in net.parameters()]
        checksum = torch.stack([p.detach().double().sum() for p in params]).to(device)
        gathered = [torch.empty_like(checksum) for _ in range(self.world_size)]
        dist.all_gather(gathered, checksum)
        if any(not torch.equal(gathered[0], g) for g in gathered[1:]):
            raise RuntimeError("data-parallel replicas diverged: the ranks hold different weights after training")

    @staticmethod
    def close(finished: bool = False) -> None:
        """Leave the process group, if there is one. After a run that ``finished`` on every rank, a
        barrier first, so that no rank tears its gloo connections down while another is still
        finishing the last collective (a rank then aborted now and then at the very end of a finished
        run, with "terminate called without an active exception"). Not after an error: the other
        ranks may be inside another collective, which a barrier would not match."""
        if dist.is_initialized():
            try:
                if finished:
                    dist.barrier()
            finally:
                dist.destroy_process_group()


class SkipNonFinite:
    """Skip the steps whose loss is not finite: weights and BatchNorm statistics stay; too many in a row stop.

    ``keep(nets)`` before the forward passes (in train mode they move the BatchNorm statistics);
    ``finite(loss, step)`` before backward: False (on every rank alike) puts the buffers back and warns.

    Args:
        dp: the run's :class:`DataParallel` (all ranks decide together).
        max_in_a_row: this many non-finite losses in a row raise FloatingPointError (``--max-bad-steps``).
    """

    def __init__(self, dp: DataParallel, max_in_a_row: int) -> None:
        self.dp, self.max_in_a_row, self.in_a_row = dp, max_in_a_row, 0
        self.nets: list[nn.Module] = []
        self.buffers: list[torch.Tensor] = []

    def state_dict(self) -> dict[str, int]:
        """The count of non-finite losses in a row, kept in last.pt so that a resume goes on counting."""
        return {"in_a_row": self.in_a_row}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.in_a_row = int(state["in_a_row"])

    def keep(self, nets: Iterable[nn.Module]) -> None:
        """Copy the networks' buffers, to put back if the step is skipped."""
        self.nets = list(nets)
        self.buffers = [b.detach().clone() for net in self.nets for b in net.buffers()]

    def finite(self, loss: torch.Tensor, step: int) -> bool:
        """True when ``loss`` is finite on every rank; else the step is skipped (the buffers put back)."""
        if self.dp.all_finite(loss):
            self.in_a_row = 0
            return True
        for b, saved in zip((b for net in self.nets for b in net.buffers()), self.buffers):
            b.copy_(saved)
        self.in_a_row += 1
        mine = loss.item()
        where = f"non-finite loss ({mine})" if not math.isfinite(mine) else \
            f"non-finite loss on another process (this one's: {mine})"  # every rank skips the step together
        warnings.warn(f"step {step}: {where}, step skipped", RuntimeWarning)
        if self.in_a_row >= self.max_in_a_row:
            raise FloatingPointError(f"{self.in_a_row} non-finite losses in a row (last at step "
                                     f"{step}); lower --lr or check the data")
        return False


def check_device(name: object) -> None:
    """ValueError for a device other than ``cpu``, ``cuda`` or ``cuda:N`` (a ``torch.device`` of
    those too), or a CUDA one this machine does not have (any other name ran on the CPU, silently)."""
    text = str(name) if isinstance(name, torch.device) else name
    if not isinstance(text, str) or not re.fullmatch(r"cpu|cuda(:\d+)?", text):
        raise ValueError(f"device must be 'cpu', 'cuda' or 'cuda:N', got {name!r}")
    if text.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"--device {text}: no CUDA device is available")
        if ":" in text and int(text.split(":")[1]) >= torch.cuda.device_count():
            raise ValueError(f"--device {text}: this machine has {torch.cuda.device_count()} CUDA device(s)")


def device_for(name: str | torch.device, rank: int) -> torch.device:
    """``cpu``; ``cuda``: this rank's CUDA device (``LOCAL_RANK``); ``cuda:N``: that one."""
    check_device(name)
    text = str(name)
    if text == "cuda":
        local = int(os.environ.get("LOCAL_RANK", rank))
        torch.cuda.set_device(local)
        return torch.device("cuda", local)
    if text.startswith("cuda:"):
        torch.cuda.set_device(int(text.split(":")[1]))
        return torch.device(text)
    return torch.device("cpu")

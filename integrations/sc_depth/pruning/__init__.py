"""Pruning of SC-Depth's encoders (the thesis' Chapter 3): irregular, filter, pattern and pattern+connectivity.

- :mod:`.projections`: the constraint sets and their Euclidean projections (pure functions);
- :mod:`.layers`: which layers are pruned (the 3x3 convolutions of the ResNet encoders);
- :mod:`.admm`: :class:`Pruner`, the ADMM / hard-pruning / masked fine-tuning state and the trainer's hooks;
- :mod:`.shrink`: physically smaller filter-pruned networks (``python -m integrations.sc_depth export --shrink``).

docs/pruning.md describes the methods, the schedule and the choices made.
"""
from __future__ import annotations

import math
from pathlib import Path

from torch import nn

from .admm import PHASES, Pruner, admm_interval
from .layers import NETS, prunable_layers
from .projections import METHODS, filter_mask, irregular_mask, pattern_library, pattern_mask, pattern_ok

__all__ = ["METHODS", "NETS", "PHASES", "Pruner", "admm_interval", "build_pruner", "check_prune_options", "prunable_layers",
           "irregular_mask", "filter_mask", "pattern_library", "pattern_mask", "pattern_ok"]


def check_prune_options(opts) -> list[str]:
    """The problems with a TrainOptions' pruning flags (one message each, naming the flag)."""
    problems = []
    if opts.prune not in METHODS:
        problems.append(f"--prune must be one of {', '.join(METHODS)}, got {opts.prune!r}")
    bad = [n for n in opts.prune_nets if n not in NETS]
    if bad or not opts.prune_nets or len(set(opts.prune_nets)) != len(opts.prune_nets):
        problems.append(f"--prune-nets must list some of {','.join(NETS)} once each, got {','.join(opts.prune_nets) or 'nothing'}")
    finite = math.isfinite  # NaN and inf are the generic range check's ("must be a finite number"): said once
    if finite(opts.sparsity) and not 0.0 <= opts.sparsity < 1.0:
        problems.append(f"--sparsity must be in [0, 1), got {opts.sparsity}")
    if not 1 <= opts.patterns <= 56:
        problems.append(f"--patterns must be in 1..56 (4-entry patterns with the centre: C(8,3) = 56), got {opts.patterns}")
    if finite(opts.connectivity) and not 0.0 <= opts.connectivity < 1.0:
        problems.append(f"--connectivity must be in [0, 1), got {opts.connectivity}")
    if opts.prune != "none" and not opts.resume and opts.steps < opts.admm_steps + opts.finetune_steps:
        # (on --resume the phases are the checkpoint's: the Pruner checks --steps against its hard pruning)
        problems.append(f"--steps {opts.steps} must be >= --admm-steps {opts.admm_steps} + --finetune-steps "
                        f"{opts.finetune_steps} = {opts.admm_steps + opts.finetune_steps} (--steps is the run's total: "
                        "dense, then ADMM, then fine-tuning)")
    if opts.init is not None and not opts.resume:  # a resume reads last.pt, not --init's run
        p = Path(opts.init)
        if not (p.is_file() or (p / "last.pt").is_file()):
            problems.append(f"--init {p}: no such checkpoint (a .pt file, or a run folder with last.pt)")
    return problems


def build_pruner(opts, nets: dict[str, nn.Module], optimizer, out: Path | None, writer: bool) -> Pruner:
    """The run's :class:`Pruner` (inert for ``--prune none``) over the nets of ``--prune-nets``."""
    chosen = {k: v for k, v in nets.items() if k in opts.prune_nets}
    return Pruner(chosen, opts.prune, steps=opts.steps, admm_steps=opts.admm_steps, finetune_steps=opts.finetune_steps,
                  sparsity=opts.sparsity, patterns=opts.patterns, connectivity=opts.connectivity, rho=opts.rho,
                  rho_growth=opts.rho_growth, admm_every=opts.admm_every, optimizer=optimizer, out=out, writer=writer,
                  resume=opts.resume)

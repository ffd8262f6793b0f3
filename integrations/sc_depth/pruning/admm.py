"""ADMM pruning, hard pruning and masked fine-tuning of the encoders' 3x3 convolutions: the trainer's hooks.

The schedule of a run of ``S = --steps`` steps (``A = --admm-steps``, ``F = --finetune-steps``):

- steps ``1 .. S - A - F``: dense training (from scratch, or from ``--init RUN``'s weights);
- steps ``S - A - F + 1 .. S - F``: ADMM (Zhang et al., ECCV 2018; PatDNN, ASPLOS 2020). At its start
  ``Z = Proj_S(W)``, ``U = 0`` (and, for the pattern methods, the pattern library is drawn from W).
  Every step adds the augmented-Lagrangian term of Eq. 3.11, ``sum_i rho/2 ||W_i - Z_i + U_i||_F^2``
  (squared, unlike the public PyTorch ADMM/PatDNN code's unsquared norm), to the loss. Every
  ``--admm-every`` steps: ``Z = Proj_S(W + U)`` (Eq. 3.13), ``U += W - Z`` (Eq. 3.14; the duals are
  kept in this object and saved with the checkpoint, never reassigned locally and lost), then
  ``rho *= --rho-growth`` and ``U /= --rho-growth`` (U is the scaled dual y / rho, so a larger rho
  needs a proportionally smaller U for the same dual y; Boyd et al. 2011, section 3.4.1).
- at step ``S - F``: hard pruning: masks = the support of ``Proj_S(W)``, ``W *= mask``;
- steps ``S - F + 1 .. S``: masked fine-tuning. After every optimiser step the pruned weights and
  their Adam moments (``exp_avg``, ``exp_avg_sq``, ``max_exp_avg_sq``) are set to exactly zero, so
  neither momentum nor (coupled or decoupled) weight decay can revive them. For filter pruning the
  BatchNorm weight and bias of each removed filter are masked too, so that the channel is exactly
  zero after the BatchNorm (what :mod:`.shrink` needs to delete it without changing the outputs).

The ADMM gap ``||W - Z|| / ||W||`` over all pruned layers is logged each ADMM step (log.csv's
``admm_gap``). ``--prune none`` gives an inert pruner, so the trainer calls the same hooks for every run.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from torch import Tensor, nn

from .layers import PrunedLayer, prunable_layers
from .projections import METHODS, pattern_codes, pattern_library, project_mask

__all__ = ["Pruner", "PHASES", "layer_tensors", "admm_interval"]

PHASES = ("dense", "admm", "finetune")


def admm_interval(admm_every: int, admm_steps: int) -> int:
    """Steps between Z/U updates: ``--admm-every``, or for 0 ``--admm-steps // 8`` (at least 1)."""
    return admm_every or max(1, admm_steps // 8)


class Pruner:
    """The pruning state of one run and the trainer's hooks (``penalty``, ``after_step``, ``advance``).

    Args:
        nets: ``{"depth": depth_net, "pose": pose_net}`` restricted to the pruned nets (``--prune-nets``).
        method: one of :data:`~.projections.METHODS`.
        steps, admm_steps, finetune_steps: the run's schedule (module doc).
        sparsity: per-layer sparsity of irregular and filter pruning.
        patterns: size of the pattern library.
        connectivity: fraction of kernels pattern+connectivity removes.
        rho, rho_growth, admm_every: the ADMM penalty and its schedule (``admm_every`` 0: A // 8, >= 1).
        resume: the pruning state comes from a checkpoint (:meth:`load_state_dict`), whose phases were
            fixed when the run started; ``steps`` then only has to reach its hard pruning, checked there.
        optimizer: the run's optimiser (its moments are masked in fine-tuning).
        out: the run folder for ``sparsity.json`` (None: not written); ``writer``: this process writes.
    """

    def __init__(self, nets: dict[str, nn.Module], method: str = "none", *, steps: int = 0, admm_steps: int = 0,
                 finetune_steps: int = 0, sparsity: float = 0.556, patterns: int = 8, connectivity: float = 0.25,
                 rho: float = 1e-2, rho_growth: float = 1.5, admm_every: int = 0,
                 optimizer: torch.optim.Optimizer | None = None, out: Path | None = None, writer: bool = True,
                 resume: bool = False) -> None:
        if method not in METHODS:
            raise ValueError(f"--prune must be one of {', '.join(METHODS)}, got {method!r}")
        if method != "none" and not resume and steps < admm_steps + finetune_steps:
            raise ValueError(f"--steps {steps} must be >= --admm-steps {admm_steps} + --finetune-steps "
                             f"{finetune_steps} = {admm_steps + finetune_steps}")
        self.method, self.sparsity, self.n_patterns, self.connectivity = method, sparsity, patterns, connectivity
        self.rho0, self.rho_growth = rho, rho_growth
        self.steps = steps
        self.admm_start, self.finetune_start = steps - admm_steps - finetune_steps, steps - finetune_steps
        self.every = admm_interval(admm_every, admm_steps)
        self.layers: list[PrunedLayer] = prunable_layers(nets) if method != "none" else []
        self.optimizer, self.out, self.writer = optimizer, out, writer
        self.phase, self.rho, self.gap = "dense", rho, math.nan
        self.library: Tensor | None = None
        self.Z: dict[str, Tensor] = {}
        self.U: dict[str, Tensor] = {}
        self.masks: dict[str, Tensor] = {}
        self._row: dict[str, float | str] = {"admm_gap": "", "rho": ""}

    # ------------------------------------------------------------------ what the trainer asks

    @property
    def active(self) -> bool:
        return self.method != "none"

    @property
    def final_phase(self) -> bool:
        """The networks are what the run delivers (dense run, or pruned): best.pt may be written."""
        return not self.active or self.phase == "finetune"

    def log_row(self) -> dict[str, float | str]:
        """log.csv's pruning columns for the last step: the ADMM gap and rho (empty outside ADMM)."""
        return dict(self._row)

    # ------------------------------------------------------------------ hooks

    def penalty(self) -> Tensor | float:
        """Eq. 3.11's ADMM term ``sum_i rho/2 ||W_i - Z_i + U_i||_F^2`` during ADMM, else 0.0 (added to the loss)."""
        if self.phase != "admm":
            return 0.0
        terms = [(ly.conv.weight - self.Z[ly.name] + self.U[ly.name]).pow(2).sum() for ly in self.layers]
        return 0.5 * self.rho * torch.stack(terms).sum()

    @torch.no_grad()
    def after_step(self, step: int) -> None:
        """After optimiser step number ``step``: re-apply the masks, then the schedule (:meth:`advance`)."""
        if self.phase == "finetune":
            self.apply_masks()
        self.advance(step)

    @torch.no_grad()
    def advance(self, step: int) -> None:
        """Move the schedule to ``step`` completed steps: start ADMM, update Z and U, hard-prune."""
        if not self.active:
            return
        was_admm, rho_used = self.phase == "admm", self.rho  # this step trained under the ADMM penalty
        if self.phase == "dense" and step >= self.admm_start and step < self.finetune_start:
            self._start_admm()
        elif self.phase == "admm" and self.admm_start < step < self.finetune_start \
                and (step - self.admm_start) % self.every == 0:
            self._update_z_u()
        self.gap = self.admm_gap()
        self._row = {"admm_gap": self.gap, "rho": rho_used} if was_admm else {"admm_gap": "", "rho": ""}
        if self.phase in ("dense", "admm") and step >= self.finetune_start:
            self.hard_prune()

    # ------------------------------------------------------------------ ADMM

    def _project(self, name: str, w: Tensor) -> Tensor:
        return project_mask(self.method, w, self.sparsity, self.library, self.connectivity)

    def _draw_library(self) -> None:
        if self.method.startswith("pattern") and self.library is None:
            self.library = pattern_library([ly.conv.weight for ly in self.layers], self.n_patterns)

    def _start_admm(self) -> None:
        """Z = Proj(W), U = 0, rho = --rho (ADMM-NN's initialisation)."""
        self._draw_library()
        for ly in self.layers:
            w = ly.conv.weight.detach()
            self.Z[ly.name] = w * self._project(ly.name, w)
            self.U[ly.name] = torch.zeros_like(w)
        self.rho, self.phase = self.rho0, "admm"

    def _update_z_u(self) -> None:
        """Eq. 3.13 and 3.14, then the rho schedule (with the scaled dual rescaled)."""
        for ly in self.layers:
            w, u = ly.conv.weight.detach(), self.U[ly.name]
            v = w + u
            z = v * self._project(ly.name, v)
            self.Z[ly.name] = z
            u.add_(w - z).div_(self.rho_growth)
        self.rho *= self.rho_growth

    def admm_gap(self) -> float:
        """``||W - Z|| / ||W||`` over all pruned layers (nan outside ADMM)."""
        if self.phase != "admm":
            return math.nan
        num = sum(float((ly.conv.weight.detach() - self.Z[ly.name]).pow(2).sum()) for ly in self.layers)
        den = sum(float(ly.conv.weight.detach().pow(2).sum()) for ly in self.layers)
        return math.sqrt(num / den) if den > 0 else math.nan

    # ------------------------------------------------------------------ hard pruning and masks

    def hard_prune(self) -> None:
        """Masks = support of Proj(W); W *= mask; Z and U are dropped; sparsity.json is written."""
        self._draw_library()
        self.masks = {ly.name: self._project(ly.name, ly.conv.weight.detach()) for ly in self.layers}
        self.Z, self.U, self.phase, self.gap = {}, {}, "finetune", math.nan
        self.apply_masks()
        self.write_sparsity()

    def _filter_keep(self, layer: PrunedLayer) -> Tensor:
        return self.masks[layer.name].flatten(1).any(1)

    def _masked_params(self):
        """(parameter, mask) pairs: conv weights, and for filter pruning the BatchNorm weight and bias."""
        for ly in self.layers:
            mask = self.masks[ly.name]
            yield ly.conv.weight, mask
            if self.method == "filter":
                keep = self._filter_keep(ly)
                yield ly.bn.weight, keep
                yield ly.bn.bias, keep

    @torch.no_grad()
    def apply_masks(self) -> None:
        """Pruned weights and their optimiser moments to exactly zero."""
        for p, mask in self._masked_params():
            m = mask.to(p.dtype)
            p.mul_(m)
            state = self.optimizer.state.get(p, {}) if self.optimizer is not None else {}
            for v in state.values():
                if isinstance(v, Tensor) and v.shape == p.shape:
                    v.mul_(m)

    def report(self) -> dict:
        """Each pruned layer's sparsity (zeros of the weight / its size), and the total over them."""
        layers, zeros, total = {}, 0, 0
        for ly in self.layers:
            w = ly.conv.weight.detach()
            z = int((w == 0).sum())
            entry = {"shape": list(w.shape), "sparsity": z / w.numel()}
            if self.method == "filter" and self.masks:
                entry["filters_kept"] = int(self._filter_keep(ly).sum())
            if self.method.startswith("pattern") and self.masks:
                kernels = self.masks[ly.name].flatten(2).flatten(0, 1)
                entry["kernels_removed"] = int((~kernels.any(1)).sum())
            layers[ly.name] = entry
            zeros, total = zeros + z, total + w.numel()
        out = {"method": self.method, "phase": self.phase, "layers": layers,
               "total": {"zeros": zeros, "weights": total, "sparsity": zeros / total if total else 0.0},
               "library": None if self.library is None else self.library.view(-1, 3, 3).int().tolist()}
        if self.method.startswith("pattern") and self.masks and self.library is not None:
            out["library_use"] = self.library_use()
        return out

    def library_use(self) -> list[int]:
        """How many kernels of the pruned layers keep each library pattern (removed kernels count in none)."""
        code = pattern_codes(self.library.view(-1, 9).cpu())
        use = torch.zeros(len(code), dtype=torch.long)
        for mask in self.masks.values():
            kernels = pattern_codes(mask.cpu()).flatten()  # (out, in) codes
            use += (kernels[:, None] == code[None, :]).sum(0)
        return use.tolist()

    def write_sparsity(self) -> None:
        if self.out is not None and self.writer:
            (Path(self.out) / "sparsity.json").write_text(json.dumps(self.report(), indent=2) + "\n")

    # ------------------------------------------------------------------ checkpoint

    def state_dict(self) -> dict:
        return {"method": self.method, "phase": self.phase, "rho": self.rho, "gap": self.gap,
                "library": self.library, "layers": [ly.name for ly in self.layers],
                "Z": dict(self.Z), "U": dict(self.U), "masks": dict(self.masks),
                "schedule": {"admm_start": self.admm_start, "finetune_start": self.finetune_start, "every": self.every}}

    def load_state_dict(self, state: dict) -> None:
        """Restore a saved pruning state; ValueError if it belongs to another method or other layers."""
        names = [ly.name for ly in self.layers]
        if state.get("method") != self.method or list(state.get("layers", [])) != names:
            raise ValueError(f"the checkpoint's pruning state ({state.get('method')}, {len(state.get('layers', []))} "
                             f"layers) does not match --prune {self.method} ({len(names)} layers)")
        if state["phase"] not in PHASES:
            raise ValueError(f"unknown pruning phase {state['phase']!r} in the checkpoint")
        schedule = state.get("schedule")  # absent in checkpoints written before 2026-12-17
        if schedule is not None:
            # The run's phases were fixed when it started; a resume continues the same pruning. A
            # changed --steps only moves the end of the run, which must not come before the hard pruning.
            # (a run already past its hard pruning has nothing left to protect: the loop says it is done)
            if self.active and state["phase"] != "finetune" and self.steps < schedule["finetune_start"]:
                raise ValueError(f"--steps {self.steps} would end this run before its hard pruning at step "
                                 f"{schedule['finetune_start']} (its phases were fixed when it started: ADMM from "
                                 f"step {schedule['admm_start'] + 1}, fine-tuning from step "
                                 f"{schedule['finetune_start'] + 1}); resume with --steps >= {schedule['finetune_start']}")
            self.admm_start, self.finetune_start = int(schedule["admm_start"]), int(schedule["finetune_start"])
            self.every = int(schedule["every"])
        elif self.active and self.admm_start < 0:  # an older checkpoint: the phases follow --steps
            raise ValueError(f"--steps {self.steps} is shorter than ADMM and fine-tuning together "
                             f"({self.steps - self.admm_start}); this checkpoint does not record its phases, so "
                             "resume with the --steps it started with")
        try:
            rho, gap = float(state["rho"]), float(state["gap"])
        except (TypeError, ValueError):
            raise ValueError(f"rho and gap ({state['rho']!r}, {state['gap']!r}) are not numbers") from None
        weights = {ly.name: ly.conv.weight for ly in self.layers}
        needed = {"dense": (), "admm": ("Z", "U"), "finetune": ("masks",)}[state["phase"]]
        loaded = {what: layer_tensors(state[what], what, weights, what in needed) for what in ("Z", "U", "masks")}
        self.phase, self.rho, self.gap = state["phase"], rho, gap
        self.library = state["library"]
        self.Z, self.U, self.masks = loaded["Z"], loaded["U"], loaded["masks"]



def layer_tensors(saved: object, what: str, weights: dict[str, Tensor], every: bool) -> dict[str, Tensor]:
    """A saved per-layer dict (Z, U or the masks: ``{layer name: tensor}``) on the layers' devices;
    ValueError unless each entry names a pruned layer (``weights``: ``{name: conv weight}``) and has
    its weight's shape, and, when ``every``, every layer has one. A resume and ``export --shrink``."""
    if not isinstance(saved, dict):
        raise ValueError(f"{what} is a {type(saved).__name__}, not a dict of per-layer tensors")
    out = {}
    for k, v in saved.items():
        w = weights.get(k)
        if w is None:
            raise ValueError(f"{what} names {k!r}, which is not one of the pruned layers")
        if not isinstance(v, Tensor) or v.shape != w.shape:
            shape = tuple(v.shape) if isinstance(v, Tensor) else type(v).__name__
            raise ValueError(f"the {what} of {k} is {shape}, the layer's weight {tuple(w.shape)}")
        out[k] = v.to(w.device)
    if every and set(out) != set(weights):
        raise ValueError(f"{what} lacks the layers {sorted(set(weights) - set(out))}")
    return out


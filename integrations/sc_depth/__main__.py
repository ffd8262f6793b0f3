"""``python -m integrations.sc_depth COMMAND [options]``.

Each command lives in its own module with its own argparse parser; :func:`integrations.commands.dispatch`
imports it lazily, so that ``synth`` does not pay for importing the trainer.
"""
from __future__ import annotations

import sys

from ..commands import dispatch

COMMANDS = {
    "synth": ("integrations.world.dataset:synth_main", "render the embedded synthetic driving world (= python -m integrations.world)"),
    "train": ("integrations.sc_depth.cli", "train SC-Depth (none|standard|naive|augundo)"),
    "eval": ("integrations.sc_depth.evaluate", "evaluate depth and visual odometry of a run"),
    "ablate": ("integrations.sc_depth.ablate", "leave-one-out ablation and degree sweeps over augmentation codes"),
    "export": ("integrations.sc_depth.export", "write a run's networks to one file (--shrink: filter-pruned, smaller)"),
}


def main(argv: list[str] | None = None) -> int:
    return dispatch("python -m integrations.sc_depth", COMMANDS, sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())

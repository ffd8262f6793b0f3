"""``python -m integrations.sc_depth COMMAND [options]``.

Each command lives in its own module, which exposes ``main(argv) -> int`` with its own
argparse parser; this file only dispatches, importing the module lazily so that
``synth`` does not pay for importing the trainer.
"""
from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "synth": ("integrations.world.dataset", "render the embedded synthetic driving world (= python -m integrations.world)"),
    "train": ("integrations.sc_depth.cli", "train SC-Depth (none|standard|naive|augundo)"),
    "eval": ("integrations.sc_depth.evaluate", "evaluate depth and visual odometry of a run"),
    "ablate": ("integrations.sc_depth.ablate", "leave-one-out ablation and degree sweeps over augmentation codes"),
    "export": ("integrations.sc_depth.export", "write a run's networks to one file (--shrink: filter-pruned, smaller)"),
}


def _usage() -> str:
    lines = ["usage: python -m integrations.sc_depth COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<6} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines.append("\n`python -m integrations.sc_depth COMMAND --help` for a command's options.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"error: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())

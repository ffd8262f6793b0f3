"""``python -m integrations.deepvo COMMAND [options]``: ``train`` or ``eval`` (SC-Depth's dispatcher)."""
from __future__ import annotations

import sys

from ..commands import dispatch

COMMANDS = {
    "train": ("integrations.deepvo.cli", "train DeepVO on ground-truth relative poses (--aug none|photometric)"),
    "eval": ("integrations.deepvo.evaluate", "visual odometry of a run on the test sequences"),
}


def main(argv: list[str] | None = None) -> int:
    return dispatch("python -m integrations.deepvo", COMMANDS, sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())

"""``python -m integrations.geometric_vo eval [options]``."""
from __future__ import annotations

import sys

from ..commands import dispatch

COMMANDS = {"eval": ("integrations.geometric_vo.evaluate", "monocular VO of the test sequences (no training)")}


def main(argv: list[str] | None = None) -> int:
    return dispatch("python -m integrations.geometric_vo", COMMANDS, sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())

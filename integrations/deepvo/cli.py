"""``python -m integrations.deepvo train --data DIR --out RUN [...]``: options in :mod:`.options`.

Every error a user can cause (a missing or damaged file, a bad option) ends in one line on stderr
naming the file or option, and exit status 1 (2 for flags), as SC-Depth's ``train``.
"""
from __future__ import annotations

from ..sc_depth.cli import user_errors_as_one_line
from .options import parse_train

__all__ = ["main"]


def main(argv: list[str]) -> int:
    from .trainer import train

    opts = parse_train(argv)
    return user_errors_as_one_line(lambda: train(opts))

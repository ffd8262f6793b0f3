"""The ``python -m integrations.X COMMAND`` dispatcher (SC-Depth, DeepVO, the geometric VO).

Each command lives in its own module exposing ``main(argv) -> int``, or the function named after a
colon (``"module:function"``); the module is imported lazily, so that a command does not pay for
importing the others (``synth`` does not import the trainer).
"""
from __future__ import annotations

import importlib
import sys

__all__ = ["dispatch"]


def _usage(prog: str, commands: dict[str, tuple[str, str]]) -> str:
    lines = [f"usage: {prog} COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<6} {help_}" for name, (_, help_) in commands.items()]
    lines.append(f"\n`{prog} COMMAND --help` for a command's options.")
    return "\n".join(lines)


def dispatch(prog: str, commands: dict[str, tuple[str, str]], argv: list[str]) -> int:
    """Run ``commands[argv[0]]``'s ``main(argv[1:])``; usage and status 2 for an unknown or missing command."""
    argv = list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage(prog, commands))
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in commands:
        print(f"error: unknown command {name!r}\n\n{_usage(prog, commands)}", file=sys.stderr)
        return 2
    module, _, function = commands[name][0].partition(":")
    return int(getattr(importlib.import_module(module), function or "main")(rest) or 0)

"""Argument parsing shared by every command of every integration: sizes and comma lists, once.

Each parser raises :class:`argparse.ArgumentTypeError` so argparse reports ``argument --flag: ...``
and exits with status 2.
"""
from __future__ import annotations

import argparse
import numbers
import os

__all__ = ["check_size", "parse_size", "size_arg", "network_size_arg", "NETWORK_MIN_SIDE", "size_minimum", "csv_arg", "repeated",
           "named_twice",
           "int_list_arg", "length_list_arg", "length_list_text", "yes_no_arg", "shown_default", "DefaultsHelpFormatter", "default_threads"]


# SC-Depth's networks: the decoder reflection-pads the 1/32 features by 1, so they need 2 pixels
NETWORK_MIN_SIDE = 64


def check_size(size: tuple[int, int], minimum: int = 32) -> None:
    """ValueError naming ``size`` unless it is two integers, positive multiples of 32 (the ResNet's
    stride), each at least ``minimum`` (:data:`NETWORK_MIN_SIDE` for sizes the depth network sees)."""
    h, w = size
    if not all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in (h, w)):
        raise ValueError(f"size must be two integers (H, W), got {h!r}x{w!r}")
    if h <= 0 or w <= 0 or h % 32 or w % 32:
        raise ValueError(f"size must be positive multiples of 32 (the depth network downsamples 32x), got {h}x{w}")
    if h < minimum or w < minimum:
        raise ValueError(f"size must be at least {minimum} on each side (the depth network's decoder pads its "
                         f"1/32 features by reflection), got {h}x{w}")


def parse_size(text: str, minimum: int = 32) -> tuple[int, int]:
    """``"128x416"`` -> (128, 416); ValueError if malformed, not multiples of 32 or under ``minimum``."""
    try:
        h, w = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(f"size must look like HxW (e.g. 128x416), got {text!r}") from None
    check_size((h, w), minimum)
    return h, w


def size_arg(text: str) -> tuple[int, int]:
    """argparse ``type=`` for ``--size HxW``."""
    try:
        return parse_size(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def network_size_arg(text: str) -> tuple[int, int]:
    """argparse ``type=`` for a ``--size HxW`` that SC-Depth's networks see (at least 64 on each side)."""
    try:
        return parse_size(text, NETWORK_MIN_SIDE)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


# the size types' smallest side: what option tables check a config's size with, and how --help shows it
size_arg.minimum = 32  # type: ignore[attr-defined]
network_size_arg.minimum = NETWORK_MIN_SIDE  # type: ignore[attr-defined]


def size_minimum(kind: object) -> int | None:
    """The smallest side of a size ``type=`` (:func:`size_arg`, :func:`network_size_arg`); None for any other."""
    return getattr(kind, "minimum", None)


def default_threads(fallback: int = 2) -> int:
    """The benchmarks' ``--threads`` default: ``OMP_NUM_THREADS`` when it is set to a positive integer
    (as torch itself reads it), else ``fallback`` (this project's 2-core machines)."""
    text = os.environ.get("OMP_NUM_THREADS", "").strip()
    return int(text) if text.isdigit() and int(text) > 0 else fallback


def flag_name(field: str) -> str:
    """An option's field name as its command-line flag: ``val_frames`` -> ``--val-frames``."""
    return "--" + field.replace("_", "-")


def csv_arg(text: str) -> list[str]:
    """``"a, b,,c"`` -> ``["a", "b", "c"]``."""
    return [t.strip() for t in str(text).split(",") if t.strip()]


def named_twice(flag: str, names: list[str]) -> str | None:
    """The problem of a ``flag`` list that names a sequence more than once (trained on twice as often,
    or counted twice in an eval's mean), or None."""
    twice = repeated(names)
    return f"{flag} names {', '.join(twice)} more than once" if twice else None


def repeated(names: list[str]) -> list[str]:
    """The names that occur more than once, sorted (a split file's or ``--sequences``' entries)."""
    return sorted({n for n in names if names.count(n) > 1})


def int_list_arg(text: str) -> tuple[int, ...]:
    """``"10,20,40"`` -> ``(10, 20, 40)``."""
    try:
        return tuple(int(t) for t in csv_arg(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def length_list_arg(text: str) -> tuple[int, ...]:
    """``"10,20,40"`` -> ``(10, 20, 40)``: odometry segment lengths, at least one, each a positive integer."""
    lengths = int_list_arg(text)
    if not lengths or min(lengths) <= 0:
        raise argparse.ArgumentTypeError(f"expected one or more positive integers (metres), got {text!r}")
    return lengths


def check_lengths(vo_lengths: object) -> tuple[int, ...]:
    """The Python API's ``vo_lengths``: one or more positive integers (metres), as a tuple; ValueError
    otherwise (a string "2,4" failed deep inside, on int(",")), before any work."""
    if isinstance(vo_lengths, (str, bytes)) or not hasattr(vo_lengths, "__iter__"):
        raise ValueError(f"vo_lengths must be a sequence of positive integers (metres), e.g. (10, 20), got {vo_lengths!r}")
    lengths = tuple(vo_lengths)
    if not lengths or not all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in lengths):
        raise ValueError(f"vo_lengths must be one or more positive integers (metres), got {vo_lengths!r}")
    return lengths


def length_list_text(text: str) -> str:
    """:func:`length_list_arg`, checked and written back as ``"10,20,40"``, for runners that pass
    ``--vo-lengths`` on to eval's command line (the ablation runner, the pruning study)."""
    return ",".join(str(n) for n in length_list_arg(text))


def yes_no_arg(text: str) -> bool:
    """``yes`` -> True, ``no`` -> False."""
    value = str(text).strip().lower()
    if value not in ("yes", "no"):
        raise argparse.ArgumentTypeError(f"expected yes or no, got {text!r}")
    return value == "yes"


def shown_default(value: object, kind: object = None) -> str:
    """A default as a user would type it on the command line (``kind``: the option's ``type=``):
    ``128x416`` for a size, ``yes``/``no`` for a :func:`yes_no_arg`, ``on``/``off`` for a switch,
    ``a,b`` for a list, ``none`` for nothing. The one rule for every ``--help`` of the project: the
    options tables of the trainers and :class:`DefaultsHelpFormatter` of the hand-written parsers."""
    if kind is yes_no_arg:
        return "yes" if value else "no"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple) and len(value) == 2 and size_minimum(kind) is not None:
        return f"{value[0]}x{value[1]}"
    if isinstance(value, (list, tuple)):
        return ",".join(map(str, value)) or "none"
    return "none" if value is None or value == "" else str(value)


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` that shows every option's default as the flag takes it (:func:`shown_default`):
    "(required)" for a required option (no "default: None"), a list as a comma list (``10,20,40``),
    a size as ``HxW``, a switch as on/off."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.required and action.option_strings:  # a positional is required by its nature
            return text if "(required)" in text else f"{text} (required)"
        if "(default: " in text:  # the help says what the default means (a computed one)
            return text
        if "%(default)" in text or action.default is argparse.SUPPRESS or not action.option_strings:
            return super()._get_help_string(action) or ""
        return f"{text} (default: {shown_default(action.default, action.type)})"

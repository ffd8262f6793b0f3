"""Every training option in one place; saved as ``RUN/config.json`` next to each run.

Each field of :class:`TrainOptions` carries, beside its default, its help text, its range check
and whether it may change on ``--resume`` (:func:`option`). The argparse parser is built from the
fields, so a flag, its default and its check are written once. ``--config FILE`` reads a run's
``config.json`` as defaults (as sc_depth_pl's config files do); flags given on the command line win.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
import types
import typing
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

from ..args import check_size, csv_arg, flag_name, named_twice, network_size_arg, shown_default, size_arg, size_minimum, yes_no_arg
from ..memory import MALLOC_CHOICES, MALLOC_HELP
from .pruning.projections import METHODS as PRUNE_METHODS

__all__ = ["AUG_MODES", "TrainOptions", "option", "build_parser", "parse_train", "train_options", "parse_size",
           "resumable_options", "read_config", "LEGACY_DEFAULTS", "check_options", "problems_of"]

AUG_MODES = ("none", "standard", "naive", "augundo")
# What an option meant in runs written before it existed, where that differs from today's default
# (a run folder's config.json / checkpoint without the key): refs were augmented before --augment-refs.
LEGACY_DEFAULTS = {"augment_refs": True}
parse_size = size_arg  # ``type=`` for ``--size HxW`` (argparse reports its message); kept for old imports


def option(default: Any = None, help: str = "", *, factory: Callable[[], Any] | None = None,
           type: Callable[[str], Any] | None = None, choices: tuple | None = None, metavar: str | None = None,
           low: float | None = None, high: float | None = None, above: float | None = None, resumable: bool = False,
           flag: str | None = None, action: str | None = None, shown: str | None = None) -> Any:
    """A dataclass field with its command-line description.

    Args:
        default: the default (or ``factory`` for a mutable one).
        help: the help text (``--help`` appends the default).
        type, choices, metavar, action: as in ``argparse.add_argument``.
        low, high: inclusive range check, reported as ``--flag must be >= low, got v``.
        above: exclusive lower bound (``--flag must be > above``).
        resumable: may differ from the checkpoint's value on ``--resume``.
        flag: the flag when it is not ``--field-name`` (e.g. ``--no-progress``).
        shown: how ``--help`` shows the default, when not the value itself.
    """
    meta = dict(help=help, type=type, choices=choices, metavar=metavar, low=low, high=high, above=above,
                resumable=resumable, flag=flag, action=action, shown=shown)
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class TrainOptions:
    """Options of ``python -m integrations.sc_depth train`` (defaults: SC-Depth v1's release)."""

    data: str = option("", "SC-Depth-prepared folder (synthetic world or KITTI)", shown="required", metavar="DIR")
    out: str = option("", "run folder (config.json, log.csv, val.csv, last.pt, best.pt)", shown="required",
                      metavar="RUN", resumable=True)  # a moved or copied run folder resumes where it is
    aug: str = option("augundo", "augmentation mode", choices=AUG_MODES)
    preset: str = option("kitti-mono", "augundo preset for naive/augundo")
    disable: list[str] = option(help="paper codes to disable, e.g. ROT,TRN", factory=list, type=csv_arg,
                                metavar="CODES")
    degree: str | None = option(None, "naive/augundo: set the degree of augmentations, e.g. ROT:10,TRN:0.1 (the "
                                "far end of each range; integrations/sc_depth/degrees.py lists the codes)",
                                metavar="CODE:V,...", shown="the preset's")
    augment_refs: bool = option(False, "augundo: augment the reference frames' depth-net inputs too (yes), or only "
                                "the target's as in AugUndo's Algorithm 1 (no; docs/training.md has the measurement)",
                                type=yes_no_arg, metavar="yes|no")
    steps: int = option(1000, "total optimisation steps", low=1, resumable=True)
    batch_size: int = option(4, "snippets per step (per process under torchrun)", low=1)
    size: tuple[int, int] = option((128, 416), "frame size HxW, multiples of 32, at least 64", type=network_size_arg,
                                   metavar="HxW")
    seed: int = option(0, "seed of the initialisation, the batch order and the augmentations", low=0, high=2**63 - 1)
    train_sequences: list[str] | None = option(None, "sequences to train on", type=csv_arg, metavar="A,B",
                                               shown="the names in train.txt")
    max_frames: int | None = option(None, "keep the first N frames of each sequence", low=3, metavar="N",
                                    shown="all")
    checkpoint_every: int = option(100, "write last.pt every N steps (and at the end)", low=1, resumable=True)
    val_every: int = option(100, "validate on val (with ground truth) every N steps; 0: never", low=0,
                            resumable=True)
    val_frames: int = option(32, "at most this many validation frames", low=1, resumable=True)
    resume: bool = option(False, "continue exactly where RUN/last.pt left off", action="store_true", resumable=True)
    device: str = option("cpu", "device", choices=("cpu", "cuda"), resumable=True)
    lr: float = option(1e-4, "Adam learning rate", above=0.0)
    num_layers: int = option(18, "depth encoder ResNet depth (the pose net is a ResNet18, as released)",
                             type=int, choices=(18, 50))
    pretrained: str | None = option(None, "local torchvision ImageNet ResNet state_dict for the depth encoder "
                                    "(and the pose net with --num-layers 18)", metavar="PATH")
    pose_pretrained: str | None = option(None, "ImageNet ResNet18 state_dict for the pose net (needed with "
                                         "--pretrained and --num-layers 50)", metavar="PATH",
                                         shown="--pretrained with --num-layers 18")
    photo_weight: float = option(1.0, "alpha of Eq. 3.8 (photometric)", low=0.0)
    smooth_weight: float = option(0.1, "beta of Eq. 3.8 (smoothness)", low=0.0)
    geometry_weight: float = option(0.5, "gamma of Eq. 3.8 (geometry consistency)", low=0.0)
    num_scales: int = option(1, "depth scales in the loss (release: 1)", low=1, high=4)
    align_corners: bool = option(False, "fix inverse_warp's half-pixel quirk", action="store_true")
    min_valid: int = option(10000, "mean_on_mask threshold: fewer valid pixels give a zero term (release: 10000)",
                            low=0)
    stacked_depth: bool = option(False, "one depth-network call over the stacked target and reference frames "
                                 "(BatchNorm statistics then differ from the release's per-frame calls)",
                                 action="store_true")
    channels_last: bool = option(False, "channels_last memory format for the networks and their inputs "
                                 "(benchmarks/train_step.py measures its speed)", action="store_true")
    workers: int = option(0, "DataLoader workers", low=0, resumable=True)
    malloc: str = option("keep", MALLOC_HELP, choices=MALLOC_CHOICES, resumable=True)
    max_bad_steps: int = option(5, "stop after this many non-finite losses in a row", low=1, resumable=True)
    progress: bool = option(True, "a progress bar on stderr (--no-progress: none)", flag="--no-progress",
                            action="store_false", resumable=True)
    # pruning (integrations/sc_depth/pruning, docs/pruning.md); --steps stays the total: dense, ADMM, fine-tuning
    prune: str = option("none", "prune the encoders' 3x3 convolutions: ADMM, hard pruning, masked fine-tuning",
                        choices=PRUNE_METHODS)
    sparsity: float = option(0.556, "per-layer sparsity of irregular and filter pruning (pattern: 4 of 9 kept = 0.556)")
    patterns: int = option(8, "size of the pattern library (PatDNN: the most frequent centre + top-3 patterns)")
    connectivity: float = option(0.25, "pattern+connectivity: fraction of kernels removed per layer "
                                       "(least L2 norm kept by their best pattern)")
    admm_steps: int = option(80, "ADMM steps (after the dense steps)", low=0)
    finetune_steps: int = option(80, "masked fine-tuning steps after hard pruning (the run's last steps)", low=0)
    rho: float = option(1e-2, "initial ADMM penalty rho", above=0.0)
    rho_growth: float = option(1.5, "rho is multiplied by this at every Z/U update", low=1.0)
    admm_every: int = option(0, "Z/U update every N ADMM steps (0: --admm-steps // 8, at least 1)", low=0)
    prune_nets: list[str] = option(help="networks whose encoders are pruned", factory=lambda: ["depth", "pose"],
                                   type=csv_arg, metavar="depth,pose")
    init: str | None = option(None, "start from this run's weights (RUN/last.pt or a .pt file) instead of "
                              "from scratch; the optimiser starts afresh", metavar="RUN", shown="scratch")

    def stored(self) -> dict[str, Any]:
        """The options as config.json and the checkpoints keep them: the folders and files resolved to
        absolute paths, so that ``--config RUN/config.json`` and ``--resume`` work from any folder."""
        from .runfiles import PATH_OPTIONS

        out = asdict(self)
        for key in PATH_OPTIONS & out.keys():
            if out[key] is not None:
                out[key] = str(Path(out[key]).resolve())
        return out

    def to_json(self) -> str:
        return json.dumps(self.stored(), indent=2, sort_keys=True)

    def save(self, path: Path) -> None:
        """config.json, written atomically (a run killed while writing it leaves the previous one)."""
        from .runfiles import atomic_write

        text = (self.to_json() + "\n").encode()
        atomic_write(Path(path), lambda f: f.write(text))

    @property
    def pose_weights(self) -> str | None:
        """The pose net's ImageNet file: ``--pose-pretrained``, else ``--pretrained`` for a ResNet18 depth net."""
        if self.pose_pretrained is not None:
            return self.pose_pretrained
        return self.pretrained if self.num_layers == 18 else None


def resumable_options() -> frozenset[str]:
    """Names of the options that may change on ``--resume``; every other one must match the checkpoint."""
    return frozenset(f.name for f in fields(TrainOptions) if f.metadata.get("resumable"))


def _shown(value: Any, meta: dict) -> str:
    """A default as a user would type it (:func:`~integrations.args.shown_default`), or the field's
    own ``shown`` text where it has one (a switch that is off, an option whose default is computed)."""
    if meta.get("shown") and value in (None, "", True):
        return meta["shown"]
    return shown_default(value, meta.get("type"))


def read_options_file(cls: type, path: str | Path, legacy: dict | None = None, hint: str = "") -> dict:
    """A run's ``config.json`` as a dict of ``cls``'s options (``legacy`` fills options newer than the
    run); ValueError naming the file if it is damaged. Shared by every trainer's ``--config``."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{p}: no such config file") from None
    except (UnicodeDecodeError, ValueError) as e:  # JSONDecodeError, and Python's limit on an integer's digits
        raise ValueError(f"{p}: not a JSON config file ({e})") from None
    except OSError as e:  # a folder, no permission
        raise ValueError(f"{p}: cannot read the config file ({e.strerror or type(e).__name__})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{p}: a config file must hold a JSON object of options, got {type(data).__name__}")
    unknown = sorted(set(data) - {f.name for f in fields(cls)})
    if unknown:
        raise ValueError(f"{p}: unknown options {', '.join(unknown)}{hint}")
    problems = value_problems(cls, data)
    if problems:
        raise ValueError(f"{p}: {problems[0]}")
    meta = {f.name: f.metadata for f in fields(cls)}
    for key, value in data.items():
        if size_minimum(meta[key].get("type")) is not None and value is not None:  # JSON has lists: the field's tuple
            data[key] = tuple(value)
    return {**(legacy or {}), **data}


def value_problems(cls: type, values: dict) -> list[str]:
    """What argparse checks on the flags, checked on values given otherwise (a config.json, an options
    object built in Python): each value's type, a size's minimum, a choice among the field's choices."""
    hints = typing.get_type_hints(cls)
    meta = {f.name: f.metadata for f in fields(cls)}
    problems = []
    for key, value in values.items():
        shown = json.dumps(value) if _jsonable(value) else repr(value)
        if not _fits(list(value) if isinstance(value, tuple) else value, hints[key]):
            problems.append(f"option {key!r} must be {_describe(hints[key])}, got {shown}")
            continue
        minimum = size_minimum(meta[key].get("type"))
        if minimum is not None and value is not None:
            try:
                check_size(value, minimum)
            except ValueError as e:
                problems.append(f"option {key!r}: {e}")
        choices = meta[key].get("choices")
        if choices is not None and value is not None and value not in choices:  # argparse checks only flags
            problems.append(f"option {key!r} must be one of {', '.join(map(str, choices))}, got {shown}")
    return problems


def _jsonable(value: Any) -> bool:
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        return False
    return True


def problems_of(opts: Any, check: Callable[[Any], list[str]]) -> list[str]:
    """Every problem with an options object built in Python, as the command line would find them:
    :func:`value_problems` first (a wrong type makes the other checks meaningless), then ``check``."""
    problems = value_problems(type(opts), {f.name: getattr(opts, f.name) for f in fields(opts)})
    return problems or check(opts)


def _fits(value: Any, hint: Any) -> bool:
    """Whether a JSON value can stand for a field annotated ``hint`` (int, float, str, bool, None,
    list[str], tuple[int, int] and unions of them)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, a) for a in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if origin in (list, tuple):
        if not isinstance(value, list):
            return False
        if origin is tuple and args and args[-1] is not Ellipsis:
            return len(value) == len(args) and all(_fits(v, a) for v, a in zip(value, args))
        return all(_fits(v, args[0]) for v in value) if args else True
    return True  # an annotation this reader does not know: left to the option's own checks


def _describe(hint: Any) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in args)
    if hint is type(None):
        return "null"
    plural = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}
    if origin is tuple and args and len(set(args)) == 1:
        return f"a list of {len(args)} {plural.get(args[0], str(args[0]))}"
    if origin in (list, tuple):
        return f"a list of {plural.get(args[0], str(args[0]))}" if args else "a list"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(hint, str(hint))


def read_config(path: str | Path) -> dict:
    """A run's ``config.json`` as a dict of known options; ValueError naming the file if it is damaged."""
    return read_options_file(TrainOptions, path, LEGACY_DEFAULTS)


def options_parser(cls: type, prog: str, description: str, defaults: dict | None = None,
                   types: dict[str, Callable[[str], Any]] | None = None) -> argparse.ArgumentParser:
    """One flag per field of the options dataclass ``cls`` (made with :func:`option`), plus ``--config``;
    ``defaults`` override the fields', ``types`` the parsers of some fields."""
    defaults, types = defaults or {}, types or {}
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--config", metavar="FILE", default=None,
                   help="a run's config.json whose options become the defaults; flags given here win (default: none)")
    for f in fields(cls):
        m = f.metadata
        default = defaults.get(f.name, f.default_factory() if f.default is MISSING else f.default)
        shown = "required" if m.get("shown") == "required" and f.name not in defaults else \
            f"default: {_shown(default, m)}"
        shown = shown.replace("%", "%%")  # argparse %-formats help: a --config value may hold a %
        kw: dict[str, Any] = dict(dest=f.name, default=default, help=f"{m['help']} ({shown})")
        flag = m["flag"] or flag_name(f.name)
        if m["action"] in ("store_true", "store_false") and f.name != "resume":
            # both ways, --X and --no-X: a switch that --config turned on (or off) can be turned back
            switch = p.add_argument(flag.replace("--no-", "--", 1), action=argparse.BooleanOptionalAction, **kw)
            switch.help = kw["help"]  # not BooleanOptionalAction's own "(default: True)" suffix
            continue
        if m["action"]:
            kw["action"] = m["action"]
        else:
            kw["type"] = types.get(f.name) or m["type"] or (type(f.default) if f.default not in (None, MISSING) else str)
            for key in ("choices", "metavar"):
                if m[key]:
                    kw[key] = m[key]
        p.add_argument(flag, **kw)
    return p


def range_problems(opts: Any) -> list[str]:
    """The numeric fields of an options dataclass outside their ``low``/``high``/``above`` bounds."""
    problems = []
    for f in fields(opts):
        v, m = getattr(opts, f.name), f.metadata
        if v is None or isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        flag = m["flag"] or flag_name(f.name)
        if isinstance(v, float) and not math.isfinite(v):  # NaN passes every comparison below, inf the upper ones
            problems.append(f"{flag} must be a finite number, got {v}")
            continue
        if m["low"] is not None and v < m["low"]:
            problems.append(f"{flag} must be >= {m['low']}, got {v}")
        if m["high"] is not None and v > m["high"]:
            problems.append(f"{flag} must be <= {m['high']}, got {v}")
        if m["above"] is not None and not v > m["above"]:
            problems.append(f"{flag} must be > {m['above']}, got {v}")
    return problems


def options_from_flags(cls: type, parser: argparse.ArgumentParser, argv: list[str]) -> Any:
    """``argv`` parsed by ``parser`` (one flag per field of ``cls``) into a ``cls``; no checks beyond
    argparse's (it exits with status 2 on a bad flag). ``--config`` is the parser's, not a field."""
    ns = vars(parser.parse_args(argv))
    ns.pop("config", None)
    return cls(**ns)


def parse_options(cls: type, argv: list[str], build: Callable[..., argparse.ArgumentParser],
                  read: Callable[[str], dict], check: Callable[[Any], list[str]]) -> Any:
    """``--config`` defaults, then the flags, then ``check``; argparse exits with status 2 and a message."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", default=None)
    known, _ = pre.parse_known_args(argv)
    defaults = {}
    if known.config is not None and not known.config.strip():  # an empty "$CFG": not "no config"
        print(f"{build().prog}: error: --config: an empty file name", file=sys.stderr)
        sys.exit(2)
    if known.config:
        try:
            defaults = read(known.config)
        except (FileNotFoundError, ValueError) as e:  # a file's problem: one line, as for every file read
            print(f"{build().prog}: error: --config: {e}", file=sys.stderr)
            sys.exit(2)
        defaults = {k: v for k, v in defaults.items() if k not in ("resume", "out")}  # a new run of the same setup
    parser = build(defaults)
    opts = options_from_flags(cls, parser, argv)
    problems = check(opts)
    if problems:
        parser.error("; ".join(problems) + (f" (defaults from --config {known.config})" if known.config else ""))
    return opts


def build_parser(defaults: dict | None = None) -> argparse.ArgumentParser:
    """The ``train`` parser, one flag per :class:`TrainOptions` field; ``defaults`` override the fields'."""
    return options_parser(TrainOptions, "python -m integrations.sc_depth train",
                          "Train SC-Depth v1 with none|standard|naive|augundo augmentation.", defaults,
                          types={"max_frames": int})


def shown_option(key: str, value: Any) -> str:
    """A train option's value as a user types its flag (``128x416``, ``a,b``, ``on``), as ``--help`` shows it."""
    kind = next(f.metadata.get("type") for f in fields(TrainOptions) if f.name == key)
    return shown_default(tuple(value) if isinstance(value, list) and size_minimum(kind) else value, kind)


def train_options(argv: list[str], allow_abbrev: bool = True) -> TrainOptions:
    """``argv`` parsed by train's parser (no ``--config`` defaults, no checks beyond argparse's), for
    code that builds train command lines; a bad flag is a ValueError with argparse's message (no
    usage printed, no exit). ``allow_abbrev=False`` refuses abbreviated flags (``--see 3`` is then
    not ``--seed 3``)."""
    parser = build_parser()
    parser.allow_abbrev = allow_abbrev
    return quiet_options(TrainOptions, parser, argv)


def quiet_options(cls: type, parser: argparse.ArgumentParser, argv: list[str]) -> Any:
    """:func:`options_from_flags`, with a bad flag as a ValueError holding argparse's message instead
    of the usage on stderr and an exit (for code that checks the command lines it builds)."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return options_from_flags(cls, parser, argv)
    except SystemExit:
        raise ValueError((err.getvalue().strip().splitlines()[-1:] or [""])[0].split("error: ", 1)[-1]) from None


def check_options(opts: TrainOptions) -> list[str]:
    """Every problem with ``opts`` (ranges from the fields, then the checks that read files)."""
    problems = range_problems(opts)
    if not opts.data:
        problems.append("--data is required (or a --config that names it)")
    if not opts.out:
        problems.append("--out is required")
    for flag, path in (("--pretrained", opts.pretrained), ("--pose-pretrained", opts.pose_pretrained)):
        if path is not None and not opts.resume and not Path(path).is_file():  # a resume takes last.pt's weights
            problems.append(f"{flag} {path}: no such file")
    if opts.train_sequences is not None:
        if not opts.train_sequences:
            problems.append("--train-sequences names no sequence")
        problems += [p for p in [named_twice("--train-sequences", opts.train_sequences)] if p]
    if opts.pretrained is not None and opts.num_layers != 18 and opts.pose_pretrained is None:
        problems.append("--pretrained with --num-layers 50: the pose net is a ResNet18 (as released) and needs "
                        "ImageNet ResNet18 weights too; pass --pose-pretrained PATH")
    from .pruning import check_prune_options

    problems += check_prune_options(opts)
    from .degrees import build_pipeline

    try:  # checked in every mode: none and standard do not use them, but a typo is still a typo
        build_pipeline(opts.preset, disable=opts.disable, degree=opts.degree)
    except ValueError as e:
        problems.append(f"--preset/--disable/--degree: {e}")
    return problems


def parse_train(argv: list[str]) -> TrainOptions:
    """Parse and validate; argparse exits with status 2 and a message on bad flags or a bad --config."""
    return parse_options(TrainOptions, argv, build_parser, read_config, check_options)

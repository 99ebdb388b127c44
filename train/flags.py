"""A training script's flags, declared once as a frozen dataclass: each field is one `--flag-name` whose type
comes from the annotation, whose help, bounds and argparse group from `flag(...)`, so that the command line,
its range checks and the typed settings the script reads are one declaration.

    @dataclass(frozen=True, kw_only=True)
    class Args:
        out: Path = flag(help="output folder")                      # no default: required
        epochs: int = flag(10, help="epochs to run", bounds=(1, None))
        lr: float = flag(1e-3, help="Adam learning rate", bounds=(0, None), low_open=True)
        expert: Literal["pibt", "lacam"] = flag("pibt", help="whose moves")
        quiet: bool = flag(False, help="no progress bars")         # --quiet (store_true)

    args = parse(Args, argv, prog="python -m train.x")              # an Args, or exit 2 in one line

Annotations understood: int, float, str, Path, bool (default False: `--x`; default True: `--x/--no-x`),
`Literal[...]` (choices), `X | None` (default None), `tuple[X, ...]` (one or more values after the flag, or with
`repeat=True` one per use of it), `tuple[X, X]` (exactly two). Every number is refused unless finite (an int: within +-MAX_INT);
`bounds=(low, high)` (None: open) bounds it, `low_open` / `high_open` exclude the ends. Each bad value is
argparse's one-line error, exit status 2 (`OneLineParser`). Checks between flags stay in each script's `check` (a `UsageError`)."""

from __future__ import annotations

import argparse
import dataclasses
import math
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Generic, Literal, NoReturn, TypeVar, Union, get_args, get_origin

A = TypeVar("A")
T = TypeVar("T", int, float)
# An int flag's default bound either way: a billion of anything (scenarios, epochs, timesteps, workers) is past
# what one machine runs, and every array sized by such a count, or a product of two, stays inside int64.
MAX_INT = 10**9
# A seed flag's bounds: every generator it seeds (numpy's legacy one takes < 2^32, after a run's offsets) takes it
SEED_BOUNDS = (0, 2**31 - 1)
SCALARS: dict[Any, Callable[[str], Any]] = {int: int, float: float, str: str, Path: Path}


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage block) and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def bounded(
    kind: Callable[[str], T],
    low: float = -math.inf,
    high: float = math.inf,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> Callable[[str], T]:
    """An argparse type: `kind(text)`, refused unless finite (no nan, no inf) and within [low, high] (an end
    excluded with `low_open` / `high_open`)."""

    def parse(text: str) -> T:
        value = kind(text)
        number = value if isinstance(value, int) else float(value)  # an int of any size compares exactly
        if not isinstance(number, int) and not math.isfinite(number):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {_short(text)}")
        if number < low or number > high or (low_open and number == low) or (high_open and number == high):
            lo, hi = "(" if low_open else "[", ")" if high_open else "]"
            raise argparse.ArgumentTypeError(f"must be in {lo}{_show(low)}, {_show(high)}{hi}, got {_short(text)}")
        return value

    parse.__name__ = kind.__name__
    return parse


def _short(text: str) -> str:
    """A refused value as the error shows it: at most 40 characters."""
    return text if len(text) <= 40 else f"{text[:37]}..."


def _show(end: float) -> str:
    """A bound as the error shows it: 2147483647, not 2.14748e+09."""
    return str(int(end)) if math.isfinite(end) and float(end).is_integer() else f"{end:g}"


def positive(kind: Callable[[str], T]) -> Callable[[str], T]:
    """An argparse type: `kind(text)`, refused unless finite and > 0."""
    return bounded(kind, low=0.0, low_open=True)


def flag(
    default: Any = dataclasses.MISSING,
    *,
    help: str,
    bounds: tuple[float | None, float | None] | None = None,
    low_open: bool = False,
    high_open: bool = False,
    choices: Sequence[Any] | None = None,
    group: str | None = None,
    repeat: bool = False,
    metavar: str | tuple[str, ...] | None = None,
) -> Any:
    """A dataclass field that is one flag: its default (none: the flag is required), help text, bounds, the
    choices of a non-Literal string, its --help group, and for a tuple, `repeat`: one value per use of the flag
    (--add-dataset A --add-dataset B) rather than all after one (--conv-channels 16 32)."""
    meta = dict(
        help=help,
        bounds=bounds,
        low_open=low_open,
        high_open=high_open,
        choices=choices,
        group=group,
        repeat=repeat,
        metavar=metavar,
    )
    return dataclasses.field(default=default, metadata=meta)


def redefault(cls: type, name: str, default: Any) -> Any:
    """`cls`'s flag `name` with another default (a script whose scenarios differ from the shared defaults)."""
    found = next(f for f in dataclasses.fields(cls) if f.name == name)
    return dataclasses.field(default=default, metadata=found.metadata)


def _optional(kind: Any) -> tuple[Any, bool]:
    """(X, True) for `X | None`, else (kind, False)."""
    if get_origin(kind) in (Union, types.UnionType):
        rest = [k for k in get_args(kind) if k is not type(None)]
        if len(rest) == 1 and len(get_args(kind)) == 2:
            return rest[0], True
        raise TypeError(f"flag type {kind} is not X | None")
    return kind, False


def _scalar(kind: Any, meta: typing.Mapping[str, Any]) -> tuple[Callable[[str], Any], Sequence[Any] | None]:
    """The argparse `type` (bounded, finite for numbers) and choices of one value of annotation `kind`."""
    choices = meta["choices"]
    if get_origin(kind) is Literal:
        choices = get_args(kind)
        kind = type(choices[0])
    if kind not in SCALARS:
        raise TypeError(f"flag type {kind!r} is not one of int, float, str, Path, bool, Literal, tuple")
    parse = SCALARS[kind]
    if kind in (int, float):
        low, high = meta["bounds"] or (None, None)
        end = MAX_INT if kind is int else math.inf
        parse = bounded(
            parse,
            -end if low is None else low,
            end if high is None else high,
            low_open=meta["low_open"],
            high_open=meta["high_open"],
        )
    return parse, choices


def _argument(field: dataclasses.Field[Any], kind: Any) -> tuple[list[str], dict[str, Any]]:
    """argparse's (names, keyword arguments) for one dataclass field of annotation `kind`."""
    meta = field.metadata
    name = "--" + field.name.replace("_", "-")
    required = field.default is dataclasses.MISSING
    default = None if required else field.default
    options: dict[str, Any] = {"dest": field.name, "help": meta["help"]}
    kind, _ = _optional(kind)
    if kind is bool:
        if default:
            return [name], {**options, "action": argparse.BooleanOptionalAction, "default": True}
        return [name], {**options, "action": "store_true", "default": False}
    options["default"] = default
    if get_origin(kind) is tuple:  # several values: after one flag (nargs), or one per use (repeat)
        items = get_args(kind)  # (X, ...) any number, (X, X) two
        count = "+" if items[-1] is Ellipsis else len(items)
        many = {"action": "append", "default": None} if meta["repeat"] else {"nargs": count}
        options.update(many, metavar=field.name.split("_")[-1].upper())
        kind = items[0]
    parse, choices = _scalar(kind, meta)
    options.update(type=parse, required=required)
    if choices is not None:
        options["choices"] = tuple(choices)
    if meta["metavar"] is not None:
        options["metavar"] = meta["metavar"]
    return [name], options


class _DefaultsShown(argparse.ArgumentDefaultsHelpFormatter):
    """--help with each flag's default, unless it has none to show (None, False) or its help says it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class FlagParser(OneLineParser, Generic[A]):
    """The parser `parser_for` builds: `parse(argv)` gives the flags dataclass itself."""

    flags: type[A]

    def parse(self, argv: Sequence[str] | None = None) -> A:
        """`argv` (None: this process's) as a `self.flags`, or argparse's one-line error and exit status 2."""
        return from_namespace(self.flags, self.parse_args(None if argv is None else list(argv)))


def parser_for(cls: type[A], prog: str, description: str = "") -> FlagParser[A]:
    """The argparse parser of the flags dataclass `cls`: one `--flag-name` per field, in the fields' groups
    (ordered as `cls.GROUPS` lists them, then by first use), defaults shown in --help."""
    parser: FlagParser[A] = FlagParser(prog=prog, description=description, formatter_class=_DefaultsShown)
    parser.flags = cls
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    order = dict.fromkeys([*getattr(cls, "GROUPS", ()), *(f.metadata["group"] for f in fields)])
    for title in order:
        target: Any = parser if title is None else parser.add_argument_group(title)
        for field in fields:
            if field.metadata["group"] == title:
                names, options = _argument(field, hints[field.name])
                target.add_argument(*names, **options)
    return parser


def from_namespace(cls: type[A], namespace: argparse.Namespace) -> A:
    """`cls` built from what `parser_for(cls)` parsed: tuple flags as tuples, an unused repeated flag its
    default."""
    values = {}
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        value = getattr(namespace, field.name)
        if isinstance(value, list):
            value = tuple(value)
        elif value is None and field.metadata["repeat"]:
            value = field.default
        values[field.name] = value
    return cls(**values)


def parse(cls: type[A], argv: Sequence[str] | None, prog: str, description: str = "") -> A:
    """`argv` (None: this process's) parsed into a `cls`, or argparse's one-line error and exit status 2."""
    return parser_for(cls, prog, description).parse(argv)

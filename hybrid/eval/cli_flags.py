"""What every `mapf-hybrid` sub-command shares: the one-line parser, `Command`, the bounded number types and
the env flags (`--collision`, `--on-target`, `--max-steps`, `--seed`) with the `EnvSettings` they make.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from envs.settings import EnvSettings

PROG = "mapf-hybrid"
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: `prog: error: message (see prog --help)`, exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class UsageError(ValueError):
    """A flag value the parser could not check by itself (reported like an argparse error, exit 2)."""


@dataclass(frozen=True)
class Command:
    """A sub-command: `configure(parser)` adds its flags, `run(args)` does it and returns the exit code."""

    help: str
    description: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


MAX_INTEGER = 2**62  # no integer flag beyond this: every count the kernels get stays inside int64
MAX_BASE_SEED = 10**9 - 1  # --seed: base * 1,000,000 + map * 1,000 + agents stays exact in int64 and float64
MAX_WORKERS = 1024  # --workers: processes on one machine (a Ray cluster takes as many as it has)
MAX_AGENTS = 999  # --agents: the seed formula's bound (agents < 1000)
MAX_MAPS = 1000  # --maps, --first-map: the seed formula's bound (maps < 1000)
DEFAULT_PLACEMENTS = 10  # --map-file without --scen: POGEMA placements (map indices) when --maps is not given
MAX_DEFAULT_AGENTS = 100  # --map-file --scen without --agents: every line of the files, when they hold at most this


def bounded(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: an integer in [low, high], else a one-line error saying the range."""

    def check(text: str) -> int:
        value = integer(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be an integer in {low}..{high:,}, got {value:,}")
        return value

    check.__name__ = f"integer in {low}..{high}"
    return check


def positive(text: str) -> int:
    return bounded(1, MAX_INTEGER)(text)


def non_negative(text: str) -> int:
    return bounded(0, MAX_INTEGER)(text)


def integer(text: str) -> int:
    """Digits (an optional sign, '_' separators) as an int; 1e3, 2.0, nan, 2**70 are refused in one line."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r} (write it in digits, e.g. 1000)") from None
    if abs(value) > MAX_INTEGER:
        raise argparse.ArgumentTypeError(f"{text[:30]!r} is too large (at most 2**62)")
    return value


def folder(text: str) -> Path:
    if not text.strip():
        raise argparse.ArgumentTypeError("must name a folder, got an empty string")
    return Path(text)


def add_env_flags(parser: argparse.ArgumentParser) -> None:
    from envs.rules import COLLISION_RULES, ON_TARGET_MODES
    from envs.settings import MAX_EPISODE_STEPS

    parser.add_argument(
        "--collision",
        default=None,
        choices=list(COLLISION_RULES),
        help="conflict rule: random_priority (the paper's: a random contender wins), priority "
        "(agent index order, POGEMA's default), soft (classic MAPF). Default: the suite's "
        "(random_priority for the paper's suites, soft for the pogema-* ones)",
    )
    parser.add_argument(
        "--on-target",
        default=None,
        choices=list(ON_TARGET_MODES),
        help="finish: an agent leaves the grid at its goal (the paper's); nothing: it stays (classic MAPF); "
        "restart: it gets a new goal at once (lifelong MAPF, scored by throughput). Default: the suite's (finish "
        "for the paper's suites, nothing for the pogema-* ones, restart for the pogema-lifelong-* ones)",
    )
    parser.add_argument(
        "--max-steps",
        type=bounded(1, MAX_EPISODE_STEPS),
        default=None,
        metavar="K",
        help="episode length limit K_max in joint steps. Default: the suite's (64 for the paper's "
        "suites, the benchmark's 128 or 256 for the pogema-* and pogema-lifelong-* ones)",
    )
    parser.add_argument(
        "--seed",
        type=bounded(0, MAX_BASE_SEED),
        default=0,
        help="base seed; episode (map m, k agents) uses seed*1000000 + m*1000 + k for the env and "
        "the algorithm, so every algorithm sees the same seed on the same (m, k) "
        "(default: %(default)s)",
    )


def settings_from_flags(args: argparse.Namespace, defaults: EnvSettings) -> EnvSettings:
    """The env settings of the --collision, --on-target and --max-steps flags; a flag not given keeps the suite's."""
    import dataclasses

    given = {
        "collision": args.collision,
        "on_target": args.on_target,
        "max_episode_steps": args.max_steps,
    }
    return dataclasses.replace(defaults, **{k: v for k, v in given.items() if v is not None})

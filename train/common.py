"""What the training scripts share: one-line usage errors, the scenario flags and their checks, the rule
that training seeds stay clear of the evaluation suites', and `main`'s error handling."""

from __future__ import annotations

import argparse
import sys
from typing import Callable

from envs.suites import TRAINING_SEED_START, SeedOverlapError, check_training_seeds

SEED_START = TRAINING_SEED_START
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """A flag combination that argparse itself cannot reject."""


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage block) and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def positive(kind):
    """An argparse type: `kind(text)`, refused unless > 0."""
    def parse(text: str):
        value = kind(text)
        if value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value
    parse.__name__ = kind.__name__
    return parse


def check_seeds_clear_of_suites(seeds) -> None:
    """Raise UsageError if any scenario seed lies in a seed range the evaluation suites looked at."""
    try:
        check_training_seeds(seeds)
    except SeedOverlapError as exc:
        raise UsageError(f"{exc} (--seed-start)") from None


def add_scenario_flags(group) -> None:
    """The random training scenarios' ranges: map size, obstacle density, agent count."""
    group.add_argument("--min-size", type=int, default=8)
    group.add_argument("--max-size", type=int, default=20)
    group.add_argument("--min-density", type=float, default=0.1)
    group.add_argument("--max-density", type=float, default=0.35)
    group.add_argument("--min-agents", type=int, default=2)
    group.add_argument("--max-agents", type=int, default=16, help="also capped at size*size/8")


def check_scenario_flags(args, min_size: int = 1) -> None:
    """UsageError for a negative --seed or an empty size, density or agent range."""
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    if not min_size <= args.min_size <= args.max_size:
        raise UsageError(f"need {min_size} <= --min-size <= --max-size, got {args.min_size}, {args.max_size}")
    if not 0.0 <= args.min_density <= args.max_density < 1.0:
        raise UsageError(f"need 0 <= --min-density <= --max-density < 1, got {args.min_density}, {args.max_density}")
    if not 1 <= args.min_agents <= args.max_agents:
        raise UsageError(f"need 1 <= --min-agents <= --max-agents, got {args.min_agents}, {args.max_agents}")


def check_gamma_and_radius(args) -> None:
    """UsageError for a discount outside [0, 1] or a negative observation radius (imitate, search_loop)."""
    if not 0.0 <= args.gamma <= 1.0:
        raise UsageError(f"--gamma must be in [0, 1], got {args.gamma}")
    if args.radius < 0:
        raise UsageError(f"--radius must be >= 0, got {args.radius}")


def run_main(parser: OneLineParser, argv: list[str] | None, check: Callable, body: Callable) -> int:
    """Parse `argv`, `check` the flags, run `body(args)`; a UsageError exits 2 in one line, Ctrl-C before
    `body` catches it exits 130 (nothing worth saving yet)."""
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    try:
        check(args)
        return body(args)
    except UsageError as exc:
        parser.error(str(exc))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 2

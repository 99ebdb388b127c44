"""The training scripts' command line: one-line usage errors, the scenario and episode flags with their checks
and the typed settings built once from them, the rule that training seeds stay clear of the evaluation
suites', and `main`'s error handling."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Iterable
from typing import NoReturn, TypeVar

from envs.errors import EnvsError
from envs.settings import EnvSettings
from envs.suites import TRAINING_SEED_START, SeedOverlapError, check_training_seeds
from train.run import EXIT_INTERRUPTED, NonFiniteLoss
from train.scenarios import ScenarioRanges

SEED_START = TRAINING_SEED_START
T = TypeVar("T", int, float)


class UsageError(Exception):
    """A flag combination that argparse itself cannot reject."""


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage block) and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def positive(kind: Callable[[str], T]) -> Callable[[str], T]:
    """An argparse type: `kind(text)`, refused unless finite and > 0."""
    return bounded(kind, low=0.0, low_open=True)


def bounded(
    kind: Callable[[str], T], low: float = -math.inf, high: float = math.inf, *, low_open: bool = False
) -> Callable[[str], T]:
    """An argparse type: `kind(text)`, refused unless finite (no nan, no inf) and within [low, high]
    ((low, high] with `low_open`)."""

    def parse(text: str) -> T:
        value = kind(text)
        number = float(value)
        if not math.isfinite(number):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
        if number < low or number > high or (low_open and number == low):
            lo = "(" if low_open else "["
            raise argparse.ArgumentTypeError(f"must be in {lo}{low:g}, {high:g}], got {text}")
        return value

    parse.__name__ = kind.__name__
    return parse


FRACTION = bounded(float, 0.0, 1.0)  # a share or a density: finite, in [0, 1]
DISCOUNT = bounded(float, 0.0, 1.0)  # a discount: finite, in [0, 1]
FINITE = bounded(float)  # any finite float


def check_seeds_clear_of_suites(seeds: Iterable[int]) -> None:
    """Raise UsageError if any scenario seed lies in a seed range the evaluation suites looked at."""
    try:
        check_training_seeds(seeds)
    except SeedOverlapError as exc:
        raise UsageError(f"{exc} (--seed-start)") from None


def add_scenario_flags(group: argparse._ArgumentGroup) -> None:
    """The random training scenarios' ranges: map size, obstacle density, agent count."""
    defaults = ScenarioRanges()
    group.add_argument("--min-size", type=int, default=defaults.min_size)
    group.add_argument("--max-size", type=int, default=defaults.max_size)
    group.add_argument("--min-density", type=FRACTION, default=defaults.min_density)
    group.add_argument("--max-density", type=FRACTION, default=defaults.max_density)
    group.add_argument("--min-agents", type=int, default=defaults.min_agents)
    group.add_argument("--max-agents", type=int, default=defaults.max_agents, help="also capped at size*size/8")


def add_backend_flags(group: argparse._ArgumentGroup) -> None:
    """--backend and --address: where the episodes are played (hybrid.eval.ray_backend; docs/distributed.md)."""
    group.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="play the episodes in local processes, or as Ray tasks (a local Ray of --workers CPUs, or the "
        "cluster at --address; the ray extra); the data does not depend on it (default: local)",
    )
    group.add_argument("--address", default=None, help="with --backend ray: the Ray cluster to join (HOST:PORT)")


def check_backend_flags(args: argparse.Namespace) -> None:
    """--address only with --backend ray, and Ray installed for it: one-line `UsageError`s otherwise."""
    if args.address is not None and args.backend != "ray":
        raise UsageError("--address needs --backend ray")
    if args.backend == "ray":
        from hybrid.errors import HybridError
        from hybrid.eval.ray_backend import import_ray

        try:
            import_ray()
        except HybridError as exc:
            raise UsageError(str(exc)) from None


def check_scenario_flags(args: argparse.Namespace, min_size: int = 2) -> None:
    """UsageError for a negative --seed or an empty size, density or agent range."""
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    if not min_size <= args.min_size <= args.max_size:
        raise UsageError(f"need {min_size} <= --min-size <= --max-size, got {args.min_size}, {args.max_size}")
    if not 0.0 <= args.min_density <= args.max_density < 1.0:
        raise UsageError(f"need 0 <= --min-density <= --max-density < 1, got {args.min_density}, {args.max_density}")
    if not 1 <= args.min_agents <= args.max_agents:
        raise UsageError(f"need 1 <= --min-agents <= --max-agents, got {args.min_agents}, {args.max_agents}")


def check_gamma_and_radius(args: argparse.Namespace) -> None:
    """UsageError for a discount outside [0, 1] or a negative observation radius (imitate, search_loop)."""
    if not 0.0 <= args.gamma <= 1.0:
        raise UsageError(f"--gamma must be in [0, 1], got {args.gamma}")
    if args.radius < 0:
        raise UsageError(f"--radius must be >= 0, got {args.radius}")


def scenario_ranges(args: argparse.Namespace) -> ScenarioRanges:
    """The scenario flags (`add_scenario_flags`) as ScenarioRanges."""
    return ScenarioRanges(
        min_size=args.min_size,
        max_size=args.max_size,
        min_density=args.min_density,
        max_density=args.max_density,
        min_agents=args.min_agents,
        max_agents=args.max_agents,
    )


def env_settings(args: argparse.Namespace, obs_radius: int) -> EnvSettings:
    """--collision and --max-steps with observation radius `obs_radius` as EnvSettings (UsageError if invalid)."""
    try:
        return EnvSettings(collision=args.collision, max_episode_steps=args.max_steps, obs_radius=obs_radius)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def run_main(
    parser: OneLineParser,
    argv: list[str] | None,
    check: Callable[[argparse.Namespace], None],
    body: Callable[[argparse.Namespace], int],
) -> int:
    """Parse `argv`, `check` the flags, run `body(args)`; a UsageError (or a seed in the suites' ranges) exits 2
    in one line, a non-finite loss exits 1 in one line (the last good checkpoint stays the newest), Ctrl-C
    before `body` catches it exits 130 (nothing worth saving yet)."""
    args = parser.parse_args(argv)
    try:
        check(args)
        return body(args)
    except UsageError as exc:
        parser.error(str(exc))
    except SeedOverlapError as exc:
        parser.error(f"{exc} (--seed-start)")
    except EnvsError as exc:  # e.g. the scenario flags ask for agents a generated map cannot hold
        parser.error(f"{exc} (check the scenario flags)")
    except NonFiniteLoss as exc:
        print(
            f"{parser.prog}: error: {exc}; training stopped, the checkpoints written before it are kept",
            file=sys.stderr,
        )
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def argv_of(argv: list[str] | None) -> list[str]:
    """The command-line arguments `main(argv)` runs with: `argv`, or this process's."""
    return list(sys.argv[1:] if argv is None else argv)

"""The training scripts' command line: one-line usage errors, the scenario and episode flags with their checks
and the typed settings built once from them, the rule that training seeds stay clear of the evaluation
suites', and `main`'s error handling."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from envs.errors import EnvsError
from envs.settings import EnvSettings
from envs.suites import TRAINING_SEED_START, SeedOverlapError, check_training_seeds
from hybrid.errors import RunStopped
from train.flags import FlagParser, bounded, flag
from train.run import EXIT_INTERRUPTED, NonFiniteLoss
from train.scenarios import ScenarioRanges

SEED_START = TRAINING_SEED_START
SCENARIOS = "training scenarios"  # the --help group of ScenarioFlags
BACKEND = "where the episodes are played"  # the --help group of BackendFlags
A = TypeVar("A")
FRACTION = bounded(float, 0.0, 1.0)  # a share or a density: finite, in [0, 1]
DISCOUNT = bounded(float, 0.0, 1.0)  # a discount: finite, in [0, 1]
FINITE = bounded(float)  # any finite float
_RANGES = ScenarioRanges()
MAX_SIDE = 1024  # --min-size/--max-size: POGEMA's own bound on a generated map's side
MAX_AGENTS = 10_000  # --min-agents/--max-agents: POGEMA's own bound on num_agents


class UsageError(Exception):
    """A flag combination that argparse itself cannot reject."""


@dataclass(frozen=True, kw_only=True)
class ScenarioFlags:
    """The random training scenarios' ranges: map size, obstacle density, agent count (`scenario_ranges`)."""

    min_size: int = flag(_RANGES.min_size, help="smallest map side", bounds=(2, MAX_SIDE), group=SCENARIOS)
    max_size: int = flag(_RANGES.max_size, help="largest map side", bounds=(2, MAX_SIDE), group=SCENARIOS)
    min_density: float = flag(
        _RANGES.min_density, help="lowest obstacle density", bounds=(0, 1), high_open=True, group=SCENARIOS
    )
    max_density: float = flag(
        _RANGES.max_density, help="highest obstacle density", bounds=(0, 1), high_open=True, group=SCENARIOS
    )
    min_agents: int = flag(_RANGES.min_agents, help="fewest agents", bounds=(1, MAX_AGENTS), group=SCENARIOS)
    max_agents: int = flag(
        _RANGES.max_agents, help="most agents; also capped at size*size/8", bounds=(1, MAX_AGENTS), group=SCENARIOS
    )


@dataclass(frozen=True, kw_only=True)
class BackendFlags:
    """--backend and --address: where the episodes are played (hybrid.eval.ray_backend; docs/distributed.md)."""

    backend: Literal["local", "ray"] = flag(
        "local",
        help="play the episodes in local processes, or as Ray tasks (a local Ray of --workers CPUs, or the "
        "cluster at --address; the ray extra); the data does not depend on it",
        group=BACKEND,
    )
    address: str | None = flag(None, help="with --backend ray: the Ray cluster to join (HOST:PORT)", group=BACKEND)


def check_seeds_clear_of_suites(seeds: Iterable[int]) -> None:
    """Raise UsageError if any scenario seed lies in a seed range the evaluation suites looked at."""
    try:
        check_training_seeds(seeds)
    except SeedOverlapError as exc:
        raise UsageError(f"{exc} (--seed-start)") from None


def check_backend_flags(args: BackendFlags) -> None:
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


def check_scenario_flags(args: ScenarioFlags) -> None:
    """UsageError for an empty size, density or agent range (each end is bounded at parse time)."""
    if args.min_size > args.max_size:
        raise UsageError(f"need --min-size <= --max-size, got {args.min_size}, {args.max_size}")
    if args.min_density > args.max_density:
        raise UsageError(f"need --min-density <= --max-density, got {args.min_density}, {args.max_density}")
    if args.min_agents > args.max_agents:
        raise UsageError(f"need --min-agents <= --max-agents, got {args.min_agents}, {args.max_agents}")


def scenario_ranges(args: ScenarioFlags) -> ScenarioRanges:
    """The scenario flags as ScenarioRanges."""
    return ScenarioRanges(
        min_size=args.min_size,
        max_size=args.max_size,
        min_density=args.min_density,
        max_density=args.max_density,
        min_agents=args.min_agents,
        max_agents=args.max_agents,
    )


def env_settings(args: Any, obs_radius: int) -> EnvSettings:
    """--collision and --max-steps with observation radius `obs_radius` as EnvSettings (UsageError if invalid)."""
    try:
        return EnvSettings(collision=args.collision, max_episode_steps=args.max_steps, obs_radius=obs_radius)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def run_main(
    parser: FlagParser[A], argv: list[str] | None, check: Callable[[A], None], body: Callable[[A], int]
) -> int:
    """Parse `argv`, `check` the flags, run `body(args)`; a UsageError (or a seed in the suites' ranges) exits 2
    in one line, a non-finite loss or a lost Ray exits 1 in one line (the last good checkpoint stays the newest), Ctrl-C
    before `body` catches it exits 130 (nothing worth saving yet)."""
    args = parser.parse(argv)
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
    except RunStopped as exc:  # a fault outside the run (Ray lost under it): one line, what was saved is kept
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def argv_of(argv: list[str] | None) -> list[str]:
    """The command-line arguments `main(argv)` runs with: `argv`, or this process's."""
    return list(sys.argv[1:] if argv is None else argv)

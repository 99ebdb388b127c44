"""One episode as a unit of work: what every pool runs, the local one (`hybrid.eval.evaluate`) and Ray's
(`hybrid.eval.ray_backend`).

A `Task` is an episode's key (`Episode`), its scenario and the env settings; `run_task(task)` builds the agent,
plays the episode (`run_episode`) and returns its JSON record (`episode_record`), in a worker process or in the
parent. The errors both pools raise live here too, so neither pool module imports the other.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from envs.settings import EnvSettings
from hybrid.errors import HybridError
from hybrid.errors import RunStopped as RunStopped
from hybrid.eval.agents import Agent, AlgorithmError, make_agent, parse_spec
from hybrid.eval.lifelong import GoalTrack, metric_fields

RECORD_FORMAT = 1


class EvaluationError(HybridError, ValueError):
    """A plan that cannot run: unknown suite, agent counts or maps out of range, bad workers, a mixed log."""


class EpisodeFailed(HybridError, RuntimeError):
    """An episode crashed or broke the rules (the validator's message and the episode's key are in the text)."""


def settings_record(settings: EnvSettings) -> dict[str, Any]:
    """The rules as each JSON line records them (`max_steps`: the key the logs have always used)."""
    return {"collision": settings.collision, "on_target": settings.on_target, "max_steps": settings.max_episode_steps}


@dataclass(frozen=True, order=True)
class Episode:
    """One unit of work and its key in the log: (suite, map, agents, algo label, seed)."""

    suite: str
    map: int
    agents: int
    algo: str
    seed: int

    @property
    def key(self) -> tuple[str, int, int, str, int]:
        return (self.suite, self.map, self.agents, self.algo, self.seed)


@dataclass(frozen=True)
class EpisodeOutcome:
    """What one played episode gives: the env's end metrics, the time of each `act` call, the wall time."""

    metrics: Mapping[str, float]  # CSR, ISR, EL, makespan, SoC, steps (envs.metrics.episode_metrics); lifelong:
    # avg_throughput, arrivals, goals_per_agent, throughput, steps (envs.metrics.lifelong_metrics)
    decision_times: tuple[float, ...]  # seconds per act() call, one per step
    wall_time: float  # seconds for the whole episode, validation included
    goal_changes: Mapping[str, list[int]] | None = None  # lifelong: each agent's goals (hybrid.eval.lifelong)


def run_episode(
    scenario: Any, agent: Agent, settings: EnvSettings, seed: int, observer: Callable[[Any], None] | None = None
) -> EpisodeOutcome:
    """Play `scenario` with `agent` to the end in `envs.MAPFEnv(scenario, observation_type="MAPF", settings=settings)`
    reset with `seed`, the agent acting from the observations alone.

    Each `agent.act(observation)` is timed with `time.perf_counter`. The recorded positions are checked
    with `envs.validate.validate_episode`; a broken rule raises `envs.validate.InvalidSolution`.
    `observer(env)` (rendering) is called after the reset and after every step. A lifelong episode (restart)
    runs to its step limit and keeps its goals as they change (`EpisodeOutcome.goal_changes`).
    """
    import envs
    from envs.metrics import episode_metrics
    from envs.validate import validate_episode

    started = time.perf_counter()
    future = int(getattr(agent, "future_goals_needed", 0))  # a lifelong planner told the future goals says how many
    env = envs.MAPFEnv(scenario, observation_type="MAPF", settings=settings, future_goals=future)
    observation, info = env.reset(seed=int(seed))
    agent.reset()
    track = GoalTrack(info["goals"]) if env.world.lifelong else None
    if observer is not None:
        observer(env)
    positions: list[np.ndarray] = []
    active: list[np.ndarray] = []
    times: list[float] = []
    done = bool(np.all(env.state.arrival >= 0))  # every agent already on its goal: nothing to play
    metrics: Mapping[str, float] = episode_metrics(env.state.arrival, 0, env.max_episode_steps) if done else {}
    while not done:
        tick = time.perf_counter()
        actions = agent.act(observation)
        times.append(time.perf_counter() - tick)
        observation, _, terminated, truncated, info = env.step(actions)
        positions.append(info["positions"])
        active.append(info["active"])
        if track is not None and env.state.reached is not None:
            track.add(info["goals"], env.state.reached)
        if observer is not None:
            observer(env)
        done = terminated or truncated
        if done:
            metrics = info["metrics"]  # the env adds them at the episode's end
    validate_episode(env.world.free, env.world.goals, scenario.starts, positions, active, env.world.on_target)
    return EpisodeOutcome(
        metrics=dict(metrics),
        decision_times=tuple(times),
        wall_time=time.perf_counter() - started,
        goal_changes=track.changes() if track is not None else None,
    )


def package_version() -> str:
    try:
        return importlib.metadata.version("mapf-hybrid")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def episode_record(episode: Episode, scenario: Any, settings: EnvSettings, outcome: EpisodeOutcome) -> dict[str, Any]:
    """The JSON line of a finished episode (a lifelong one's metrics: `hybrid.eval.lifelong.metric_fields`)."""
    times = np.asarray(outcome.decision_times, dtype=float)
    spec = parse_spec(episode.algo)
    return {
        "suite": episode.suite,
        "map": episode.map,
        "agents": episode.agents,
        "algo": episode.algo,
        "seed": episode.seed,
        "algo_name": spec.name,
        "overrides": dict(spec.overrides),
        "scenario": getattr(scenario, "name", ""),
        **settings_record(settings),
        **metric_fields(settings.on_target, outcome.metrics, outcome.goal_changes),
        "decision_time": {
            "mean": float(times.mean()) if times.size else 0.0,
            "p95": float(np.percentile(times, 95)) if times.size else 0.0,
            "max": float(times.max()) if times.size else 0.0,
            "per_step": [float(t) for t in times],
        },
        "wall_time": float(outcome.wall_time),
        "version": package_version(),
        "format": RECORD_FORMAT,
    }


@dataclass(frozen=True)
class Task:
    """An episode to play: its key, its scenario (the suite's instance) and the env settings (picklable)."""

    episode: Episode
    scenario: Any
    settings: EnvSettings


_WARMED: set[str] = set()  # algorithm labels this process has already warmed up


def warm_up(label: str, scenario: Any, settings: EnvSettings, seed: int) -> None:
    """One untimed `act` of a throwaway agent on a throwaway env, once per label and process.

    Numba compiles (or loads from its cache) a kernel on its first call; without this the first
    episode's first decision would carry that one-time cost into the decision-time statistics.
    Results are unaffected: the episode itself uses a fresh agent and env.
    """
    import envs

    if label in _WARMED:
        return
    play = envs.MAPFEnv(scenario, observation_type="MAPF", settings=settings)
    observation, _ = play.reset(seed=int(seed))
    if not bool(np.all(play.state.arrival >= 0)):
        agent = make_agent(label, seed=seed, settings=settings)
        agent.reset()
        agent.act(observation)
    _WARMED.add(label)


def warm_up_task(task: Task) -> None:
    """`warm_up` for the task's algorithm in a pool worker; a failure is left to the episode itself, which
    reports it in its own words."""
    ep = task.episode
    with contextlib.suppress(Exception):
        warm_up(ep.algo, task.scenario, task.settings, ep.seed)


def first_compiles(tasks: Sequence[Task]) -> list[Task]:
    """The tasks a pool warms up in parallel before its episodes on a first run (empty when every heavy kernel is
    in numba's cache): one per distinct set of heavy kernels (`first_run`), those first, then one per other
    algorithm. Each worker then compiles different kernels at the same time, once, and the others load them from
    the cache: without it every worker's first episode of each algorithm compiled the same kernels side by side,
    and a worker reaching a kernel another was still compiling compiled it again."""
    from hybrid.eval.first_run import _kernels, to_compile

    firsts: dict[str, Task] = {}
    for task in tasks:
        firsts.setdefault(task.episode.algo, task)
    if not to_compile(firsts):
        return []
    heavy: dict[frozenset, Task] = {}
    light: list[Task] = []
    for label, task in firsts.items():
        kernels = frozenset(_kernels(label))
        if not kernels:
            light.append(task)
        elif kernels not in heavy:
            heavy[kernels] = task
    return [*heavy.values(), *light]


def run_task(task: Task) -> dict[str, Any]:
    """Build the agent, play the episode, return its record (runs in a worker or in the parent)."""
    from envs.validate import InvalidSolution

    ep = task.episode
    where = f"episode map={ep.map} agents={ep.agents} algo={ep.algo!r} seed={ep.seed}"
    try:
        warm_up(ep.algo, task.scenario, task.settings, ep.seed)
        agent = make_agent(ep.algo, seed=ep.seed, settings=task.settings)
        outcome = run_episode(task.scenario, agent, task.settings, ep.seed)
    except InvalidSolution as exc:
        raise EpisodeFailed(f"{where} is invalid: {exc}") from None
    except AlgorithmError:
        raise
    except Exception as exc:  # noqa: BLE001 - re-raised with the episode named, picklable across processes
        raise EpisodeFailed(f"{where} failed: {type(exc).__name__}: {exc}") from None
    return episode_record(ep, task.scenario, task.settings, outcome)

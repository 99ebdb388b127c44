"""train.imitate's players and its dataset: the expert (PIBT, LaCAM or a hybrid planner) and the optional DAgger
roll-in agent named by an `ExpertConfig`, their episodes on many scenarios in worker processes, and the
saved dataset with its metadata."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from envs.settings import EnvSettings
from train.data import Rows, concat_rows, expert_episode, save_dataset
from train.run import progress
from train.scenarios import ScenarioSpec

if TYPE_CHECKING:
    from policies.base import Policy

EXPERTS = ("pibt", "lacam", "lacam_lns", "mcts")


@dataclass(frozen=True)
class ExpertConfig:
    """Who labels the states (`expert`: "pibt", "lacam" (`policies.LaCAMPolicy`: a whole plan, played step by
    step, searched again where the roll-in leaves it), "lacam_lns" (the same, LaCAM* and LNS: classic MAPF's
    shortest plans) or "mcts", a hybrid preset with optional iterations and
    checkpoint overrides) and who moves (`roll_in`: an algorithm spec of `mapf-hybrid eval`, or the expert)."""

    expert: str = "pibt"
    seed: int = 0
    mcts_preset: str = "subgoal_mamcts_plus"
    mcts_iterations: int | None = None
    mcts_checkpoint: str | None = None
    roll_in: str | None = None

    def make_expert(self, settings: EnvSettings) -> Policy:
        """The expert, seeded with `seed`, for the episodes' rules `settings`."""
        if self.expert == "pibt":
            from policies import PIBTPolicy

            return PIBTPolicy(seed=self.seed, settings=settings)
        if self.expert in ("lacam", "lacam_lns"):
            from policies import LaCAMLNSPolicy, LaCAMPolicy

            kind = LaCAMPolicy if self.expert == "lacam" else LaCAMLNSPolicy
            return kind(seed=self.seed, settings=settings)
        import hybrid  # optional and slow: only for the mcts expert

        overrides: dict[str, Any] = {"seed": self.seed}
        if self.mcts_iterations is not None:
            overrides["iterations"] = self.mcts_iterations
        if self.mcts_checkpoint is not None:
            overrides["checkpoint"] = self.mcts_checkpoint
        return hybrid.make_planner(self.mcts_preset, settings=settings, **overrides)

    def make_roll_in(self, settings: EnvSettings) -> Policy | None:
        """The roll-in agent that moves the agents while the expert labels the states, or None (the expert moves)."""
        if self.roll_in is None:
            return None
        from hybrid.eval.agents import make_agent  # the registry of `mapf-hybrid eval`'s algorithm specs

        return make_agent(self.roll_in, seed=self.seed, settings=settings)


@dataclass(frozen=True)
class DataConfig:
    """How the imitation episodes are played: the players, the episodes' rules, the value target's discount,
    the worker processes (the rows do not depend on them) and whether progress bars show."""

    players: ExpertConfig
    settings: EnvSettings
    gamma: float
    workers: int = 1
    quiet: bool = False
    backend: str = "local"  # or "ray": the episodes as Ray tasks (hybrid.eval.ray_backend.ray_map)
    address: str | None = None  # the Ray cluster to join (None: a local Ray of `workers` CPUs)

    def meta(self) -> dict[str, Any]:
        """The dataset metadata these settings decide."""
        p, s = self.players, self.settings
        return {
            "mcts_preset": p.mcts_preset,
            "mcts_iterations": p.mcts_iterations,
            "mcts_checkpoint": p.mcts_checkpoint,
            "roll_in": p.roll_in,
            "gamma": self.gamma,
            "radius": s.obs_radius,
            "max_steps": s.max_episode_steps,
            "collision": s.collision,
        }


_WORKER: dict[str, Any] = {}  # a forked worker's DataConfig
_PLAYERS: dict[DataConfig, tuple[Any, Any]] = {}  # a worker process's experts and roll-ins, built once per config


def _start_worker(config: DataConfig) -> None:
    _WORKER.update(config=config)


def _play_one(config: DataConfig, spec: ScenarioSpec) -> Rows:
    """One spec's rows in a worker (forked, or a Ray task): `config`'s expert and roll-in are built in the
    worker's first episode (an error there reaches the parent) and kept for the next ones."""
    if config not in _PLAYERS:
        players, settings = config.players, config.settings
        _PLAYERS[config] = (players.make_expert(settings), players.make_roll_in(settings))
    expert, roll_in = _PLAYERS[config]
    return expert_episode(spec, expert, config.settings, config.gamma, roll_in)[0]


def _play_in_worker(spec: ScenarioSpec) -> Rows:
    return _play_one(_WORKER["config"], spec)


def play_all(specs: list[ScenarioSpec], config: DataConfig, label: str) -> list[Rows]:
    """Every spec's episode rows, in order, from `config.workers` processes (each with its own expert), or from
    Ray tasks (`config.backend="ray"`). The expert is reset before every episode (its generator back to its
    seed), so the rows do not depend on the worker count or the backend."""
    bar: dict[str, Any] = dict(
        desc=f"{label} ({config.players.expert})", unit="scenario", total=len(specs), disable=config.quiet
    )
    if config.backend == "ray":
        from hybrid.eval.ray_backend import ray_map

        with progress(**bar) as shown:
            return ray_map(
                _play_one,
                [(spec,) for spec in specs],
                config.workers,
                config.address,
                (config,),
                lambda _: shown.update(1),
            )
    if config.workers <= 1:
        expert, roll_in = config.players.make_expert(config.settings), config.players.make_roll_in(config.settings)
        return [
            expert_episode(spec, expert, config.settings, config.gamma, roll_in)[0] for spec in progress(specs, **bar)
        ]
    import multiprocessing

    # fork: the workers need no pickling of the expert; nets are built and run on one torch thread
    # (policies.network.torch_threads), so no torch thread pool is forked
    with multiprocessing.get_context("fork").Pool(config.workers, _start_worker, (config,)) as pool:
        return list(progress(pool.imap(_play_in_worker, specs), **bar))


def build_dataset(
    config: DataConfig, specs: list[ScenarioSpec], path: Path, label: str = "dataset"
) -> tuple[Rows, dict[str, Any]]:
    """Play `specs` with the expert, save the rows to `path` and return them with the metadata saved beside
    them (what `train.data.load_dataset` reads back)."""
    rows = concat_rows(play_all(specs, config, label))
    meta = dataset_meta(config, specs)
    save_dataset(path, rows, meta)
    return rows, meta


def dataset_meta(config: DataConfig, specs: list[ScenarioSpec]) -> dict[str, Any]:
    """The metadata a dataset of `config`'s expert on `specs` is saved with: everything its rows depend on."""
    return {
        "expert": config.players.expert,
        "seed": config.players.seed,
        "seed_start": specs[0].seed if specs else None,
        "scenarios": len(specs),
        **config.meta(),
        "specs": [s.record() for s in specs],
    }

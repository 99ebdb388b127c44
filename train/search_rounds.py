"""The play half of a train.search_loop round: what it depends on (`RoundPlan`: the net-guided expert, the
scenarios, the discount and the rules), playing its episodes here or as Ray tasks (`play_round`, the same rows
either way) and finding a dataset saved earlier by the same settings (`saved_round`, for --resume)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from envs.settings import EnvSettings
from train.data import Rows, concat_rows, expert_episode, load_dataset, save_dataset
from train.run import progress
from train.scenarios import ScenarioSet, ScenarioSpec

if TYPE_CHECKING:
    from hybrid.mcts.planner import Planner
    from policies.network import PolicyValueNet

# a saved round's dataset is reused on --resume only if these (and, for round 1, --init) are the same
SAME_PLAY = ("round", "preset", "iterations", "seed", "seed_start", "scenarios", "gamma", "max_steps", "collision")


@dataclass(frozen=True)
class RoundPlan:
    """What the rounds' play depends on: the net-guided expert, the scenarios, the discount and the rules."""

    preset: str
    iterations: int
    seed: int
    init: str | None
    scenarios: ScenarioSet  # round 1's; later rounds' follow them (`specs`)
    gamma: float
    settings: EnvSettings

    def specs(self, r: int) -> list[ScenarioSpec]:
        """Round r's scenarios: seeds after the previous rounds' (no overlap), sizes drawn from (seed, r)."""
        first = self.scenarios.seed_start + (r - 1) * self.scenarios.count
        return replace(self.scenarios, seed_start=first, rng_seed=(self.seed, r)).specs()

    def make_expert(self, net: PolicyValueNet, r: int) -> Planner:
        """The round's search expert: the preset guided by the current net."""
        import hybrid
        from hybrid.mcts.planner import Planner

        planner = hybrid.make_planner(
            self.preset,
            net=net,
            iterations=self.iterations,
            seed=self.seed * 1000 + r,
            gamma=self.gamma,
            settings=self.settings,
        )
        assert isinstance(planner, Planner)  # a network preset: never anchored
        return planner

    def record(self, r: int) -> dict[str, Any]:
        """Round r's settings as its dataset's metadata records them."""
        s = self.settings
        return {
            "round": r,
            "preset": self.preset,
            "iterations": self.iterations,
            "seed": self.seed,
            "init": self.init,
            "seed_start": self.scenarios.seed_start,
            "scenarios": self.scenarios.count,
            "gamma": self.gamma,
            "radius": s.obs_radius,
            "max_steps": s.max_episode_steps,
            "collision": s.collision,
        }


@dataclass(frozen=True)
class Backend:
    """Where a round's episodes are played: here, or as Ray tasks (`hybrid.eval.ray_backend.ray_map`)."""

    name: str = "local"
    workers: int = 1
    address: str | None = None


def _guided_episode(expert: Planner, settings: EnvSettings, gamma: float, spec: ScenarioSpec) -> tuple[Rows, Any]:
    """One scenario's rows and metrics by `expert` (a Ray task; the expert is reset per episode, as here)."""
    return expert_episode(spec, expert, settings, gamma)


def play_round(
    plan: RoundPlan, net: PolicyValueNet, r: int, path: Path, quiet: bool, backend: Backend | None = None
) -> tuple[Rows, dict[str, float]]:
    """Round r's episodes by the net-guided expert: (the rows, saved to `path`; mean ISR, CSR, episode length).
    The same rows whether played here or on Ray (`backend`)."""
    specs = plan.specs(r)
    expert = plan.make_expert(net, r)
    parts, metrics = [], []
    bar = progress(total=len(specs), desc=f"round {r} play", unit="scenario", leave=False, disable=quiet)

    def arrived(result: tuple[Rows, Any]) -> None:
        parts.append(result[0])
        metrics.append(result[1])
        bar.update(1)
        bar.set_postfix(ISR=f"{np.mean([x['ISR'] for x in metrics]):.3f}")

    with bar:
        if backend is not None and backend.name == "ray":
            from hybrid.eval.ray_backend import ray_map

            played = ray_map(
                _guided_episode,
                [(spec,) for spec in specs],
                backend.workers,
                backend.address,
                (expert, plan.settings, plan.gamma),
                arrived,
            )
            parts, metrics = [rows for rows, _ in played], [m for _, m in played]  # in scenario order
        else:
            for spec in specs:
                arrived(expert_episode(spec, expert, plan.settings, plan.gamma))
    data = concat_rows(parts)
    stats = {
        "isr": float(np.mean([m["ISR"] for m in metrics])),
        "csr": float(np.mean([m["CSR"] for m in metrics])),
        "episode_length": float(np.mean([m["steps"] for m in metrics])),
    }
    meta = {**plan.record(r), "stats": stats, "episodes": [{**s.record(), **m} for s, m in zip(specs, metrics)]}
    save_dataset(path, data, meta)
    return data, stats


def saved_round(plan: RoundPlan, r: int, path: Path) -> tuple[Rows, dict[str, float]] | None:
    """A dataset saved earlier for round r by the same settings (resume), or None if there is none that fits."""
    if not path.is_file():
        return None
    data, meta = load_dataset(path, plan.settings.obs_radius)
    keys = SAME_PLAY + (("init",) if r == 1 else ())  # later rounds' expert is the previous round's checkpoint
    wanted = plan.record(r)
    return (data, meta["stats"]) if all(meta.get(k) == wanted[k] for k in keys) else None

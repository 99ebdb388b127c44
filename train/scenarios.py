"""Which fresh scenarios a training run plays: one `ScenarioSpec` per scenario (seed, size, density, agents,
map kind), drawn by a `ScenarioSet` from the `ScenarioRanges` of the scenario flags. The seeds must stay
clear of the evaluation suites' (`envs.suites.check_training_seeds`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from envs.suites import check_training_seeds

if TYPE_CHECKING:
    from envs.scenario import Scenario

MAP_KINDS = ("pogema", "labmaze")
LABMAZE_SIZE, LABMAZE_MAX_AGENTS = 15, 16  # the paper's mazes (envs.generators.labmaze_maps) and its most agents


@dataclass(frozen=True)
class ScenarioSpec:
    """One training scenario, by its parameters (what the datasets' metadata records)."""

    seed: int
    size: int
    density: float
    num_agents: int
    kind: str = "pogema"  # "pogema": random obstacles of `density`; "labmaze": a 15x15 maze of the paper's kind

    def scenario(self) -> Scenario:
        """The scenario this spec names (the labmaze maze and placement both seeded with `seed`)."""
        import envs

        if self.kind == "labmaze":
            from envs.generators.labmaze_maps import labmaze_scenario

            return labmaze_scenario(self.seed, num_agents=self.num_agents)
        return envs.pogema_scenario(size=self.size, density=self.density, num_agents=self.num_agents, seed=self.seed)

    def record(self) -> dict[str, Any]:
        """The spec as the datasets' metadata stores it."""
        return {
            "seed": self.seed,
            "size": self.size,
            "density": self.density,
            "num_agents": self.num_agents,
            "kind": self.kind,
        }


@dataclass(frozen=True)
class ScenarioRanges:
    """The random training scenarios' ranges (inclusive): map size, obstacle density, agent count (the flags'
    defaults; the agent count is also capped at size*size/8)."""

    min_size: int = 8
    max_size: int = 20
    min_density: float = 0.1
    max_density: float = 0.35
    min_agents: int = 2
    max_agents: int = 16


@dataclass(frozen=True)
class ScenarioSet:
    """`count` scenarios with seeds `seed_start` upward, their parameters drawn from a generator seeded with
    `rng_seed` within `ranges`; a `labmaze_fraction` of them 15x15 mazes."""

    count: int
    seed_start: int
    rng_seed: int | tuple[int, ...]
    ranges: ScenarioRanges
    labmaze_fraction: float = 0.0

    def specs(self) -> list[ScenarioSpec]:
        """The scenarios' specs, in seed order; SeedOverlapError if a seed lies in the suites' ranges."""
        rng = np.random.default_rng(self.rng_seed)
        r = self.ranges
        specs = []
        for i in range(self.count):
            size = int(rng.integers(r.min_size, r.max_size + 1))
            density = float(rng.uniform(r.min_density, r.max_density))
            agents = int(rng.integers(r.min_agents, r.max_agents + 1))
            seed = self.seed_start + i
            if self.labmaze_fraction > 0 and rng.uniform() < self.labmaze_fraction:  # no extra draw without mazes
                specs.append(ScenarioSpec(seed, LABMAZE_SIZE, 0.0, max(1, min(agents, LABMAZE_MAX_AGENTS)), "labmaze"))
                continue
            specs.append(ScenarioSpec(seed, size, round(density, 4), max(1, min(agents, size * size // 8))))
        check_training_seeds(s.seed for s in specs)
        return specs

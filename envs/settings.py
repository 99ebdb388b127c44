"""The rules an episode is played under, in one object that the env, the agents that plan for it,
evaluation and training share, and the discount the planners and value targets use.

The defaults are the paper's: random-priority collisions, agents leave the grid at their goal, 64 steps,
POGEMA's 11x11 view (radius 5), discount 0.9 per joint step.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from envs.rules import collision_code, on_target_code

GAMMA = 0.9  # the paper's discount per joint step: planners' returns and the networks' value targets


@dataclass(frozen=True)
class EnvSettings:
    """Collision rule, on-target mode, step limit and observation radius of an episode (validated)."""

    collision: str = "random_priority"
    on_target: str = "finish"
    max_episode_steps: int = 64
    obs_radius: int = 5

    def __post_init__(self) -> None:
        collision_code(self.collision)
        on_target_code(self.on_target)
        for name, low in (("max_episode_steps", 1), ("obs_radius", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")  # 1.7, "10", 2.5: refused
        object.__setattr__(self, "max_episode_steps", int(self.max_episode_steps))
        object.__setattr__(self, "obs_radius", int(self.obs_radius))

    def env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for `envs.MAPFEnv` (and `MAPFParallelEnv`)."""
        return asdict(self)


PAPER_SETTINGS = EnvSettings()  # the paper's rules (also every default of MAPFEnv)

"""The rules an episode is played under, in one object that the env, the agents that plan for it,
evaluation and training share, and the discount the planners and value targets use.

The defaults are the paper's: random-priority collisions, agents leave the grid at their goal, 64 steps,
POGEMA's 11x11 view (radius 5), discount 0.9 per joint step.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from envs.errors import SettingsError
from envs.rules import collision_code, on_target_code

GAMMA = 0.9  # the paper's discount per joint step: planners' returns and the networks' value targets


@dataclass(frozen=True)
class EnvSettings:
    """The rules of an episode, validated when made; `MAPFEnv(scenario, settings=...)` keeps the object whole.

    Fields (POGEMA's `GridConfig` name in brackets where it differs):

    - `collision` (`collision_system`): how contending agents are resolved. `"random_priority"` (the
      paper's): each step the active agents move one by one in a fresh random order, each only into a cell
      free at that moment. `"priority"` (POGEMA's default): the same in agent-index order. `"soft"`
      (classic MAPF): vertex and swap conflicts are forbidden, chains and rotations move.
    - `on_target`: what an agent does on its goal. `"finish"` (the paper's, POGEMA's default): it leaves
      the grid and blocks no one. `"nothing"` (classic MAPF): it stays and may leave again. `"restart"`
      (lifelong MAPF, POGEMA's `PogemaLifeLong`): it gets its next goal at once (`envs.lifelong`).
    - `max_episode_steps`: the episode is truncated after this many joint steps (K_max; >= 1).
    - `obs_radius`: the observation window is (2r+1) x (2r+1) around each agent (>= 0; POGEMA's default 5).
    """

    collision: str = "random_priority"
    on_target: str = "finish"
    max_episode_steps: int = 64
    obs_radius: int = 5

    def __post_init__(self) -> None:
        for name, check in (("collision", collision_code), ("on_target", on_target_code)):
            value = getattr(self, name)
            try:
                check(value)
            except (ValueError, TypeError) as error:
                raise SettingsError(str(error)) from None
        for name, low in (("max_episode_steps", 1), ("obs_radius", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= MAX_INT:
                raise SettingsError(f"{name} must be an integer in [{low}, 2**62], got {value!r}")  # 1.7, "10", 1e24
        object.__setattr__(self, "max_episode_steps", int(self.max_episode_steps))
        object.__setattr__(self, "obs_radius", int(self.obs_radius))

    @property
    def codes(self) -> tuple[int, int]:
        """The compiled core's integer codes of (collision, on_target)."""
        return collision_code(self.collision), on_target_code(self.on_target)

    def env_kwargs(self) -> dict[str, Any]:
        """The fields as keyword arguments (`envs.MAPFEnv(scenario, **settings.env_kwargs())`, the loose form)."""
        return asdict(self)


MAX_INT = 2**62  # a bound on integer rules that keeps every step counter of the kernels inside int64
# The longest episode a command line (eval's and the training scripts' --max-steps, a user map's default) asks for:
# far above every suite's (64 to 1408 here) and still an episode that ends.
MAX_EPISODE_STEPS = 100_000
PAPER_SETTINGS = EnvSettings()  # the paper's rules (also every default of MAPFEnv)


def resolve_settings(settings: EnvSettings | None = None, **loose: Any) -> EnvSettings:
    """The one `EnvSettings` of an env from `settings=` or the loose keywords (those given as None are unset).

    The loose keywords (`collision=`, `on_target=`, `max_episode_steps=`, `obs_radius=`) are the older form,
    kept as a thin shim: unset ones take the paper's defaults. Giving both forms is refused, since one of
    them would be silently ignored.
    """
    given = {name: value for name, value in loose.items() if value is not None}
    if settings is None:
        return replace(PAPER_SETTINGS, **given) if given else PAPER_SETTINGS
    if not isinstance(settings, EnvSettings):
        raise SettingsError(f"settings must be an envs.EnvSettings, got {type(settings).__name__}")
    if given:
        raise SettingsError(
            f"pass the rules either as settings= or as keywords, not both (got settings= and {sorted(given)})"
        )
    return settings

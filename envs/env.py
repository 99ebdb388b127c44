"""`MAPFEnv`: the Gymnasium env, a thin shell over the compiled core and the state arrays."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from envs.core import first_invalid_action
from envs.errors import ActionError
from envs.mapf_observation import MAPFObserver, check_observation_type, joint_space
from envs.metrics import episode_metrics
from envs.observation import local_observations
from envs.pogema_config import pogema_fields
from envs.random import new_rng
from envs.render import render_ansi, render_rgb
from envs.rules import NUM_ACTIONS
from envs.scenario import Scenario
from envs.settings import EnvSettings, resolve_settings
from envs.state import EnvState, World, advance, checked_state, initial_state, is_solved


class MAPFEnv(gymnasium.Env):
    """n agents on a grid, one joint action per step; reward = (1/n) * (number of agents reaching their goal).

    Observations (`observation_type`): "default", (n, 3, 2r+1, 2r+1) float32, POGEMA's default view per
    agent (obstacles, agents, target); "MAPF", POGEMA's MAPF observation in joint form plus `active` and
    `step` (`envs.mapf_observation`), which is all an agent needs to act (`agent.act(obs)`).
    `info` holds `positions` (n, 2), `active` (n,), `step`, and at episode end `metrics`.
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenario: Scenario,
        collision: str | None = None,
        on_target: str | None = None,
        max_episode_steps: int | None = None,
        obs_radius: int | None = None,
        render_mode: str | None = None,
        r_target: float = 1.0,
        observation_type: str = "default",
        *,
        settings: EnvSettings | None = None,
    ):
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be an envs.Scenario, got {type(scenario).__name__}")
        self.settings = resolve_settings(
            settings,
            collision=collision,
            on_target=on_target,
            max_episode_steps=max_episode_steps,
            obs_radius=obs_radius,
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.scenario = scenario
        self.render_mode = render_mode
        self.observation_type = check_observation_type(observation_type)
        self.r_target = float(r_target)
        self.world = World.for_settings(
            np.ascontiguousarray(scenario.grid.free), np.array(scenario.goals, dtype=np.int64), self.settings
        )
        n = scenario.num_agents
        size = 2 * self.obs_radius + 1
        self.num_agents = n
        self.action_space = spaces.MultiDiscrete(np.full(n, NUM_ACTIONS, dtype=np.int64))
        if self.observation_type == "MAPF":
            rows, cols = self.world.free.shape
            self.observation_space = joint_space(n, rows, cols, self.obs_radius, self.max_episode_steps)
            self._mapf = MAPFObserver(self.world.free, self.world.goals, scenario.starts, self.obs_radius)
        else:
            self.observation_space = spaces.Box(0.0, 1.0, shape=(n, 3, size, size), dtype=np.float32)
        self._ws = self.world.workspace()
        self._arrived = np.zeros(n, dtype=bool)
        self._obs = np.zeros((n, 3, size, size), dtype=np.float32)
        self._state: EnvState | None = None
        self._finished = False

    @classmethod
    def from_pogema(cls, *, render_mode: str | None = None, r_target: float = 1.0, **grid_config: Any) -> MAPFEnv:
        """The env of the episode POGEMA 1.4.0 builds for `GridConfig(**grid_config)`, with its field names.

        `size`, `density`, `num_agents`, `seed`, `map` (text or 0/1 rows; letters place agents), `agents_xy`,
        `targets_xy`, `collision_system`, `on_target`, `max_episode_steps`, `obs_radius`, `observation_type`,
        with POGEMA's defaults; `from_pogema(**grid_config.dict())` works too (`envs.pogema_config`).
        """
        scenario, settings, observation_type = pogema_fields(grid_config)
        return cls(
            scenario, settings=settings, observation_type=observation_type, render_mode=render_mode, r_target=r_target
        )

    # --- Gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = new_rng(int(self.np_random.integers(0, 2**63 - 1)))
        self._state = initial_state(self.world, self.scenario.starts, rng)
        self._finished = self._done(self._state)
        return self._observe(), self._info()

    def step(self, actions):
        state = self._require_state()
        if self._finished:
            raise RuntimeError("the episode has ended; call reset() before step()")
        acts = self._check_actions(actions)
        count, terminated = advance(self.world, state, acts, self._ws, self._arrived)
        truncated = not terminated and state.step >= self.max_episode_steps
        self._finished = terminated or truncated
        info = self._info()
        if self._finished:
            info["metrics"] = episode_metrics(state.arrival, state.step, self.max_episode_steps)
        return self._observe(), self.r_target * count / self.num_agents, terminated, truncated, info

    def render(self):
        state = self._require_state()
        if self.render_mode == "ansi":
            return render_ansi(self.world.free, self.world.goals, state.positions, state.active)
        if self.render_mode == "rgb_array":
            return render_rgb(self.world.free, self.world.goals, state.positions, state.active)
        return None

    # --- snapshots for planners -----------------------------------------------------------------
    def get_state(self) -> EnvState:
        """A copy of everything that changes (positions, active flags, arrivals, step, random generator)."""
        return self._require_state().copy()

    def set_state(self, state: EnvState) -> None:
        """Restore a snapshot taken by `get_state` (of this env or one with the same scenario); anything this
        env could not have reached is refused with an `envs.state.StateError` (a ValueError) saying what."""
        self._state = checked_state(self.world, state)
        self._finished = self._done(self._state)

    @property
    def state(self) -> EnvState:
        """The live state (read it, do not mutate it; use get_state() for a copy)."""
        return self._require_state()

    # The rules, read from `self.settings` (the one object that carries them; what an agent must be built for).
    @property
    def collision(self) -> str:
        return self.settings.collision

    @property
    def on_target(self) -> str:
        return self.settings.on_target

    @property
    def max_episode_steps(self) -> int:
        return self.settings.max_episode_steps

    @property
    def obs_radius(self) -> int:
        return self.settings.obs_radius

    # --- helpers ------------------------------------------------------------------------------
    def _require_state(self) -> EnvState:
        if self._state is None:
            raise RuntimeError("call reset() before using the env")
        return self._state

    def _done(self, state: EnvState) -> bool:
        return state.step >= self.max_episode_steps or is_solved(self.world, state)

    def _check_actions(self, actions) -> np.ndarray:
        acts = np.asarray(actions)
        if acts.shape != (self.num_agents,):
            raise ActionError(f"expected {self.num_agents} actions (one per agent), got shape {acts.shape}")
        if acts.dtype != np.int64:
            if acts.dtype.kind in "iub" or (acts.dtype.kind == "f" and np.all(acts == np.round(acts))):
                acts = acts.astype(np.int64)
            else:
                raise ActionError(f"actions must be integers in 0..{NUM_ACTIONS - 1}, got dtype {acts.dtype}")
        bad = first_invalid_action(acts)
        if bad >= 0:
            raise ActionError(f"agent {bad}: action {acts[bad]} is outside 0..{NUM_ACTIONS - 1}")
        return acts

    def local_views(self) -> np.ndarray:
        """(n, 3, 2r+1, 2r+1) float32: the "default" observation of the current state, whatever the type."""
        state = self._require_state()
        local_observations(self.world.free, self.world.goals, state.positions, state.active, self.obs_radius, self._obs)
        return self._obs.copy()

    def _observe(self) -> Any:
        if self.observation_type == "default":
            return self.local_views()
        state = self._require_state()
        return self._mapf.joint(state.positions, state.active, state.step)

    def _info(self) -> dict[str, Any]:
        state = self._require_state()
        return {"positions": state.positions.copy(), "active": state.active.copy(), "step": state.step}

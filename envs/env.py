"""`MAPFEnv`: the Gymnasium env, a thin shell over the compiled core and the state arrays."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from envs.core import first_invalid_action
from envs.errors import ActionError
from envs.generators.pogema import pogema_goal_order
from envs.lifelong import GENERATOR_WORDS, GoalPool, seed_generators, upcoming_goals
from envs.mapf_observation import MAPFObserver, check_observation_type, joint_space
from envs.metrics import episode_metrics, lifelong_metrics
from envs.observation import local_observations
from envs.pogema_config import pogema_fields
from envs.pomapf_observation import POMAPFObserver, pomapf_joint_space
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
    `step` (`envs.mapf_observation`), which is all an agent needs to act (`agent.act(obs)`); "POMAPF",
    POGEMA's POMAPF observation in joint form, each agent's own local view only (`envs.pomapf_observation`).
    `info` holds `positions` (n, 2), `active` (n,), `goals` (n, 2, each agent's current goal), `step`,
    `arrivals` (agents that reached their goal in this step; 0 at reset), and at episode end `metrics`.

    Lifelong MAPF (`on_target="restart"`, `envs.lifelong`): an agent on its goal after a move gets its next
    one at once; the episode always runs `max_episode_steps` steps and its metrics give POGEMA's
    `avg_throughput` (all arrivals / max_episode_steps).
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
        future_goals: int = 0,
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
        self.future_goals = _check_future_goals(future_goals, self.settings, observation_type)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.scenario = scenario
        self.render_mode = render_mode
        self.observation_type = check_observation_type(observation_type)
        self.r_target = float(r_target)
        free = np.ascontiguousarray(scenario.grid.free)
        pool = _goal_pool(scenario, self.settings) if self.settings.on_target == "restart" else None
        self.world = World.for_settings(free, np.array(scenario.goals, dtype=np.int64), self.settings, pool)
        n = scenario.num_agents
        size = 2 * self.obs_radius + 1
        self.num_agents = n
        self.action_space = spaces.MultiDiscrete(np.full(n, NUM_ACTIONS, dtype=np.int64))
        if self.observation_type == "MAPF":
            rows, cols = self.world.free.shape
            self.observation_space = joint_space(
                n, rows, cols, self.obs_radius, self.max_episode_steps, self.future_goals
            )
            self._mapf = MAPFObserver(self.world.free, self.world.goals, scenario.starts, self.obs_radius)
        elif self.observation_type == "POMAPF":
            rows, cols = self.world.free.shape
            self.observation_space = pomapf_joint_space(n, rows, cols, self.obs_radius)
            self._pomapf = POMAPFObserver(self.world.free, scenario.starts, self.obs_radius)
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
        self._state = initial_state(self.world, self.scenario.starts, rng, self._goal_generators())
        self._finished = self._done(self._state)
        return self._observe(), self._info(0)

    def step(self, actions):
        state = self._require_state()
        if self._finished:
            raise RuntimeError("the episode has ended; call reset() before step()")
        acts = self._check_actions(actions)
        count, terminated = advance(self.world, state, acts, self._ws, self._arrived)
        truncated = not terminated and state.step >= self.max_episode_steps
        self._finished = terminated or truncated
        info = self._info(count)
        if self._finished:
            if state.reached is not None:
                info["metrics"] = lifelong_metrics(state.reached, state.step, self.max_episode_steps)
            else:
                info["metrics"] = episode_metrics(state.arrival, state.step, self.max_episode_steps)
        return self._observe(), self.r_target * count / self.num_agents, terminated, truncated, info

    def render(self):
        state = self._require_state()
        goals = state.current_goals(self.world)
        if self.render_mode == "ansi":
            return render_ansi(self.world.free, goals, state.positions, state.active)
        if self.render_mode == "rgb_array":
            return render_rgb(self.world.free, goals, state.positions, state.active)
        return None

    # --- snapshots for planners -----------------------------------------------------------------
    def get_state(self) -> EnvState:
        """A copy of everything that changes (positions, active flags, arrivals, step, random generator; in
        lifelong MAPF also the current goals, the goal generators and the goals reached)."""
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

    def upcoming_goals(self, count: int) -> np.ndarray:
        """(n, count, 2) int64: each agent's next `count` goals after its current one (lifelong MAPF only).

        Knowing them is an advantage a planner must state: the benchmark gives RHCR and MATS-LP the future
        goals, Follower only the current one. The episode is not changed.
        """
        state = self._require_state()
        pool = self.world.goal_pool
        if pool is None or state.goals is None or state.generators is None:
            raise RuntimeError("upcoming_goals is lifelong MAPF's (on_target='restart')")
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or not 0 <= count <= 100_000:
            raise ValueError(f"count must be an integer in 0..100000, got {count!r}")
        return upcoming_goals(pool, state.goals, state.generators, int(count))

    def local_views(self) -> np.ndarray:
        """(n, 3, 2r+1, 2r+1) float32: the "default" observation of the current state, whatever the type."""
        state = self._require_state()
        goals = state.current_goals(self.world)
        local_observations(self.world.free, goals, state.positions, state.active, self.obs_radius, self._obs)
        return self._obs.copy()

    def _observe(self) -> Any:
        if self.observation_type == "default":
            return self.local_views()
        state = self._require_state()
        if self.observation_type == "POMAPF":
            return self._pomapf.joint(state.positions, state.active, state.current_goals(self.world))
        observation = self._mapf.joint(state.positions, state.active, state.step, state.goals)
        if self.future_goals:
            observation["future_goals"] = self.upcoming_goals(self.future_goals)
        return observation

    def _info(self, arrivals: int) -> dict[str, Any]:
        state = self._require_state()
        return {
            "positions": state.positions.copy(),
            "active": state.active.copy(),
            "goals": state.current_goals(self.world).copy(),
            "step": state.step,
            "arrivals": int(arrivals),
        }

    def _goal_generators(self) -> np.ndarray | None:
        """Lifelong MAPF's per-agent goal generators for a new episode (None otherwise).

        Seeded from the scenario's `goal_seed` (POGEMA's `GridConfig.seed`) when it has one, else from the
        reset's seed; a scenario with goal sequences needs none (each row holds a position in a list).
        """
        if self.world.goal_pool is None:
            return None
        n = self.num_agents
        if self.scenario.goal_sequences is not None:
            return np.zeros((n, GENERATOR_WORDS), dtype=np.uint64)
        seed = self.scenario.goal_seed
        if seed is None:
            seed = int(self.np_random.integers(0, 2**63 - 1))
        return seed_generators(seed, n)


def _check_future_goals(count: object, settings: EnvSettings, observation_type: str) -> int:
    """`count` as the number of future goals the MAPF observation carries, or a ValueError saying why not."""
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or not 0 <= count <= 1024:
        raise ValueError(f"future_goals must be an integer in 0..1024 (goals after the current one), got {count!r}")
    if count and (settings.on_target != "restart" or observation_type != "MAPF"):
        raise ValueError("future_goals needs lifelong MAPF (on_target='restart') and observation_type='MAPF'")
    return int(count)


def _goal_pool(scenario: Scenario, settings: EnvSettings) -> GoalPool:
    """Where a lifelong episode's next goals come from: the scenario's sequences, or the map's cells."""
    grid = scenario.grid
    if scenario.goal_sequences is not None:
        return GoalPool.for_sequences(scenario.goal_sequences, grid.cols)
    listed = grid.possible_goals
    if listed is not None and grid.possible_starts is not None and scenario.goal_seed is not None:
        listed = pogema_goal_order(grid.possible_starts, listed, scenario.goal_seed)  # the list POGEMA draws from
    return GoalPool.for_map(np.asarray(grid.free), listed, settings.obs_radius)

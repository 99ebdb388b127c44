"""`SingleAgentMAPFEnv`: a single-agent Gymnasium view of `MAPFEnv` for single-agent RL (train/ppo.py).

A training view, so it lives in `train` (it needs the policies' features; `envs` builds on nothing above it).
Importing this module registers the Gymnasium id "MAPFSingleAgent-v0"
(`gymnasium.make("train.single_agent:MAPFSingleAgent-v0")` imports it first).

One agent of a multi-agent scenario learns; every other agent is driven by a given policy (default
`policies.PIBTPolicy`). Each `reset` draws a fresh POGEMA training scenario (or one of a fixed list),
picks the learning agent at random, and from then on a step is one joint step of the wrapped
`MAPFEnv` with the learner's action in its slot. Everything random comes from the env's `np_random`,
so an episode is fixed by the reset seed (and by the others' policy, which is reset every episode).

Spaces, with w = 2r + 1 (r = `obs_radius`), the features `policies.PolicyValueNet` consumes
(`policies.features.agent_features`, the learning agent's row):

- observation `Dict`: "obs" Box(0, 1, (3*w*w,), float32), the (3, w, w) local view flattened in C order
  (flat because the checkers of Stable-Baselines3 treat every 3-D Box as an image and warn about it);
  "extra" Box(-1, 1, (NUM_EXTRA,), float32) (policies.features, 15 columns); "legal" MultiBinary(5), 1 where the move's target is on the
  grid and free (wait always).
- action `Discrete(5)`: 0 wait, 1 up, 2 down, 3 left, 4 right. An illegal move (into an obstacle or off
  the grid) is not an error: the env's core leaves the agent where it is, as a wait.

Reward: 1.0 in the step in which the learning agent reaches its goal, which ends its episode
(`terminated`; with on_target="finish" it leaves the grid), plus `shaping * (d_before - d_after)` per
step when `shaping` > 0 (d: the agent's BFS distance to its goal; potential-based, off by default).
`truncated` when the wrapped env reaches `max_episode_steps` first. The other agents finishing does
not end the episode. `info` holds "agent", "scenario" (its name), "scenario_seed" (None for a given
list), "step", and at the episode's end "is_success" (whether the agent arrived; SB3 logs its mean).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from envs.env import MAPFEnv
from envs.generators import pogema_scenario
from envs.grid_tables import UNREACHABLE, goal_distances
from envs.rules import NUM_ACTIONS
from envs.scenario import Scenario
from envs.settings import PAPER_SETTINGS, EnvSettings
from envs.suites import TRAINING_SEED_START, check_training_seeds
from policies import PIBTPolicy
from policies.features import NUM_EXTRA, agent_features


def _range(value: Any, name: str) -> tuple[Any, Any]:
    """(low, high) of a scalar (both the same) or a pair, refused unless low <= high."""
    low, high = (value, value) if np.isscalar(value) else tuple(value)
    if not low <= high:
        raise ValueError(f"{name} must be (low, high) with low <= high, got {value!r}")
    return low, high


class SingleAgentMAPFEnv(gymnasium.Env):
    """One learning agent in a multi-agent scenario; the others act by `others` (see the module doc)."""

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        scenarios: Sequence[Scenario] | None = None,
        *,
        others: Any = None,
        size: tuple[int, int] = (8, 20),
        density: tuple[float, float] = (0.1, 0.35),
        num_agents: tuple[int, int] = (2, 16),
        seed_start: int = TRAINING_SEED_START,
        seed_count: int = 1_000_000,
        obs_radius: int = PAPER_SETTINGS.obs_radius,
        collision: str = PAPER_SETTINGS.collision,
        max_episode_steps: int = PAPER_SETTINGS.max_episode_steps,
        shaping: float = 0.0,
        render_mode: str | None = None,
    ):
        """`scenarios`: a fixed list to draw from (uniformly); without it, scenario seeds are drawn from
        seed_start .. seed_start + seed_count - 1 (clear of the suites' seeds: envs.suites.check_training_seeds) and
        the size, density and agent count (capped at size*size/8) uniformly from the given ranges."""
        if scenarios is not None:
            scenarios = list(scenarios)
            if not scenarios or not all(isinstance(s, Scenario) for s in scenarios):
                raise TypeError("scenarios must be a non-empty sequence of envs.Scenario")
        if int(seed_count) < 1:
            raise ValueError(f"seed_count must be >= 1, got {seed_count}")
        if scenarios is None:
            check_training_seeds(range(int(seed_start), int(seed_start) + int(seed_count)))
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.scenarios = scenarios
        self.size = tuple(int(x) for x in _range(size, "size"))
        self.density = _range(density, "density")
        self.num_agents_range = tuple(int(x) for x in _range(num_agents, "num_agents"))
        if self.size[0] < 2 or self.num_agents_range[0] < 1 or not 0.0 <= self.density[0] <= self.density[1] < 1.0:
            raise ValueError(f"need size >= 2, num_agents >= 1, 0 <= density < 1; got {size}, {num_agents}, {density}")
        self.seed_start, self.seed_count = int(seed_start), int(seed_count)
        self.obs_radius = int(obs_radius)
        if self.obs_radius < 0:
            raise ValueError(f"obs_radius must be >= 0, got {obs_radius}")
        self.collision = collision
        self.max_episode_steps = int(max_episode_steps)
        self.shaping = float(shaping)
        self.render_mode = render_mode
        if others is None:
            others = PIBTPolicy(seed=0, settings=self.settings)
        if not (callable(getattr(others, "act", None)) and callable(getattr(others, "reset", None))):
            raise TypeError(f"others must be a policy with act(env) and reset(), got {type(others).__name__}")
        self.others = others
        w = 2 * self.obs_radius + 1
        self.observation_space = spaces.Dict(
            {
                "obs": spaces.Box(0.0, 1.0, shape=(3 * w * w,), dtype=np.float32),
                "extra": spaces.Box(-1.0, 1.0, shape=(NUM_EXTRA,), dtype=np.float32),
                "legal": spaces.MultiBinary(NUM_ACTIONS),
            }
        )
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self.env: MAPFEnv | None = None  # the wrapped multi-agent env of the current episode
        self.agent = 0  # index of the learning agent in it
        self._scenario_seed: int | None = None
        self._dist = np.zeros((0, 0, 0), dtype=np.int64)  # (n, rows, cols) goal distances of the current scenario
        self._done = True

    @property
    def settings(self) -> EnvSettings:
        """The rules of the joint env the agents play in (what `others` must be built for)."""
        return EnvSettings(self.collision, "finish", self.max_episode_steps, self.obs_radius)

    # --- Gymnasium API -----------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        for _ in range(100):  # redraw in the (rare) case where every agent starts on its goal
            scenario = self._draw_scenario()
            env = MAPFEnv(
                scenario,
                collision=self.collision,
                max_episode_steps=self.max_episode_steps,
                obs_radius=self.obs_radius,
                render_mode=self.render_mode,
            )
            env.reset(seed=int(self.np_random.integers(0, 2**31 - 1)))
            movable = np.flatnonzero(env.state.active)
            if movable.size:
                break
        else:
            raise ValueError("100 scenarios in a row had every agent starting on its goal: nobody to learn")
        self.env, self.agent = env, int(movable[self.np_random.integers(movable.size)])
        self._dist = goal_distances(env.world.free, env.world.goals)
        self.others.reset()
        self._done = False
        return self._observe(), self._info()

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        env = self._require_env()
        if self._done:
            raise RuntimeError("the episode has ended; call reset() before step()")
        if np.ndim(action) != 0 or int(action) != action or not 0 <= int(action) < NUM_ACTIONS:
            raise ValueError(f"action must be an integer in 0..{NUM_ACTIONS - 1}, got {action!r}")
        joint = np.asarray(self.others.act(env), dtype=np.int64).copy()
        joint[self.agent] = int(action)
        before = self._distance()
        _, _, _, env_truncated, _ = env.step(joint)
        arrived = not bool(env.state.active[self.agent])
        reward = 1.0 if arrived else 0.0
        after = 0 if arrived else self._distance()
        if self.shaping and max(before, after) < UNREACHABLE:
            reward += self.shaping * (before - after)
        truncated = not arrived and bool(env_truncated)
        self._done = arrived or truncated
        info = self._info()
        if arrived or truncated:
            info["is_success"] = arrived
        return self._observe(), float(reward), arrived, truncated, info

    def render(self) -> Any:
        """The wrapped env's text picture of the current state (render_mode="ansi"); None otherwise."""
        return self._require_env().render() if self.render_mode == "ansi" else None

    # --- helpers -----------------------------------------------------------------------------------
    def _draw_scenario(self) -> Scenario:
        rng = self.np_random
        if self.scenarios is not None:
            self._scenario_seed = None
            return self.scenarios[int(rng.integers(len(self.scenarios)))]
        size = int(rng.integers(self.size[0], self.size[1] + 1))
        density = round(float(rng.uniform(*self.density)), 4)
        agents = int(rng.integers(self.num_agents_range[0], self.num_agents_range[1] + 1))
        self._scenario_seed = self.seed_start + int(rng.integers(self.seed_count))
        return pogema_scenario(
            size=size, density=density, num_agents=max(1, min(agents, size * size // 8)), seed=self._scenario_seed
        )

    def _require_env(self) -> MAPFEnv:
        if self.env is None:
            raise RuntimeError("call reset() before using the env")
        return self.env

    def _distance(self) -> int:
        r, c = self._require_env().state.positions[self.agent]
        return int(self._dist[self.agent, r, c])

    def _observe(self) -> dict[str, np.ndarray]:
        env = self._require_env()
        obs, extra, legal = agent_features(env.world, env.state, self.obs_radius, self._dist)
        i = self.agent
        return {"obs": obs[i].reshape(-1), "extra": extra[i].copy(), "legal": legal[i].astype(np.int8)}

    def _info(self) -> dict[str, Any]:
        env = self._require_env()
        return {
            "agent": self.agent,
            "scenario": env.scenario.name,
            "scenario_seed": self._scenario_seed,
            "step": env.state.step,
        }


ENV_ID = "MAPFSingleAgent-v0"
if ENV_ID not in gymnasium.registry:  # gymnasium.make(ENV_ID, **kwargs) builds a SingleAgentMAPFEnv(**kwargs)
    gymnasium.register(id=ENV_ID, entry_point="train.single_agent:SingleAgentMAPFEnv")

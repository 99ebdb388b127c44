"""`MAPFParallelEnv`: the PettingZoo ParallelEnv view of `MAPFEnv` (agents `agent_0`, ...).

With `observation_type="MAPF"` each agent's observation is its slice of the joint MAPF form
(`envs.mapf_observation.agent_view`: POGEMA's per-agent dict plus the team's `active` and `step`),
so `agent.act_parallel(observations)` plays every agent in play. With `observation_type="POMAPF"` each gets
POGEMA's POMAPF view (`envs.pomapf_observation.pomapf_view`): its own local view only.

Every agent gets the team reward of the paper (shared by all agents); a finished agent is
terminated and leaves `agents`; at the step limit everyone left is truncated.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from envs.env import MAPFEnv
from envs.mapf_observation import agent_space, agent_view
from envs.pomapf_observation import pomapf_agent_space, pomapf_view
from envs.rules import NUM_ACTIONS
from envs.scenario import Scenario
from envs.settings import EnvSettings


class MAPFParallelEnv(ParallelEnv):
    """The same world as `MAPFEnv` with per-agent dictionaries; takes the same options."""

    metadata = {"render_modes": ["ansi", "rgb_array"], "name": "mapf_parallel_v0", "is_parallelizable": True}

    def __init__(self, scenario: Scenario, **env_kwargs: Any):
        self._env = MAPFEnv(scenario, **env_kwargs)
        self.render_mode = self._env.render_mode
        self.possible_agents = [f"agent_{i}" for i in range(scenario.num_agents)]
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        size = 2 * self._env.obs_radius + 1
        self._obs_space: spaces.Space = spaces.Box(0.0, 1.0, shape=(3, size, size), dtype=np.float32)
        rows, cols = self._env.world.free.shape
        if self._env.observation_type == "MAPF":
            self._obs_space = agent_space(
                scenario.num_agents, rows, cols, self._env.obs_radius, self._env.max_episode_steps
            )
        elif self._env.observation_type == "POMAPF":
            self._obs_space = pomapf_agent_space(rows, cols, self._env.obs_radius)
        self._act_space = spaces.Discrete(NUM_ACTIONS)

    @property
    def settings(self) -> EnvSettings:
        """The rules of the episode (the joint env's `settings`, kept whole)."""
        return self._env.settings

    @property
    def env(self) -> MAPFEnv:
        """The underlying joint env (for planners: `env.world`, `env.get_state()`)."""
        return self._env

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._act_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, info = self._env.reset(seed=seed, options=options)
        if seed is not None:
            for i, space in enumerate((self._act_space, self._obs_space)):
                space.seed(seed + i)
        self.agents = [name for name in self.possible_agents if info["active"][self._index[name]]]
        return (
            {a: self._view(obs, self._index[a]) for a in self.agents},
            {a: self._agent_info(info, self._index[a]) for a in self.agents},
        )

    def step(self, actions: dict[str, int]):
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ValueError(f"actions for agents not in play: {sorted(unknown)}; in play: {self.agents}")
        joint = np.zeros(len(self.possible_agents), dtype=np.int64)
        for name, a in actions.items():
            joint[self._index[name]] = int(a)
        obs, reward, terminated, truncated, info = self._env.step(joint)
        acting = self.agents
        done_agent = {a: not info["active"][self._index[a]] or terminated for a in acting}
        observations = {a: self._view(obs, self._index[a]) for a in acting}
        rewards = {a: float(reward) for a in acting}
        terminations = {a: bool(done_agent[a]) for a in acting}
        truncations = {a: bool(truncated and not done_agent[a]) for a in acting}
        infos = {a: self._agent_info(info, self._index[a]) for a in acting}
        self.agents = [a for a in acting if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def render(self):
        return self._env.render()

    def state(self) -> np.ndarray:
        """A global view: every agent's "default" local view, stacked (n, 3, 2r+1, 2r+1)."""
        return self._env.local_views()

    def close(self) -> None:
        self._env.close()

    def _view(self, obs: Any, i: int) -> Any:
        kind = self._env.observation_type
        return agent_view(obs, i) if kind == "MAPF" else pomapf_view(obs, i) if kind == "POMAPF" else obs[i]

    @staticmethod
    def _agent_info(info: dict, i: int) -> dict:
        out = {"position": info["positions"][i].copy(), "active": bool(info["active"][i]), "step": info["step"]}
        if "metrics" in info:
            out["metrics"] = info["metrics"]
        return out

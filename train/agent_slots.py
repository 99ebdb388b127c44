"""`AgentSlotsVecEnv`: a Stable-Baselines3 `VecEnv` whose slots are agents, for shared-policy PPO (train.ppo --shared).

Every agent of every episode is a sample of one policy (parameter sharing, as Follower and most POGEMA learners
train). `slots` VecEnv slots hold the agents of as many MAPF episodes as fit: an episode starts as soon as enough
slots are free for its agents, each of its agents takes one slot, and a slot is freed the step its agent reaches
its goal (and leaves the grid: `on_target="finish"`, the paper's rule) or its episode ends. One `step` takes
every slot's action, steps every running episode once and returns every slot's observation, reward and done,
so one policy forward pass serves all of them.

- An agent's reward is 1.0 in the step it reaches its goal, plus `shaping * (d_before - d_after)` per step with
  `shaping` > 0 (d: BFS distance to its goal); its slot is then done (`info["is_success"]` True,
  `info["episode"]` its return and length, so SB3's success and return statistics count agents).
- When an episode ends (every agent arrived, or the step limit), its remaining agents' slots are done and
  truncated (`TimeLimit.truncated`, `terminal_observation`: SB3 bootstraps their value).
- A freed slot is handed to an agent of the next episode (the VecEnv convention: a done slot's next
  observation starts a new episode); a slot nobody holds yet (the next episode needs more slots than are
  free) is *dead* for that step: a zero observation, only the wait action legal, reward 0, done (the "black
  death" padding of SuperSuit). Dead slots are few (at most the next episode's agent count minus one) and carry
  no advantage. `agent_steps` counts only the agents' steps: the experience actually gathered.
- Episodes are fresh training scenarios (seeds clear of the suites'), drawn in a fixed order from the seed, so
  a run is reproducible. Curriculum: `set_difficulty(f)` (0..1) scales the largest agent count and map side
  drawn for new episodes from the ranges' low ends to their high ends.

Observations are `train.single_agent.SingleAgentMAPFEnv`'s (the "obs", "extra", "legal" Dict of the features
`policies.PolicyValueNet` takes), so the same SB3 policy and the same export serve both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from envs.env import MAPFEnv
from envs.grid_tables import UNREACHABLE, goal_distances
from envs.rules import NUM_ACTIONS
from envs.settings import EnvSettings
from envs.suites import check_training_seeds
from policies.features import NUM_EXTRA, agent_features
from train.scenarios import LABMAZE_MAX_AGENTS, LABMAZE_SIZE, MAP_KINDS, ScenarioRanges, ScenarioSpec

FREE = -1  # a slot no agent holds


@dataclass
class _Episode:
    spec: ScenarioSpec
    env: MAPFEnv
    dist: np.ndarray  # (n, rows, cols) goal distances
    slot: np.ndarray  # (n,) int64, the slot each agent holds, FREE once it has none (arrived, or never active)


class AgentSlotsVecEnv(VecEnv):
    """`slots` VecEnv slots, one per agent of the running MAPF episodes (module docstring)."""

    def __init__(
        self,
        slots: int,
        ranges: ScenarioRanges,
        settings: EnvSettings,
        *,
        seed_start: int,
        seed_count: int,
        seed: int = 0,
        shaping: float = 0.0,
        labmaze_fraction: float = 0.0,
    ):
        if slots < ranges.max_agents:
            raise ValueError(f"episodes of up to {ranges.max_agents} agents need that many slots, got {slots}")
        if settings.on_target != "finish":
            raise ValueError(
                f"agent slots need on_target='finish' (agents leave at their goal), got {settings.on_target!r}"
            )
        check_training_seeds(range(seed_start, seed_start + seed_count))
        w = 2 * settings.obs_radius + 1
        observation_space = spaces.Dict(
            {
                "obs": spaces.Box(0.0, 1.0, shape=(3 * w * w,), dtype=np.float32),
                "extra": spaces.Box(-1.0, 1.0, shape=(NUM_EXTRA,), dtype=np.float32),
                "legal": spaces.MultiBinary(NUM_ACTIONS),
            }
        )
        self.render_mode = None  # read by SB3's VecEnv constructor (through get_attr)
        super().__init__(int(slots), observation_space, spaces.Discrete(NUM_ACTIONS))
        self.ranges, self.settings = ranges, settings
        self.seed_start, self.seed_count = int(seed_start), int(seed_count)
        self.shaping = float(shaping)
        self.labmaze_fraction = float(labmaze_fraction)
        self.difficulty = 1.0
        self._seed = int(seed)
        n = self.num_envs
        self._obs: dict[str, np.ndarray] = {
            "obs": np.zeros((n, 3 * w * w), dtype=np.float32),
            "extra": np.zeros((n, NUM_EXTRA), dtype=np.float32),
            "legal": np.zeros((n, NUM_ACTIONS), dtype=np.int8),
        }
        self._actions = np.zeros(n, dtype=np.int64)
        self.agent_steps = 0  # the agents' steps so far (dead slots not counted)
        self._clear(np.random.default_rng(self._seed))

    def _clear(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._running: list[_Episode] = []
        self._waiting: _Episode | None = None
        self.owner = np.full(self.num_envs, FREE, dtype=np.int64)  # the agent index each slot holds
        self._return = np.zeros(self.num_envs)
        self._length = np.zeros(self.num_envs, dtype=np.int64)

    # --- what a new episode plays --------------------------------------------------------------------
    def set_difficulty(self, fraction: float) -> None:
        """The curriculum: new episodes draw up to lo + fraction * (hi - lo) agents and map side."""
        self.difficulty = float(min(max(fraction, 0.0), 1.0))

    def _spec(self) -> ScenarioSpec:
        r, f, rng = self.ranges, self.difficulty, self._rng
        top_size = r.min_size + round(f * (r.max_size - r.min_size))
        top_agents = r.min_agents + round(f * (r.max_agents - r.min_agents))
        size = int(rng.integers(r.min_size, top_size + 1))
        density = round(float(rng.uniform(r.min_density, r.max_density)), 4)
        agents = int(rng.integers(r.min_agents, top_agents + 1))
        seed = self.seed_start + int(rng.integers(self.seed_count))
        if self.labmaze_fraction > 0 and rng.uniform() < self.labmaze_fraction:
            return ScenarioSpec(seed, LABMAZE_SIZE, 0.0, max(1, min(agents, LABMAZE_MAX_AGENTS)), "labmaze")
        return ScenarioSpec(seed, size, density, max(1, min(agents, size * size // 8)))

    def _next_episode(self) -> _Episode:
        """A fresh episode with at least one agent off its goal (not yet given slots)."""
        for _ in range(100):
            spec = self._spec()
            episode = self._episode(spec)
            episode.env.reset(seed=int(self._rng.integers(0, 2**31 - 1)))
            if episode.env.state.active.any():
                return episode
        raise ValueError("100 scenarios in a row had every agent starting on its goal")

    def _episode(self, spec: ScenarioSpec) -> _Episode:
        s = self.settings
        env = MAPFEnv(
            spec.scenario(),
            collision=s.collision,
            on_target="finish",
            max_episode_steps=s.max_episode_steps,
            obs_radius=s.obs_radius,
        )
        slot = np.full(env.world.num_agents, FREE, dtype=np.int64)
        return _Episode(spec, env, goal_distances(env.world.free, env.world.goals), slot)

    def _fill(self) -> None:
        """Start episodes while the free slots hold all their agents; write the new agents' observations."""
        while True:
            if self._waiting is None:
                self._waiting = self._next_episode()
            episode = self._waiting
            agents = np.flatnonzero(episode.env.state.active)
            free = np.flatnonzero(self.owner == FREE)
            if len(agents) > len(free):
                return
            episode.slot[agents] = free[: len(agents)]
            self.owner[free[: len(agents)]] = agents
            self._return[free[: len(agents)]], self._length[free[: len(agents)]] = 0.0, 0
            self._running.append(episode)
            self._waiting = None
            self._observe(episode)

    def _observe(self, episode: _Episode) -> None:
        env = episode.env
        obs, extra, legal = agent_features(env.world, env.state, self.settings.obs_radius, episode.dist)
        agents = np.flatnonzero(episode.slot != FREE)
        slots = episode.slot[agents]
        self._obs["obs"][slots] = obs[agents].reshape(len(agents), self._obs["obs"].shape[1])
        self._obs["extra"][slots] = extra[agents]
        self._obs["legal"][slots] = legal[agents]

    def _slot_obs(self, j: int) -> dict[str, np.ndarray]:
        return {key: value[j].copy() for key, value in self._obs.items()}

    # --- the VecEnv API ------------------------------------------------------------------------------
    def reset(self) -> dict[str, np.ndarray]:
        seeds = [s for s in self._seeds if s is not None]
        self._clear(np.random.default_rng(seeds[0] if seeds else self._seed))
        self._reset_seeds()
        self._fill()
        self._blank_dead()
        return {key: value.copy() for key, value in self._obs.items()}

    def step_async(self, actions: np.ndarray) -> None:
        self._actions[:] = np.asarray(actions, dtype=np.int64).reshape(-1)

    def step_wait(self) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, list[dict[str, Any]]]:
        n = self.num_envs
        rewards = np.zeros(n, dtype=np.float32)
        dones = self.owner == FREE  # dead slots are done at every step
        infos: list[dict[str, Any]] = [{} for _ in range(n)]
        still: list[_Episode] = []
        for episode in self._running:
            env = episode.env
            live = episode.slot != FREE
            slots = episode.slot[live]
            self.agent_steps += len(slots)
            before = self._distances(episode)
            joint = np.zeros(env.world.num_agents, dtype=np.int64)
            joint[live] = self._actions[slots]
            _, _, terminated, truncated, _ = env.step(joint)
            arrived = live & ~env.state.active
            reward = arrived.astype(np.float32)
            if self.shaping:
                after = np.where(arrived, 0, self._distances(episode))
                known = np.maximum(before, after) < UNREACHABLE
                reward += np.where(known, self.shaping * (before - after), 0.0).astype(np.float32)
            rewards[slots] = reward[live]
            self._return[slots] += reward[live]
            self._length[slots] += 1
            for j in episode.slot[arrived].tolist():
                self._finish(j, infos, success=True)
            dones[episode.slot[arrived]] = True
            self.owner[episode.slot[arrived]] = FREE
            episode.slot[arrived] = FREE
            self._observe(episode)
            if terminated or truncated:
                for j in episode.slot[episode.slot != FREE].tolist():
                    infos[j]["terminal_observation"] = self._slot_obs(j)
                    infos[j]["TimeLimit.truncated"] = bool(truncated)
                    self._finish(j, infos, success=False)
                    dones[j] = True
                    self.owner[j] = FREE
            else:
                still.append(episode)
        self._running = still
        self._fill()
        self._blank_dead()
        return {key: value.copy() for key, value in self._obs.items()}, rewards, dones, infos

    def _blank_dead(self) -> None:
        dead = self.owner == FREE
        for value in self._obs.values():
            value[dead] = 0
        self._obs["legal"][dead, 0] = 1  # a dead slot may only wait

    def _finish(self, j: int, infos: list[dict[str, Any]], success: bool) -> None:
        infos[j]["is_success"] = success
        infos[j]["episode"] = {"r": float(self._return[j]), "l": int(self._length[j])}
        infos[j].setdefault("terminal_observation", self._slot_obs(j))

    def _distances(self, episode: _Episode) -> np.ndarray:
        p = episode.env.state.positions
        return episode.dist[np.arange(len(p)), p[:, 0], p[:, 1]]

    # --- saving and restoring (an exact resume of train.ppo --shared) --------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs to go on exactly as this one would, as plain JSON-able values."""

        def episode(e: _Episode) -> dict[str, Any]:
            state = e.env.get_state()
            return {
                "spec": e.spec.record(),
                "positions": state.positions.tolist(),
                "active": state.active.tolist(),
                "arrival": state.arrival.tolist(),
                "step": int(state.step),
                "rng": int(state.rng[0]),
                "slot": e.slot.tolist(),
            }

        return {
            "generator": self._rng.bit_generator.state,
            "difficulty": self.difficulty,
            "running": [episode(e) for e in self._running],
            "waiting": None if self._waiting is None else episode(self._waiting),
            "owner": self.owner.tolist(),
            "return": self._return.tolist(),
            "length": self._length.tolist(),
            "agent_steps": self.agent_steps,
        }

    def load_state_dict(self, saved: dict[str, Any]) -> dict[str, np.ndarray]:
        """Restore `state_dict()`'s values (a ValueError if they do not fit this env); the observations now."""
        from envs.state import EnvState

        try:
            owner = np.asarray(saved["owner"], dtype=np.int64)
            if owner.shape != (self.num_envs,):
                raise ValueError(f"the saved env has {owner.shape[0]} slots, this one {self.num_envs}")
            rng = np.random.default_rng()
            rng.bit_generator.state = saved["generator"]

            def episode(d: dict[str, Any]) -> _Episode:
                e = self._episode(self._saved_spec(d["spec"]))
                e.env.reset(seed=0)
                state = EnvState(
                    np.asarray(d["positions"], dtype=np.int64),
                    np.asarray(d["active"], dtype=bool),
                    np.asarray(d["arrival"], dtype=np.int64),
                    int(d["step"]),
                    np.array([d["rng"]], dtype=np.uint64),
                )
                e.env.set_state(state)
                e.slot[:] = np.asarray(d["slot"], dtype=np.int64)
                return e

            if len(saved["running"]) > self.num_envs:
                raise ValueError(f"the saved env runs {len(saved['running'])} episodes, more than its slots")
            running = [episode(d) for d in saved["running"]]
            waiting = None if saved["waiting"] is None else episode(saved["waiting"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a saved agent-slots env ({type(exc).__name__}: {exc})") from None
        self._clear(rng)
        self.difficulty = float(saved["difficulty"])
        self._running, self._waiting, self.owner = running, waiting, owner
        self._return = np.asarray(saved["return"], dtype=np.float64)
        self._length = np.asarray(saved["length"], dtype=np.int64)
        self.agent_steps = int(saved["agent_steps"])
        for e in self._running:
            self._observe(e)
        self._blank_dead()
        return {key: value.copy() for key, value in self._obs.items()}

    def _saved_spec(self, record: Any) -> ScenarioSpec:
        """A saved episode's spec, refused (ValueError) unless it is one this env could have drawn: a map of
        the ranges' sizes (or the maze) and agents that fit the slots, so that a tampered file cannot ask
        for a huge map before anything is built."""
        spec = ScenarioSpec(**record)
        r = self.ranges
        sizes = (LABMAZE_SIZE,) if spec.kind == "labmaze" else range(r.min_size, r.max_size + 1)
        if (
            spec.kind not in MAP_KINDS
            or not isinstance(spec.size, int)
            or spec.size not in sizes
            or not isinstance(spec.num_agents, int)
            or not 1 <= spec.num_agents <= min(r.max_agents, self.num_envs)
        ):
            raise ValueError(f"the saved episode {str(record)[:200]} is not one of this env's scenario ranges ({r})")
        return spec

    @property
    def live_fraction(self) -> float:
        """The share of slots an agent holds now."""
        return float((self.owner != FREE).mean())

    def close(self) -> None:
        self._running, self._waiting = [], None

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs)] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices: Any) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)

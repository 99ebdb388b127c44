"""`EpisodeEndMetrics`: the episode's metrics also when a wrapper, not the env, ends it.

`gymnasium.make("MAPF-v0", ..., max_episode_steps=k)` puts a `TimeLimit` of k steps around the env,
while the env keeps its own step limit (its `max_episode_steps` keyword, 64 by default). When the
`TimeLimit` truncates first, the env has not ended the episode, so its `info` would lack `metrics`.
"MAPF-v0" is registered with this wrapper outside the `TimeLimit`: an episode truncated there gets the
metrics of the state it stopped in, counted as if the step limit were the steps played. So the two limits
agree: the smaller one ends the episode, and `info["metrics"]` is there either way.
"""

from __future__ import annotations

from typing import Any

import gymnasium
from gymnasium.utils import RecordConstructorArgs

from envs.metrics import episode_metrics


class EpisodeEndMetrics(gymnasium.Wrapper, RecordConstructorArgs):
    """Adds `info["metrics"]` (envs.metrics) when an outer wrapper truncates a `MAPFEnv` episode."""

    def __init__(self, env: gymnasium.Env):
        RecordConstructorArgs.__init__(self)
        gymnasium.Wrapper.__init__(self, env)

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if (terminated or truncated) and "metrics" not in info:
            state = self.env.unwrapped.state  # type: ignore[attr-defined]  # a MAPFEnv: what MAPF-v0 makes
            info = {**info, "metrics": episode_metrics(state.arrival, state.step, state.step)}
        return obs, reward, terminated, truncated, info

"""`RandomPolicy`: every active agent picks a uniformly random action (the rollout policy of plain MCTS)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from envs.random import new_rng, py_random_below, random_below
from envs.rules import MOVES, NUM_ACTIONS
from envs.settings import EnvSettings
from policies.base import Continuity, EpisodeTracker, check_seed
from policies.interface import AgentInput, AgentInterface


@njit(cache=True)
def random_actions(free, positions, active, avoid_obstacles, rng, out):
    """Fill `out` (n,) int64: a uniform action per active agent, 0 for inactive ones.

    With `avoid_obstacles` the draw is uniform over the actions whose target is on the grid and free
    (wait is always among them); otherwise over all five. One draw per active agent, in index order.
    """
    rows, cols = free.shape
    allowed = np.empty(NUM_ACTIONS, dtype=np.int64)
    for i in range(positions.shape[0]):
        out[i] = 0
        if not active[i]:
            continue
        if not avoid_obstacles:
            out[i] = random_below(rng, NUM_ACTIONS)
            continue
        k = 0
        for a in range(NUM_ACTIONS):
            r, c = positions[i, 0] + MOVES[a, 0], positions[i, 1] + MOVES[a, 1]
            if 0 <= r < rows and 0 <= c < cols and free[r, c]:
                allowed[k] = a
                k += 1
        out[i] = allowed[random_below(rng, k)]


def reference_random_actions(
    free: np.ndarray, positions: np.ndarray, active: np.ndarray, avoid_obstacles: bool, rng: list[int]
) -> np.ndarray:
    """Plain-Python twin of `random_actions` (`rng` is a one-element list, see `envs.random`)."""
    rows, cols = free.shape
    out = np.zeros(len(positions), dtype=np.int64)
    for i, (r, c) in enumerate(positions.tolist()):
        if not active[i]:
            continue
        allowed = [
            a
            for a in range(NUM_ACTIONS)
            if not avoid_obstacles
            or (0 <= r + MOVES[a][0] < rows and 0 <= c + MOVES[a][1] < cols and free[r + MOVES[a][0], c + MOVES[a][1]])
        ]
        out[i] = allowed[py_random_below(rng, len(allowed))]
    return out


class RandomPolicy(AgentInterface):
    """Uniformly random actions for the active agents; with `avoid_obstacles` (default) never into a wall."""

    def __init__(self, seed: int = 0, avoid_obstacles: bool = True, settings: EnvSettings | None = None):
        self.seed = check_seed(seed)
        self._input = AgentInput(settings, lifelong=True)
        self.avoid_obstacles = bool(avoid_obstacles)
        self._tracker = EpisodeTracker()
        self.reset()

    def reset(self) -> None:
        self._rng = new_rng(self.seed)
        self._tracker.clear()
        self._input.reset()

    def act(self, source: Any) -> np.ndarray:
        world, state = self._input.read(source)
        if self._tracker.observe(world, state.step) == Continuity.NEW_EPISODE:
            self._rng = new_rng(self.seed)
        out = np.zeros(world.num_agents, dtype=np.int64)
        random_actions(world.free, state.positions, state.active, self.avoid_obstacles, self._rng, out)
        return out

"""What a planner needs to simulate: the static `World` of an env and its mutable `EnvState`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from envs.core import Workspace, make_workspace, step_agents
from envs.rules import FINISH, NOT_ARRIVED


@dataclass(frozen=True, eq=False)
class World:
    """The parts of an env that never change within an episode, as arrays and kernel codes."""

    free: np.ndarray  # (rows, cols) bool
    goals: np.ndarray  # (n, 2) int64
    collision: int  # envs.rules.RANDOM_PRIORITY / PRIORITY / SOFT
    on_target: int  # envs.rules.FINISH / NOTHING
    max_episode_steps: int

    @property
    def num_agents(self) -> int:
        return len(self.goals)

    def workspace(self) -> Workspace:
        """Scratch arrays sized for this world (one per simulating thread)."""
        return make_workspace(self.free.shape[0], self.free.shape[1], self.num_agents)


@dataclass(eq=False)
class EnvState:
    """Everything that changes during an episode. `copy()` is the cheap snapshot planners branch from."""

    positions: np.ndarray  # (n, 2) int64
    active: np.ndarray  # (n,) bool, still on the grid
    arrival: np.ndarray  # (n,) int64, step (from 1) since which the agent is on its goal, or NOT_ARRIVED
    step: int  # joint steps taken so far
    rng: np.ndarray  # (1,) uint64, the collision rule's random generator

    def copy(self) -> EnvState:
        return EnvState(self.positions.copy(), self.active.copy(), self.arrival.copy(), self.step, self.rng.copy())


def initial_state(world: World, starts: np.ndarray, rng: np.ndarray) -> EnvState:
    """The state at step 0: agents on their starts; one already on its goal has arrived at step 0."""
    positions = np.array(starts, dtype=np.int64)
    on_goal = np.all(positions == world.goals, axis=1)
    arrival = np.where(on_goal, 0, NOT_ARRIVED).astype(np.int64)
    active = ~on_goal if world.on_target == FINISH else np.ones(len(positions), dtype=bool)
    return EnvState(positions, active, arrival, 0, rng.copy())


@njit(cache=True)
def _advance_arrays(free, goals, positions, active, arrival, step, actions, collision, on_target, rng, ws, arrived):
    """The core step plus arrival bookkeeping in one compiled call; returns (arrivals, solved)."""
    count = step_agents(free, goals, positions, active, actions, collision, on_target, rng, ws, arrived)
    solved = True
    for i in range(positions.shape[0]):
        if on_target == FINISH:
            if arrived[i]:
                arrival[i] = step
        elif positions[i, 0] == goals[i, 0] and positions[i, 1] == goals[i, 1]:
            if arrival[i] == NOT_ARRIVED:
                arrival[i] = step
        else:
            arrival[i] = NOT_ARRIVED
        if arrival[i] == NOT_ARRIVED:
            solved = False
    return count, solved


def advance(world: World, state: EnvState, actions: np.ndarray, ws: Workspace, arrived: np.ndarray) -> tuple[int, bool]:
    """Apply one joint step to `state` in place; returns (agents that arrived, whether all are on goal)."""
    state.step += 1
    return _advance_arrays(
        world.free,
        world.goals,
        state.positions,
        state.active,
        state.arrival,
        state.step,
        actions,
        world.collision,
        world.on_target,
        state.rng,
        ws,
        arrived,
    )


def is_solved(world: World, state: EnvState) -> bool:
    """Every agent on its goal (with `finish`: every agent has left the grid)."""
    return bool(np.all(state.arrival != NOT_ARRIVED))

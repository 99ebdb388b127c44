"""What a planner needs to simulate: the static `World` of an env and its mutable `EnvState`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from envs.core import Workspace, make_workspace, step_agents
from envs.errors import EnvsError
from envs.rules import FINISH, NOT_ARRIVED
from envs.settings import EnvSettings


class StateError(EnvsError, ValueError):
    """A state that this env could not have reached: wrong shapes or dtypes, cells off the map, broken flags."""


@dataclass(frozen=True, eq=False)
class World:
    """The parts of an env that never change within an episode, as arrays and kernel codes."""

    free: np.ndarray  # (rows, cols) bool
    goals: np.ndarray  # (n, 2) int64
    collision: int  # envs.rules.RANDOM_PRIORITY / PRIORITY / SOFT
    on_target: int  # envs.rules.FINISH / NOTHING
    max_episode_steps: int

    @classmethod
    def for_settings(cls, free: np.ndarray, goals: np.ndarray, settings: EnvSettings) -> World:
        """The world of `free` and `goals` under `settings`, its kernel codes derived from them (here only)."""
        collision, on_target = settings.codes
        return cls(free, goals, collision, on_target, settings.max_episode_steps)

    def plays(self, settings: EnvSettings) -> bool:
        """Whether this world's rules are `settings`' (the observation radius is not the world's)."""
        return (
            self.collision,
            self.on_target,
        ) == settings.codes and self.max_episode_steps == settings.max_episode_steps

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


def first_off_map(free: np.ndarray, cells: np.ndarray) -> int:
    """The index of the first of `cells` (m, 2) integers that is off the map `free` or blocked, or -1."""
    rows, cols = free.shape
    ok = (cells[:, 0] >= 0) & (cells[:, 0] < rows) & (cells[:, 1] >= 0) & (cells[:, 1] < cols)
    ok[ok] = free[cells[ok, 0], cells[ok, 1]]
    return -1 if ok.all() else int(np.flatnonzero(~ok)[0])


@njit(cache=True)
def first_shared_cell(positions, active, rows, cols):
    """(j, i), j < i, the first two active agents on one cell of a rows x cols map (cells on it), or (-1, -1)."""
    seen = np.full(rows * cols, -1, dtype=np.int64)
    for i in range(positions.shape[0]):
        if active[i]:
            cell = positions[i, 0] * cols + positions[i, 1]
            if seen[cell] >= 0:
                return seen[cell], i
            seen[cell] = i
    return -1, -1


def check_cells(world: World, positions: np.ndarray | None = None) -> None:
    """A `StateError` unless `world`'s map is a 2-D bool array, its goals and `positions` (n, 2; None: the
    goals only) integer cells on its free cells: what every compiled kernel indexes with, checked where a
    state comes from outside an env."""
    free = world.free
    if not isinstance(free, np.ndarray) or free.ndim != 2 or free.dtype != np.bool_ or free.size == 0:
        raise StateError(f"world.free must be a 2-D bool array, got {getattr(free, 'dtype', type(free).__name__)}")
    rows, cols = free.shape
    checked = [("goal", world.goals)] + ([] if positions is None else [("position", positions)])
    for name, cells in checked:
        cells = np.asarray(cells)
        if cells.shape != (world.num_agents, 2) or cells.dtype.kind not in "iu":
            raise StateError(
                f"the {name}s must be ({world.num_agents}, 2) integer cells, got {cells.dtype} {cells.shape}"
            )
        i = first_off_map(free, cells)
        if i >= 0:
            raise StateError(
                f"agent {i}'s {name} {tuple(cells[i].tolist())} is not a free cell of this {rows}x{cols} map"
            )


def checked_state(world: World, state: object) -> EnvState:
    """A copy of `state` in the kernels' dtypes, or a `StateError` naming the first thing `world` could not hold.

    Everything a compiled step reads is checked: array types, shapes and dtypes, the step, the generator,
    every agent on a free cell of this map, no two active agents on one cell, and the active and arrival
    flags as this world's on-target rule leaves them.
    """
    if not isinstance(state, EnvState):
        raise StateError(f"set_state needs an EnvState (from get_state()), got {type(state).__name__}")
    n, (rows, cols) = world.num_agents, world.free.shape
    positions = _array(state.positions, "positions", (n, 2), "iu")
    active = _array(state.active, "active", (n,), "b")
    arrival = _array(state.arrival, "arrival", (n,), "iu")
    rng = _array(state.rng, "rng", (1,), "u")
    if rng.dtype != np.uint64:
        raise StateError(f"state.rng must be a (1,) uint64 array, got dtype {rng.dtype}")
    step = state.step
    if isinstance(step, (bool, np.bool_)) or not isinstance(step, (int, np.integer)):
        raise StateError(f"state.step must be an integer, got {step!r}")
    if not 0 <= int(step) <= world.max_episode_steps:
        raise StateError(f"state.step must be in 0..{world.max_episode_steps} (this env's limit), got {step}")
    inside = (positions[:, 0] >= 0) & (positions[:, 0] < rows) & (positions[:, 1] >= 0) & (positions[:, 1] < cols)
    if not inside.all():
        i = int(np.flatnonzero(~inside)[0])
        raise StateError(f"agent {i} is at {tuple(positions[i].tolist())}, off this {rows}x{cols} map")
    blocked = ~world.free[positions[:, 0], positions[:, 1]]
    if blocked.any():
        i = int(np.flatnonzero(blocked)[0])
        raise StateError(f"agent {i} is at {tuple(positions[i].tolist())}, a blocked cell of this map")
    j, i = first_shared_cell(positions.astype(np.int64), active.astype(np.bool_), rows, cols)
    if i >= 0:
        raise StateError(f"two active agents share a cell: agents {j} and {i} on {tuple(positions[i].tolist())}")
    if ((arrival < NOT_ARRIVED) | (arrival > int(step))).any():
        raise StateError(f"state.arrival must hold steps in 0..{step} or {NOT_ARRIVED} (not arrived)")
    arrived = arrival != NOT_ARRIVED
    if (arrived & ~np.all(positions == world.goals, axis=1)).any():
        raise StateError("an agent marked as arrived is not on its goal")
    if world.on_target == FINISH and not np.array_equal(active, ~arrived):
        raise StateError("with on_target='finish' exactly the agents that have not arrived are active")
    if world.on_target != FINISH and not active.all():
        raise StateError("with on_target='nothing' every agent stays active")
    return EnvState(
        positions.astype(np.int64), active.astype(np.bool_), arrival.astype(np.int64), int(step), rng.copy()
    )


def _array(value: object, name: str, shape: tuple[int, ...], kinds: str) -> np.ndarray:
    """`value` if it is an ndarray of `shape` whose dtype kind is one of `kinds`, else a `StateError`."""
    if not isinstance(value, np.ndarray) or value.shape != shape or value.dtype.kind not in kinds:
        got = f"{value.dtype} array of shape {value.shape}" if isinstance(value, np.ndarray) else type(value).__name__
        raise StateError(f"state.{name} must be a {shape} array of kind {kinds!r} for this env, got {got}")
    return value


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

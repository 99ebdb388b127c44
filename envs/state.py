"""What a planner needs to simulate: the static `World` of an env and its mutable `EnvState`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from envs.core import Workspace, make_workspace, step_agents
from envs.errors import EnvsError
from envs.lifelong import DRAW_SEQUENCE, GENERATOR_WORDS, GoalPool, draw_next_goals
from envs.rules import FINISH, NOT_ARRIVED, RESTART
from envs.settings import EnvSettings


class StateError(EnvsError, ValueError):
    """A state that this env could not have reached: wrong shapes or dtypes, cells off the map, broken flags."""


@dataclass(frozen=True, eq=False)
class World:
    """The parts of an env that never change within an episode, as arrays and kernel codes.

    In lifelong MAPF (`on_target` RESTART) `goals` are the first goals; the current ones are the state's, and
    `goal_pool` says where the next ones come from (None in a planner's view of the world, which does not know).
    """

    free: np.ndarray  # (rows, cols) bool
    goals: np.ndarray  # (n, 2) int64
    collision: int  # envs.rules.RANDOM_PRIORITY / PRIORITY / SOFT
    on_target: int  # envs.rules.FINISH / NOTHING / RESTART
    max_episode_steps: int
    goal_pool: GoalPool | None = None

    @classmethod
    def for_settings(
        cls, free: np.ndarray, goals: np.ndarray, settings: EnvSettings, goal_pool: GoalPool | None = None
    ) -> World:
        """The world of `free` and `goals` under `settings`, its kernel codes derived from them (here only)."""
        collision, on_target = settings.codes
        return cls(free, goals, collision, on_target, settings.max_episode_steps, goal_pool)

    @property
    def lifelong(self) -> bool:
        """Whether agents get a new goal on arrival (`on_target="restart"`)."""
        return self.on_target == RESTART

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
    """Everything that changes during an episode. `copy()` is the cheap snapshot planners branch from.

    The last three fields are lifelong MAPF's (None otherwise): the current goals, each agent's goal
    generator (`envs.lifelong`) and how many goals each has reached. There `arrival` stays NOT_ARRIVED.
    """

    positions: np.ndarray  # (n, 2) int64
    active: np.ndarray  # (n,) bool, still on the grid
    arrival: np.ndarray  # (n,) int64, step (from 1) since which the agent is on its goal, or NOT_ARRIVED
    step: int  # joint steps taken so far
    rng: np.ndarray  # (1,) uint64, the collision rule's random generator
    goals: np.ndarray | None = None  # (n, 2) int64, lifelong: each agent's current goal
    generators: np.ndarray | None = None  # (n, 6) uint64, lifelong: each agent's next-goal generator
    reached: np.ndarray | None = None  # (n,) int64, lifelong: goals reached so far

    def copy(self) -> EnvState:
        return EnvState(
            self.positions.copy(),
            self.active.copy(),
            self.arrival.copy(),
            self.step,
            self.rng.copy(),
            None if self.goals is None else self.goals.copy(),
            None if self.generators is None else self.generators.copy(),
            None if self.reached is None else self.reached.copy(),
        )

    def current_goals(self, world: World) -> np.ndarray:
        """(n, 2) int64: each agent's goal now (the world's, outside lifelong MAPF)."""
        return world.goals if self.goals is None else self.goals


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
    if world.lifelong:
        return _checked_lifelong(world, state, positions, active, arrival, int(step), rng)
    if any(getattr(state, name) is not None for name in ("goals", "generators", "reached")):
        raise StateError("goals, generators and reached are lifelong MAPF's (on_target='restart'): leave them None")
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


def _checked_lifelong(world: World, state: EnvState, positions, active, arrival, step: int, rng) -> EnvState:
    """The lifelong part of `checked_state`: current goals on free cells, generators and counts well formed."""
    n = world.num_agents
    if not active.all() or (arrival != NOT_ARRIVED).any():
        raise StateError("with on_target='restart' every agent stays active and arrival stays -1 (not arrived)")
    goals = _array(state.goals, "goals", (n, 2), "iu")
    i = first_off_map(world.free, goals)
    if i >= 0:
        raise StateError(f"agent {i}'s goal {tuple(goals[i].tolist())} is not a free cell of this map")
    generators = _array(state.generators, "generators", (n, GENERATOR_WORDS), "u")
    if generators.dtype != np.uint64:
        raise StateError(f"state.generators must be a (n, {GENERATOR_WORDS}) uint64 array, got {generators.dtype}")
    pool = world.goal_pool
    if pool is not None and pool.kind == DRAW_SEQUENCE:
        sizes = np.diff(pool.offsets)
        if (generators[:, 0] >= sizes.astype(np.uint64)).any():
            raise StateError("state.generators[:, 0] must be each agent's position in its goal sequence")
    reached = _array(state.reached, "reached", (n,), "iu")
    if (reached < 0).any() or int(reached.sum()) > n * step:
        raise StateError(f"state.reached must count goals reached: 0 or more each, at most {n * step} in all")
    return EnvState(
        positions.astype(np.int64),
        active.astype(np.bool_),
        arrival.astype(np.int64),
        step,
        rng.copy(),
        goals.astype(np.int64),
        generators.copy(),
        reached.astype(np.int64),
    )


def _array(value: object, name: str, shape: tuple[int, ...], kinds: str) -> np.ndarray:
    """`value` if it is an ndarray of `shape` whose dtype kind is one of `kinds`, else a `StateError`."""
    if not isinstance(value, np.ndarray) or value.shape != shape or value.dtype.kind not in kinds:
        got = f"{value.dtype} array of shape {value.shape}" if isinstance(value, np.ndarray) else type(value).__name__
        raise StateError(f"state.{name} must be a {shape} array of kind {kinds!r} for this env, got {got}")
    return value


def initial_state(world: World, starts: np.ndarray, rng: np.ndarray, generators: np.ndarray | None = None) -> EnvState:
    """The state at step 0: agents on their starts; one already on its goal has arrived at step 0.

    In lifelong MAPF (`generators`: each agent's packed goal generator) no one has arrived: an agent that
    starts on its goal counts it after the first step, as POGEMA does, and nothing is drawn before.
    """
    positions = np.array(starts, dtype=np.int64)
    if world.lifelong:
        n = len(positions)
        if generators is None:
            raise StateError("a lifelong state needs each agent's goal generator")
        not_arrived = np.full(n, NOT_ARRIVED, dtype=np.int64)
        return EnvState(
            positions,
            np.ones(n, dtype=bool),
            not_arrived,
            0,
            rng.copy(),
            world.goals.copy(),
            np.array(generators, dtype=np.uint64),
            np.zeros(n, dtype=np.int64),
        )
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


@njit(cache=True)
def _advance_lifelong(
    free, positions, active, goals, pool_arrays, generators, reached, actions, collision, rng, ws, arrived
):
    """A lifelong step: the core step, then every agent on its goal counts it and draws its next goal."""
    step_agents(free, goals, positions, active, actions, collision, RESTART, rng, ws, arrived)
    kind, cells, offsets, group, cols, shift = pool_arrays
    for i in range(positions.shape[0]):
        arrived[i] = positions[i, 0] == goals[i, 0] and positions[i, 1] == goals[i, 1]
        if arrived[i]:
            reached[i] += 1
    return draw_next_goals(kind, cells, offsets, group, cols, shift, positions, goals, generators)


def advance(world: World, state: EnvState, actions: np.ndarray, ws: Workspace, arrived: np.ndarray) -> tuple[int, bool]:
    """Apply one joint step to `state` in place; returns (agents that arrived, whether all are on goal).

    In lifelong MAPF the arrivals are the agents on their goal after the move (each then draws its next
    goal), and the episode is never solved.
    """
    state.step += 1
    if world.lifelong:
        pool = world.goal_pool
        if pool is None or state.goals is None or state.generators is None or state.reached is None:
            raise StateError("a lifelong step needs the world's goal pool and the state's goals and generators")
        pool_arrays = (pool.kind, pool.cells, pool.offsets, pool.group, pool.cols, pool.shift)
        count = _advance_lifelong(
            world.free,
            state.positions,
            state.active,
            state.goals,
            pool_arrays,
            state.generators,
            state.reached,
            actions,
            world.collision,
            state.rng,
            ws,
            arrived,
        )
        return count, False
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

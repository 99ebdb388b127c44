"""What every tree-free policy shares: the `Policy` protocol, its error, and episode bookkeeping.

A policy maps what the env shows (an observation, or the env itself: `policies.interface`) to one
joint action. From an env it reads only `env.world` (the static arrays) and `env.get_state()` (a copy
of the mutable state), never an env's private fields, so it also works on the simulation envs a
planner drives with `set_state`.

Policies are seeded (`Policy(seed=0)`) and draw every random number from an `envs.random`
SplitMix64 generator; `reset()` re-seeds it, so an episode's actions depend only on the seed and on
what the env does, not on which episodes came before (parallel evaluation gives the same numbers).
"""

from __future__ import annotations

import enum
from typing import Any, Protocol, runtime_checkable

import numpy as np

from envs.state import World, first_off_map


class PolicyError(ValueError):
    """A policy was built with bad arguments or asked to act on something that is not an env."""


@runtime_checkable
class Policy(Protocol):
    """A per-step action chooser with no search tree."""

    def act(self, source: Any) -> np.ndarray:
        """(n,) int64 joint action in 0..4 for the state an observation (or an env) shows; inactive agents get 0."""
        ...

    def reset(self) -> None:
        """Forget per-episode memory and re-seed; called between episodes (also done automatically)."""
        ...


def checked_cells(cells: object, name: str) -> np.ndarray:
    """(m, 2) int64 integer cells, or a one-line `PolicyError` (floats, strings, other shapes)."""
    array = np.asarray(cells)
    if array.size == 0:
        array = array.reshape(0, 2).astype(np.int64)
    if array.ndim != 2 or array.shape[1] != 2 or array.dtype.kind not in "iu":
        raise PolicyError(f"{name} must be (n, 2) integer cells, got a {array.dtype} array of shape {array.shape}")
    return array.astype(np.int64)


def checked_map_and_goals(free: object, goals: object) -> tuple[np.ndarray, np.ndarray]:
    """A C-contiguous 2-D bool map and (n, 2) int64 goals on its free cells, or a one-line `PolicyError`:
    what direct callers of `policies.lacam_search` and `policies.refine_plan` give is checked before any
    kernel indexes with it."""
    grid = np.asarray(free)
    if grid.ndim != 2 or grid.dtype != np.bool_ or grid.size == 0:
        raise PolicyError(f"free must be a 2-D bool map, got a {grid.dtype} array of shape {grid.shape}")
    grid = np.ascontiguousarray(grid)
    targets = checked_cells(goals, "goals")
    i = first_off_map(grid, targets)
    if i >= 0:
        raise PolicyError(f"agent {i}'s goal {tuple(targets[i].tolist())} is not a free cell of the map")
    return grid, targets


def check_seed(seed: object) -> int:
    """`seed` as a non-negative int, or a `PolicyError` saying what was given."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or int(seed) < 0:
        raise PolicyError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


class Continuity(enum.IntEnum):
    """How the state a policy is asked about relates to the one it saw last."""

    NEW_EPISODE = 0  # step 0, another scenario, or nothing seen yet: memory must be cleared
    SAME_STEP = 1  # the same step again (asked twice): keep memory, do not advance it
    NEXT_STEP = 2  # one step later: the ordinary case
    JUMP = 3  # any other step (a planner restored an unrelated snapshot): history is broken


class EpisodeTracker:
    """Notices new episodes and broken histories from the world and the state's step counter.

    A scenario counts as changed when the free cells or the goals differ; another `World` object
    with the same map and goals (a planner's simulation env) is the same scenario. In lifelong MAPF
    the world's goals are the first ones (the current ones are the state's), so the same applies.
    """

    def __init__(self) -> None:
        self._world: World | None = None
        self._step = -1

    def clear(self) -> None:
        """Forget what was seen; the next `observe` reports a new episode."""
        self._world = None
        self._step = -1

    def observe(self, world: World, step: int) -> Continuity:
        """Record `(world, step)` and say how it follows the previous observation."""
        same_world = self._world is not None and (world is self._world or same_scenario(world, self._world))
        previous = self._step
        self._world, self._step = world, int(step)
        if not same_world or step == 0:
            return Continuity.NEW_EPISODE
        if step == previous:
            return Continuity.SAME_STEP
        if step == previous + 1:
            return Continuity.NEXT_STEP
        return Continuity.JUMP


def same_map(a: Any, b: Any) -> bool:
    """Whether `a` and `b` (as in `same_scenario`) hold the same map and team size: one lifelong world, whose
    goals change as agents arrive."""
    return a.free.shape == b.free.shape and len(a.goals) == len(b.goals) and np.array_equal(a.free, b.free)


def same_scenario(a: Any, b: Any) -> bool:
    """Whether `a` and `b` (each a `World`, an observation's `Scene`, anything with `free` and `goals`) hold
    the same map and goals."""
    return (
        a.free.shape == b.free.shape
        and a.goals.shape == b.goals.shape
        and np.array_equal(a.free, b.free)
        and np.array_equal(a.goals, b.goals)
    )

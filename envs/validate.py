"""A solution validator: the oracle of every planner's test (as pypibt does).

It checks a recorded episode, step by step, against the rules that hold under every collision
mode: moves only to a neighbour or a wait, never onto an obstacle or off the grid, no two active
agents in one cell, no two agents swapping cells, a finished agent never coming back, and goals
reached when claimed.
"""

from __future__ import annotations

import numpy as np

from envs.rules import FINISH


class InvalidSolution(AssertionError):
    """A recorded episode breaks a rule; the message says which step, which agents and which cell."""


def validate_transition(
    free: np.ndarray,
    goals: np.ndarray,
    before_pos: np.ndarray,
    before_active: np.ndarray,
    after_pos: np.ndarray,
    after_active: np.ndarray,
    on_target: int = FINISH,
    step: int = 0,
) -> None:
    """Raise `InvalidSolution` if one joint step from `before` to `after` breaks a rule."""
    rows, cols = free.shape
    n = len(before_pos)
    for i in range(n):
        (r0, c0), (r1, c1) = before_pos[i], after_pos[i]
        if not before_active[i]:
            if after_active[i]:
                raise InvalidSolution(f"step {step}: agent {i} came back after finishing")
            if (r0, c0) != (r1, c1):
                raise InvalidSolution(f"step {step}: finished agent {i} moved")
            continue
        if abs(int(r1) - int(r0)) + abs(int(c1) - int(c0)) > 1:
            raise InvalidSolution(f"step {step}: agent {i} jumped from ({r0}, {c0}) to ({r1}, {c1})")
        if not (0 <= r1 < rows and 0 <= c1 < cols) or not free[r1, c1]:
            raise InvalidSolution(f"step {step}: agent {i} is on a blocked or off-grid cell ({r1}, {c1})")
        at_goal = (r1, c1) == (goals[i][0], goals[i][1])
        if on_target == FINISH and after_active[i] == at_goal:
            raise InvalidSolution(f"step {step}: agent {i} active={bool(after_active[i])} while at_goal={at_goal}")
    seen: dict[tuple[int, int], int] = {}
    for i in range(n):
        if before_active[i]:
            cell = (int(after_pos[i][0]), int(after_pos[i][1]))
            if cell in seen:
                raise InvalidSolution(f"step {step}: agents {seen[cell]} and {i} both in cell {cell}")
            seen[cell] = i
    start = {(int(before_pos[i][0]), int(before_pos[i][1])): i for i in range(n) if before_active[i]}
    for i in range(n):
        if not before_active[i]:
            continue
        j = start.get((int(after_pos[i][0]), int(after_pos[i][1])))
        if j is not None and j != i and tuple(after_pos[j]) == tuple(before_pos[i]):
            raise InvalidSolution(f"step {step}: agents {i} and {j} swapped cells")


def validate_episode(
    free: np.ndarray, goals: np.ndarray, starts: np.ndarray, positions: list, active: list, on_target: int = FINISH
) -> None:
    """Validate a whole episode: `positions[t]`, `active[t]` after step t+1, starting from `starts`."""
    pos = np.asarray(starts)
    act = ~np.all(pos == np.asarray(goals), axis=1) if on_target == FINISH else np.ones(len(pos), dtype=bool)
    for t, (p, a) in enumerate(zip(positions, active)):
        validate_transition(free, goals, pos, act, np.asarray(p), np.asarray(a), on_target, step=t + 1)
        pos, act = np.asarray(p), np.asarray(a)

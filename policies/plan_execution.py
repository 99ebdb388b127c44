"""Playing a joint plan (one configuration per step, as `policies.lacam` makes) under the env's collision rules.

A classic MAPF plan may have an agent move into a cell that another leaves in the same step (following) and,
without swaps, cycles of three or more agents doing so (rotations). `collision="soft"` executes every such
step exactly, so there the plan is played in lockstep. The sequential rules ("priority", "random_priority")
move the agents one at a time into cells that are free at that moment: a follower moves only if its leader
went first, and a rotation never moves. There the plan (made without rotations) is played as an action
dependency graph (Hönig et al., "Persistent and Robust Execution of MAPF Schedules in Warehouses", RA-L
2019): each agent has its own clock, the index of the plan step it stands at, and takes its next step as soon
as every agent that the plan puts on its next cell before it has moved on. A move so allowed goes into a cell
that is empty and that nobody else moves into, so it happens under every rule; the agents keep the plan's
order of visits to every cell, so nothing collides and the plan is played to its end (a plan without
rotations has an agent whose steps wait on nobody). One refinement keeps followers from falling a step
behind: an agent may also move into the cell of a leader that is leaving it in this step when the rule
moves the leader first ("priority": a leader of lower index) or may ("random_priority": then the follower
either moves or, its cell still taken, stays and tries again).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from envs.rules import PRIORITY, RANDOM_PRIORITY, SOFT

GONE = -1  # the cell of an agent off the grid, as in policies.lacam
NOBODY = -1

FOLLOW_NONE, FOLLOW_LOWER, FOLLOW_ANY = 0, 1, 2  # who may follow a leader that leaves in the same step

_READY, _BLOCKED, _AFTER_LEADER = 0, 1, 2


def follow_mode(collision: int) -> int:
    """How far agents may follow under a collision rule's code: "priority" moves lower indices first."""
    return {PRIORITY: FOLLOW_LOWER, RANDOM_PRIORITY: FOLLOW_ANY, SOFT: FOLLOW_ANY}[collision]


@njit(cache=True)
def ready_agents(plan, clock, goals, follow, occupant, leader, state, ready):
    """ready[i]: agent i may take its next plan step now (the action dependency graph of the module docstring).

    plan (T + 1, n) flat cells (GONE off the grid), clock (n,) each agent's plan step, goals (n,) flat goal
    cells (the cell an agent steps onto before it leaves the grid). Scratch: occupant (cells,) all NOBODY
    (restored), leader and state (n,). An agent at the plan's end, or off the grid, is not ready; a wait is.
    """
    last, n = plan.shape[0] - 1, plan.shape[1]
    for j in range(n):
        if plan[clock[j], j] != GONE:
            occupant[plan[clock[j], j]] = j
    for i in range(n):
        leader[i] = NOBODY
        k = clock[i]
        here = plan[k, i]
        if k >= last or here == GONE:
            state[i] = _BLOCKED
            continue
        there = plan[k + 1, i]
        if there == here:
            state[i] = _READY
            continue
        target = goals[i] if there == GONE else there
        state[i] = _READY
        j = occupant[target]
        if j != NOBODY:  # someone stands there: only a leader leaving now may be followed
            leaving = clock[j] < last and plan[clock[j] + 1, j] != target
            if leaving and (follow == FOLLOW_ANY or (follow == FOLLOW_LOWER and j < i)):
                state[i] = _AFTER_LEADER
                leader[i] = j
            else:
                state[i] = _BLOCKED
                continue
        for j in range(n):  # an agent that the plan puts on the target before i must have been there first
            if j == i:
                continue
            for t in range(clock[j] + 1, min(k, last) + 1):
                cell = plan[t, j]
                if cell == GONE and plan[t - 1, j] != GONE:
                    cell = goals[j]  # the step it arrives: on its goal until the env removes it
                if cell == target:
                    state[i] = _BLOCKED
                    break
            if state[i] == _BLOCKED:
                break
    for _ in range(n):  # followers are ready when their leaders are (a cycle of them stays blocked)
        changed = False
        for i in range(n):
            if state[i] == _AFTER_LEADER:
                s = state[leader[i]]
                if s != _AFTER_LEADER:
                    state[i] = s
                    changed = True
        if not changed:
            break
    for i in range(n):
        ready[i] = state[i] == _READY
    for j in range(n):
        if plan[clock[j], j] != GONE:
            occupant[plan[clock[j], j]] = NOBODY


def step_actions(before: np.ndarray, after: np.ndarray, goals: np.ndarray, cols: int) -> np.ndarray:
    """(n,) int64 actions taking the agents from cells `before` to `after` (flat; GONE in `after`: onto its goal
    cell in `goals`; off the grid in `before`: wait)."""
    target = np.where(after == GONE, goals, after)
    actions = np.zeros(len(before), dtype=np.int64)
    on = before != GONE
    dr = target[on] // cols - before[on] // cols
    dc = target[on] % cols - before[on] % cols
    actions[on] = np.select([dr == -1, dr == 1, dc == -1, dc == 1], [1, 2, 3, 4], 0)
    return actions


class PlanExecution:
    """One plan being played: the agents' clocks and the moves told at the last decision.

    `lockstep` (the soft rule) plays the plan step by step for everyone; otherwise each agent goes by its own
    clock (the module docstring). `observe(cells)` takes the configuration the env shows after the decided step
    and moves the clocks on; `decide()` gives the next joint action.
    """

    def __init__(self, plan: np.ndarray, goals: np.ndarray, cols: int, collision: int):
        self.plan = plan  # (T + 1, n) int64 flat cells, GONE off the grid
        self.goals = goals  # (n,) int64 flat goal cells
        self.cols = cols
        self.lockstep = collision == SOFT
        self.follow = follow_mode(collision)
        n = plan.shape[1]
        self.clock = np.zeros(n, dtype=np.int64)
        self.moving = np.zeros(n, dtype=bool)  # told to take their next step at the last decision
        cells = int(max(plan.max(), goals.max())) + 1
        self._occupant = np.full(cells, NOBODY, dtype=np.int64)
        self._leader = np.zeros(n, dtype=np.int64)
        self._state = np.zeros(n, dtype=np.int64)

    @property
    def done(self) -> bool:
        """Every agent stands at the plan's last step."""
        return bool((self.clock == len(self.plan) - 1).all())

    def matches(self, cells: np.ndarray) -> bool:
        """The agents stand where their clocks say."""
        n = len(self.clock)
        return bool(np.array_equal(self.plan[self.clock, np.arange(n)], cells))

    def observe(self, cells: np.ndarray) -> bool:
        """Move the clocks of the agents told to move that did; False if the configuration fits no clock."""
        n = len(self.clock)
        ahead = np.minimum(self.clock + self.moving, len(self.plan) - 1)
        moved = self.moving & (self.plan[ahead, np.arange(n)] == cells)
        self.clock = np.where(moved, ahead, self.clock)
        self.moving[:] = False
        return self.matches(cells)

    def decide(self) -> np.ndarray:
        """The next joint action: ready agents take their next plan step, the others wait."""
        n = len(self.clock)
        if self.lockstep:
            ready = self.clock < len(self.plan) - 1
        else:
            ready = np.zeros(n, dtype=bool)
            ready_agents(
                self.plan, self.clock, self.goals, self.follow, self._occupant, self._leader, self._state, ready
            )
        self.moving = ready
        ahead = np.minimum(self.clock + 1, len(self.plan) - 1)
        index = np.arange(n)
        before, after = self.plan[self.clock, index], self.plan[ahead, index]
        return np.where(ready, step_actions(before, after, self.goals, self.cols), 0)

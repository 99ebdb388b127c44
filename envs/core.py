"""The compiled transition core: one joint step of every collision rule over numpy arrays.

Planners call `step_agents` directly (also from their own compiled code) on copies of a state,
which is the paper's "rollback" without pickling. Inputs are validated at the Python edge
(`envs.env`, `envs.scenario`); nothing here checks shapes.

Arrays, for n agents on a rows x cols grid:
    free       (rows, cols) bool     True where an agent may stand
    goals      (n, 2) int64          goal cell of each agent
    positions  (n, 2) int64          current cell (updated in place)
    active     (n,) bool             still on the grid (updated in place)
    actions    (n,) int64            0..4, see `envs.rules.MOVES`
    rng        (1,) uint64           SplitMix64 state (advanced in place by random_priority)
    arrived    (n,) bool             out: True for agents that stepped onto their goal this step
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from envs.random import random_below, shuffle
from envs.rules import FINISH, MOVES, RANDOM_PRIORITY, SOFT

_CLAIM_SLOTS = 8  # a cell is claimed by at most 4 neighbours moving in plus its own occupant


class Workspace(NamedTuple):
    """Scratch arrays reused by every step, so the hot loop allocates nothing.

    `occupant` and `claim_count` are all -1 / 0 between calls; a step restores that before it returns.
    """

    occupant: np.ndarray  # (rows, cols) int64, agent index or -1
    order: np.ndarray  # (n,) int64, the move order of the active agents
    acts: np.ndarray  # (n,) int64, actions after conflict resolution
    claims: np.ndarray  # (rows * cols, _CLAIM_SLOTS) int64, agents claiming each cell, in claim order
    claim_count: np.ndarray  # (rows * cols,) int64


def make_workspace(rows: int, cols: int, num_agents: int) -> Workspace:
    """Fresh scratch arrays for a rows x cols grid with `num_agents` agents."""
    return Workspace(
        occupant=np.full((rows, cols), -1, dtype=np.int64),
        order=np.zeros(num_agents, dtype=np.int64),
        acts=np.zeros(num_agents, dtype=np.int64),
        claims=np.zeros((rows * cols, _CLAIM_SLOTS), dtype=np.int64),
        claim_count=np.zeros(rows * cols, dtype=np.int64),
    )


@njit(cache=True, inline="always")
def _aim(free, r, c, action):
    """Target row, column and whether it lies on the grid and is free."""
    tr = r + MOVES[action, 0]
    tc = c + MOVES[action, 1]
    ok = 0 <= tr < free.shape[0] and 0 <= tc < free.shape[1] and free[tr, tc]
    return tr, tc, ok


@njit(cache=True)
def _sequential_moves(free, positions, active, actions, collision, rng, ws):
    """Priority rules: active agents move one at a time (random or index order) into free, empty cells."""
    n = positions.shape[0]
    occupant, order, acts = ws.occupant, ws.order, ws.acts
    m = 0
    for i in range(n):
        acts[i] = 0
        if active[i]:
            occupant[positions[i, 0], positions[i, 1]] = i
            order[m] = i
            m += 1
    if collision == RANDOM_PRIORITY:
        shuffle(order, m, rng)
    for k in range(m):
        i = order[k]
        r, c = positions[i, 0], positions[i, 1]
        tr, tc, ok = _aim(free, r, c, actions[i])
        if ok and occupant[tr, tc] < 0:
            occupant[r, c] = -1
            occupant[tr, tc] = i
            positions[i, 0] = tr
            positions[i, 1] = tc
            acts[i] = actions[i]
    for i in range(n):
        if active[i]:
            occupant[positions[i, 0], positions[i, 1]] = -1


@njit(cache=True, inline="always")
def _claim(ws, cell, agent):
    ws.claims[cell, ws.claim_count[cell]] = agent
    ws.claim_count[cell] += 1


@njit(cache=True, inline="always")
def _unclaim(ws, cell, agent):
    count = ws.claim_count[cell]
    k = 0
    while ws.claims[cell, k] != agent:
        k += 1
    for j in range(k, count - 1):
        ws.claims[cell, j] = ws.claims[cell, j + 1]
    ws.claim_count[cell] = count - 1


@njit(cache=True)
def _make_wait(ws, positions, cols, agent, cell, cell_valid):
    """Agent gives up its claim on `cell` and stays; whoever claimed its own cell first yields in turn."""
    acts = ws.acts
    while True:
        acts[agent] = 0
        if cell_valid:
            _unclaim(ws, cell, agent)
        home = positions[agent, 0] * cols + positions[agent, 1]
        had_claimants = ws.claim_count[home] > 0
        _claim(ws, home, agent)
        if not had_claimants:
            return
        agent = ws.claims[home, 0]
        cell = home
        cell_valid = True


@njit(cache=True)
def _soft_moves(free, positions, active, actions, ws):
    """Classic MAPF resolution as POGEMA 1.4 does it (see `envs.reference._soft_moves`)."""
    n = positions.shape[0]
    cols = free.shape[1]
    acts = ws.acts
    for i in range(n):
        acts[i] = actions[i]
        if active[i]:
            tr, tc, ok = _aim(free, positions[i, 0], positions[i, 1], actions[i])
            if ok:
                _claim(ws, tr * cols + tc, i)
    occupant = ws.occupant
    for i in range(n):
        if active[i]:
            occupant[positions[i, 0], positions[i, 1]] = i
    for i in range(n):  # swaps: the lower-index agent of the pair yields, the cascade does the rest
        if not active[i] or acts[i] == 0:
            continue
        tr, tc, ok = _aim(free, positions[i, 0], positions[i, 1], acts[i])
        if not ok:
            continue
        j = occupant[tr, tc]
        if (
            j > i
            and actions[j] != 0
            and positions[j, 0] + MOVES[actions[j], 0] == positions[i, 0]
            and positions[j, 1] + MOVES[actions[j], 1] == positions[i, 1]
        ):
            _unclaim(ws, tr * cols + tc, i)
            _claim(ws, positions[i, 0] * cols + positions[i, 1], i)
            acts[i] = 0
    for i in range(n):
        if active[i]:
            occupant[positions[i, 0], positions[i, 1]] = -1
    for i in range(n - 1, -1, -1):
        if not active[i]:
            continue
        tr, tc, ok = _aim(free, positions[i, 0], positions[i, 1], acts[i])
        if not ok or ws.claim_count[tr * cols + tc] > 1:
            _make_wait(ws, positions, cols, i, tr * cols + tc, ok)
    for i in range(n):
        if active[i]:
            tr, tc, ok = _aim(free, positions[i, 0], positions[i, 1], actions[i])
            if ok:
                ws.claim_count[tr * cols + tc] = 0
            ws.claim_count[positions[i, 0] * cols + positions[i, 1]] = 0
            positions[i, 0] += MOVES[acts[i], 0]
            positions[i, 1] += MOVES[acts[i], 1]
            ws.claim_count[positions[i, 0] * cols + positions[i, 1]] = 0


@njit(cache=True)
def step_agents(free, goals, positions, active, actions, collision, on_target, rng, ws, arrived):
    """One joint step in place; returns how many agents stepped onto their goal (marked in `arrived`)."""
    if collision == SOFT:
        _soft_moves(free, positions, active, actions, ws)
    else:
        _sequential_moves(free, positions, active, actions, collision, rng, ws)
    count = 0
    for i in range(positions.shape[0]):
        at_goal = positions[i, 0] == goals[i, 0] and positions[i, 1] == goals[i, 1]
        arrived[i] = active[i] and at_goal and ws.acts[i] != 0
        if arrived[i]:
            count += 1
        if active[i] and at_goal and on_target == FINISH:
            active[i] = False
    return count


@njit(cache=True)
def first_invalid_action(actions):
    """Index of the first action outside 0..4, or -1 if all are valid."""
    for i in range(actions.shape[0]):
        if actions[i] < 0 or actions[i] >= MOVES.shape[0]:
            return i
    return -1


@njit(cache=True)
def random_rollout(free, goals, positions, active, steps, collision, on_target, rng, ws):
    """`steps` joint steps of uniformly random actions by the active agents; returns agent-steps made.

    The throughput benchmark's kernel, and the simplest rollout a planner can use.
    """
    n = positions.shape[0]
    actions = np.zeros(n, dtype=np.int64)
    arrived = np.zeros(n, dtype=np.bool_)
    agent_steps = 0
    for _ in range(steps):
        m = 0
        for i in range(n):
            if active[i]:
                actions[i] = random_below(rng, 5)
                m += 1
        if m == 0:
            break
        agent_steps += m
        step_agents(free, goals, positions, active, actions, collision, on_target, rng, ws, arrived)
    return agent_steps

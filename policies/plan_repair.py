"""A conflict-free plan with some agents' next moves changed, the rest of their paths replanned around the others.

A search that proposes a joint action different from the plan it follows (`hybrid.mcts.anchored`) needs to
know what the proposal costs in the end, not what a short rollout estimates. `repair_plan` answers exactly:
the agents whose next cell the proposal changes (the *movers*) take those cells, then each, in turn, gets the
earliest path from there to its goal that avoids every other agent's remaining plan and the movers planned
before it (`policies.lns.space_time_astar`). The result is a conflict-free plan from now on with its sum of
costs, or None when the moves conflict with the plan (a cell taken, a swap) or a mover finds no path within
the episode. Classic MAPF only (agents stay on their goals, `on_target="nothing"`), with following allowed
(`collision="soft"`, where the plan is played in lockstep).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policies.lns import GONE, NO_PATH, NOBODY, _mark, agent_cost, space_time_astar

__all__ = ["Repair", "repair_plan"]


@dataclass(frozen=True)
class Repair:
    """A repaired plan: `cells` (H + 1, n) flat cells from now (row 0 the current configuration), and the
    movers' sum of costs from now before (in the plan given) and after."""

    cells: np.ndarray
    cost_before: int
    cost_after: int


def repair_plan(
    plan: np.ndarray,
    goals: np.ndarray,
    dist: np.ndarray,
    nbr: np.ndarray,
    movers: np.ndarray,
    first_cells: np.ndarray,
    horizon: int,
) -> Repair | None:
    """The plan from now (`plan` (T + 1, n) flat cells, row 0 the configuration now) with agents `movers` sent to
    `first_cells` at the next step and replanned from there, out to `horizon` steps; None if that is not possible.

    goals (n,) flat goal cells, dist (n, cells) BFS distances to them, nbr `policies.lns.neighbour_table`. The
    movers' first cells must be free or neighbours of their cells (not checked here: the caller's moves).
    """
    plan = np.asarray(plan, dtype=np.int64)
    n = plan.shape[1]
    steps = max(int(horizon), plan.shape[0] - 1)
    if steps < 1 or (plan == GONE).any():
        return None
    work = np.empty((steps + 1, n), dtype=np.int64)
    work[: plan.shape[0]] = plan
    work[plan.shape[0] :] = plan[-1]
    movers = np.asarray(movers, dtype=np.int64)
    first_cells = np.asarray(first_cells, dtype=np.int64)
    if not _moves_fit(work, movers, first_cells):
        return None
    before = sum(agent_cost(work, goals, int(i), False) for i in movers)
    cells = dist.shape[1]
    occ = np.full((steps, cells), NOBODY, dtype=np.int32)  # from the next step on (row 0 = step 1)
    mover = np.zeros(n, dtype=bool)
    mover[movers] = True
    for j in np.flatnonzero(~mover):
        _mark(occ, work[1:], goals, int(j), False, int(j))
    for i, cell in zip(movers, first_cells, strict=True):
        occ[0, cell] = i  # the movers' first cells are taken before any of them is planned
    states = steps * cells
    seen = np.zeros(states, dtype=np.int32)
    parent = np.zeros(states, dtype=np.int32)
    heap = np.zeros(states, dtype=np.int64)
    expanded = np.zeros(1, dtype=np.int64)  # not bounded here: a repair is one A* per mover
    out = np.zeros(steps, dtype=np.int64)
    after = 0
    for stamp, (i, cell) in enumerate(zip(movers, first_cells, strict=True), start=1):
        occ[0, cell] = NOBODY
        arrival = space_time_astar(
            occ, nbr, dist[i], int(cell), int(goals[i]), False, False, seen, stamp, parent, heap, out, expanded
        )
        if arrival == NO_PATH:
            return None
        work[1:, i] = out
        _mark(occ, work[1:], goals, int(i), False, int(i))
        after += agent_cost(work, goals, int(i), False)
    last = int(max(agent_cost(work, goals, j, False) for j in range(n)))
    return Repair(cells=work[: max(last, 1) + 1].copy(), cost_before=int(before), cost_after=int(after))


def _moves_fit(work: np.ndarray, movers: np.ndarray, first_cells: np.ndarray) -> bool:
    """The movers' next cells are distinct, not anybody else's next cell, and no two agents swap."""
    now = work[0].copy()
    nxt = work[1].copy()
    nxt[movers] = first_cells
    if len(np.unique(nxt)) < len(nxt):
        return False
    where_now = {int(c): j for j, c in enumerate(now)}
    for i in movers:
        j = where_now.get(int(nxt[i]))
        if j is not None and j != i and nxt[j] == now[i]:
            return False
    return True

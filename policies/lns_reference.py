"""Plain-Python twin of `policies.lns.space_time_astar`: the earliest arrival by breadth-first search over steps.

Slow and obviously correct: the set of cells the agent can stand on at step t, grown one step at a time under
the same rules (no shared cell, no swap; with `no_follow` no entering a cell someone stands on and no leaving a cell
someone enters), and the first
step at which the goal is in the set and (without `finish`) nobody else holds the goal from then on. The
oracle of tests/test_lns.py.
"""

from __future__ import annotations

import numpy as np

NOBODY = -1


def reference_earliest_arrival(
    occ: np.ndarray, nbr: np.ndarray, start: int, goal: int, finish: bool, no_follow: bool
) -> int | None:
    """The earliest step the agent can arrive (and, without `finish`, rest) at `goal`, or None within the horizon."""
    horizon = occ.shape[0] - 1
    busy_after = [any(occ[k, goal] != NOBODY for k in range(t, horizon + 1)) for t in range(horizon + 1)]
    layer = {int(start)}
    for t in range(horizon + 1):
        if goal in layer and (finish or not busy_after[t]):
            return t
        if t == horizon:
            return None
        following = set()
        for cell in layer:
            if finish and cell == goal:
                continue
            for nxt in nbr[cell]:
                nxt = int(nxt)
                if nxt < 0 or occ[t + 1, nxt] != NOBODY:
                    continue
                other = int(occ[t, nxt])
                if nxt != cell and other != NOBODY and (no_follow or occ[t + 1, cell] == other):
                    continue
                if nxt != cell and no_follow and occ[t + 1, cell] != NOBODY:
                    continue
                following.add(nxt)
        layer = following
    return None

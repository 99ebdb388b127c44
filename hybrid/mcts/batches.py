"""Leaf batches for Python evaluators (agents tree): `agents_collect` runs up to a batch of MAMCTS walks whose
evaluations wait for one Python call (a network's prior or value over the whole batch), `agents_settle` stores
what that call gave and backs the walks up. The walk and the steps are `hybrid.mcts.kernels`' (its second caller).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from hybrid.mcts.kernels import (
    EXPANDED,
    LEAF,
    NUM_STEPS,
    PATH_LEN,
    STATUS,
    _agents_walk,
    _backup,
    _backup_walk,
    _evaluate,
    _variants,
)
from hybrid.mcts.rollouts import uses_learned
from hybrid.mcts.tree import NO_NODE


class Slots(NamedTuple):
    """The walks of one leaf batch, waiting for their evaluation (one row per walk)."""

    path: np.ndarray  # (K, N + 1) int64
    rewards: np.ndarray  # (K, N + 2) float64
    info: np.ndarray  # (K, 5) int64
    positions: np.ndarray  # (K, n, 2) int64, the walk's state after COMPLETE (what the evaluator sees)
    active: np.ndarray  # (K, n) bool
    subgoals: np.ndarray  # (K, n, 2) int64
    step: np.ndarray  # (K,) int64
    anchor: np.ndarray  # (K,) int64, the new level-0 node whose priors this state gives, or NO_NODE
    filled: np.ndarray  # (1,) int64, rows in use


def make_slots(size: int, capacity: int, num_agents: int) -> Slots:
    n = num_agents
    return Slots(
        np.zeros((size, capacity + 1), np.int64),
        np.zeros((size, capacity + 2)),
        np.zeros((size, 5), np.int64),
        np.zeros((size, n, 2), np.int64),
        np.zeros((size, n), np.bool_),
        np.zeros((size, n, 2), np.int64),
        np.zeros(size, np.int64),
        np.full(size, NO_NODE, np.int64),
        np.zeros(1, np.int64),
    )


def _make_agents_collect(learned):
    @njit(cache=True)
    def agents_collect(tree, world, p, root, s, rng, ws, count, defer_value, slots):
        """Up to `count` MAMCTS iterations whose evaluations wait for one Python call (see `agents_settle`).

        Each walk runs SELECT and COMPLETE. With `defer_value` (a Python leaf value) a walk that created a
        node is parked in a slot, its path counted as visited once (a virtual visit of value 0, so the next
        walks of the batch spread out) until `agents_settle` backs its value up; a terminal walk is backed
        up at once with value 0. Without it the compiled rollout evaluates and backs up at once, and only
        a walk that created a level-0 node (a new joint state, whose priors the prior evaluator must give)
        takes a slot. Stops early when the slots are full. Returns the iterations run.
        """
        st = s.state
        info = s.info
        k = slots.filled[0]
        done = 0
        while done < count and k < slots.anchor.shape[0]:
            _agents_walk(tree, world, p, root, s, rng, ws, learned)
            done += 1
            expanded = info[STATUS] == EXPANDED
            new_anchor = expanded and tree.level[info[LEAF]] == 0 and p.use_prior
            if (defer_value and expanded) or new_anchor:
                plen, steps = info[PATH_LEN], info[NUM_STEPS]
                for j in range(plen):
                    slots.path[k, j] = s.path[j]
                for t in range(steps):
                    slots.rewards[k, t] = s.rewards[t]
                for f in range(5):
                    slots.info[k, f] = info[f]
                for i in range(st.active.shape[0]):
                    slots.positions[k, i, 0] = st.positions[i, 0]
                    slots.positions[k, i, 1] = st.positions[i, 1]
                    slots.active[k, i] = st.active[i]
                    slots.subgoals[k, i, 0] = st.subgoals[i, 0]
                    slots.subgoals[k, i, 1] = st.subgoals[i, 1]
                slots.step[k] = st.step[0]
                slots.anchor[k] = info[LEAF] if new_anchor else NO_NODE
                k += 1
            if defer_value:
                if expanded:
                    for j in range(info[PATH_LEN]):
                        tree.visits[s.path[j]] += 1
                else:
                    _backup_walk(tree, s, 0.0, p.gamma)
            else:
                _backup_walk(tree, s, _evaluate(world, p, s, rng, ws, learned), p.gamma)
        slots.filled[0] = k
        return done

    return agents_collect


AGENTS_COLLECT = _variants(_make_agents_collect)


def agents_collect(tree, world, p, root, s, rng, ws, count, defer_value, slots) -> int:
    """`AGENTS_COLLECT`'s variant for the search's policies (see `_make_agents_collect`)."""
    return AGENTS_COLLECT[uses_learned(p)](tree, world, p, root, s, rng, ws, count, defer_value, slots)


@njit(cache=True)
def agents_settle(tree, s, slots, defer_value, values, priors, gamma):
    """Store the batch's priors (rows of each new level-0 node, (K, n, 5) already masked; empty: none) and,
    with `defer_value`, take back each parked walk's virtual visit and back up its value; empties the slots."""
    n = slots.active.shape[1]
    for k in range(slots.filled[0]):
        node = slots.anchor[k]
        if node != NO_NODE and priors.shape[0] > 0:
            for i in range(n):
                for a in range(5):
                    tree.prior[node * n + i, a] = priors[k, i, a]
        if defer_value:
            path, info = slots.path[k], slots.info[k]
            for j in range(info[PATH_LEN]):
                tree.visits[path[j]] -= 1
            _backup(
                tree.visits,
                tree.value_sum,
                tree.stops,
                tree.depth,
                tree.value_bounds,
                path,
                slots.rewards[k],
                s.returns,
                info,
                s.counters,
                values[k],
                gamma,
            )
    slots.filled[0] = 0

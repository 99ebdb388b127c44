"""LaCAM's configuration generator (`policies.lacam`; lacam3's `pibt`): PIBT on flat cells, with LaCAM*'s
swap technique and, optionally, the learned candidate order (a linear policy's scores), moving the
unconstrained agents of a node around those its constraint fixes."""

from __future__ import annotations

import numpy as np
from numba import njit

from envs.random import random_u64
from policies.lacam.state import GONE, NOBODY, ORDER_SIZE, STAMP, UNSET
from policies.linear_policy import linear_keys


@njit(cache=True, inline="always")
def _action_to(here, cell, cols):
    """The action (`envs.rules.MOVES` order: wait, up, down, left, right) that moves from `here` to its neighbour
    or own cell `cell`."""
    step = cell - here
    if step == 0:
        return 0
    if step == -cols:
        return 1
    if step == cols:
        return 2
    return 3 if step == -1 else 4


@njit(cache=True)
def _learned_keys(world, order, here_of):
    """order.keys[i, j]: minus the linear policy's score of agent i moving to `world.targets[here_of[i], j]`, in
    the configuration `here_of` (the policy's features read there; GONE agents are off the grid)."""
    cols = order.free.shape[1]
    n = here_of.shape[0]
    for i in range(n):
        order.active[i] = here_of[i] != GONE
        order.positions[i, 0] = max(here_of[i], 0) // cols
        order.positions[i, 1] = max(here_of[i], 0) % cols
    linear_keys(
        order.free, order.dist, order.occupancy, order.positions, order.goals, order.active, order.weights, order.keys
    )
    by_target = np.empty(5)
    for i in range(n):  # from action order to the order of world.targets
        here = here_of[i]
        if here == GONE:
            continue
        count = world.num_targets[here]
        for j in range(count):
            by_target[j] = order.keys[i, _action_to(here, world.targets[here, j], cols)]
        for j in range(count):
            order.keys[i, j] = by_target[j]


@njit(cache=True, inline="always")
def _claimed_by(scratch, cell, stamp):
    return scratch.claimed[cell] if scratch.claimed_stamp[cell] == stamp else NOBODY


@njit(cache=True, inline="always")
def _occupant(scratch, cell, stamp):
    return scratch.now[cell] if scratch.now_stamp[cell] == stamp else NOBODY


@njit(cache=True, inline="always")
def _claim(scratch, cell, agent, stamp):
    scratch.claimed[cell] = agent
    scratch.claimed_stamp[cell] = stamp
    scratch.next_cell[agent] = cell


@njit(cache=True, inline="always")
def _closes_cycle(here_of, scratch, stamp, agent, other):
    """Would `agent` moving into the cell of `other` close a cycle: other moves into the cell of a third, ...,
    and the last into agent's cell? (A swap is the cycle of two.)"""
    picked = scratch.next_cell
    x = other
    for _ in range(here_of.shape[0]):
        if x == agent:
            return True
        if x == NOBODY or picked[x] == UNSET or picked[x] == here_of[x]:
            return False
        x = _occupant(scratch, picked[x], stamp)
    return False


@njit(cache=True, inline="always")
def _open_ways(world, scratch, stamp, cell, came_from):
    """How many ways lead on from `cell` (its neighbours but `came_from` and dead ends held by an agent on its
    goal), and the last of them."""
    count, last = 0, NOBODY
    for k in range(1, world.num_targets[cell]):
        u = world.targets[cell, k]
        if u == came_from:
            continue
        j = _occupant(scratch, u, stamp)
        if world.num_targets[u] == 2 and j != NOBODY and world.goals[j] == u:
            continue
        count += 1
        last = u
    return count, last


@njit(cache=True)
def _swap_required(world, scratch, stamp, pusher, puller, pusher_cell, puller_cell):
    """Must `pusher` (towards its goal, through puller's cell) and `puller` (the other way) swap: walking the
    corridor ahead of the pusher finds no side way before a dead end, and both want to pass the other."""
    for _ in range(world.num_targets.shape[0]):
        if world.dist[pusher, puller_cell] >= world.dist[pusher, pusher_cell]:
            break
        count, ahead = _open_ways(world, scratch, stamp, puller_cell, pusher_cell)
        if count >= 2:
            return False  # the puller can step aside there
        if count <= 0:
            break
        pusher_cell, puller_cell = puller_cell, ahead
    d = world.dist
    return d[puller, pusher_cell] < d[puller, puller_cell] and (
        d[pusher, pusher_cell] == 0 or d[pusher, puller_cell] < d[pusher, pusher_cell]
    )


@njit(cache=True)
def _swap_possible(world, scratch, stamp, pusher_cell, puller_cell):
    """Is there a side way along the corridor from puller_cell away from pusher_cell, where the two can swap?"""
    origin = pusher_cell
    for _ in range(world.num_targets.shape[0]):
        if puller_cell == origin:
            return False
        count, ahead = _open_ways(world, scratch, stamp, puller_cell, pusher_cell)
        if count >= 2:
            return True
        if count <= 0:
            return False
        pusher_cell, puller_cell = puller_cell, ahead
    return False


@njit(cache=True)
def _swap_partner(world, here_of, scratch, stamp, agent):
    """The agent `agent` must swap with (LaCAM*'s swap technique), or NOBODY: the undecided occupant of its best
    candidate when the two face each other in a corridor; or, clearing the way, a neighbour that needs to get
    past it."""
    here = np.int64(here_of[agent])
    best = scratch.candidates[agent, 0]
    other = _occupant(scratch, best, stamp)
    if (
        other != NOBODY
        and other != agent
        and scratch.next_cell[other] == UNSET
        and _swap_required(world, scratch, stamp, agent, other, here, best)
        and _swap_possible(world, scratch, stamp, best, here)
    ):
        return other
    if best != here:
        for k in range(1, world.num_targets[here]):
            u = world.targets[here, k]
            other = _occupant(scratch, u, stamp)
            if (
                other != NOBODY
                and u != best
                and _swap_required(world, scratch, stamp, other, agent, here, best)
                and _swap_possible(world, scratch, stamp, best, here)
            ):
                return other
    return NOBODY


@njit(cache=True, inline="always")
def _pull(here_of, scratch, stamp, rotations, agent):
    """The swap: `agent` took its first candidate; its partner, undecided, follows it into its cell."""
    partner = scratch.partner[agent]
    if partner == NOBODY or scratch.next_cell[partner] != UNSET:
        return
    here = np.int64(here_of[agent])
    if _claimed_by(scratch, here, stamp) != NOBODY:
        return
    if not rotations and _closes_cycle(here_of, scratch, stamp, partner, agent):
        return
    _claim(scratch, here, partner, stamp)


@njit(cache=True)
def _pibt(world, here_of, scratch, keys, stamp, rng, params, root):
    """PIBT's pick for `root` and those it pushes (explicit stack, as in `policies.pibt.pibt_step`); here_of is
    the node's configuration. Without `params.rotations` no pick may close a cycle of agents each moving into
    the next one's cell; with `params.swap`, an agent that must swap with another in a corridor backs away
    and pulls it along (`_swap_partner`). `keys` (n, 5): the learned order's key of each agent's actions, or
    (0, 5) for the distance order. False if `root` found no cell (then it stays, on a cell someone else
    claimed)."""
    cand, tie, stack, next_k, picked = scratch.candidates, scratch.tie, scratch.stack, scratch.next_k, scratch.next_cell
    learned = keys.shape[0] > 0
    top = 0
    stack[0] = root
    fresh = True  # the agent on top was just pushed: sort its candidates first
    child = -1  # -1: no child returned; 0: the child failed; 1: the child found a cell
    while top >= 0:
        agent = stack[top]
        here = np.int64(here_of[agent])
        count = world.num_targets[here]
        if fresh:  # own cell and free neighbours, one draw each, sorted on (distance or learned key, draw)
            for j in range(count):  # (learned: keys[agent] is sorted along, in place; read once per generation)
                cell = world.targets[here, j]
                key_d = keys[agent, j] if learned else float(world.dist[agent, cell])
                key_t = random_u64(rng)
                k = j
                while k > 0:
                    prev = cand[agent, k - 1]
                    prev_d = keys[agent, k - 1] if learned else float(world.dist[agent, prev])
                    if prev_d < key_d or (prev_d == key_d and tie[k - 1] < key_t):
                        break
                    cand[agent, k] = prev
                    if learned:
                        keys[agent, k] = prev_d
                    tie[k] = tie[k - 1]
                    k -= 1
                cand[agent, k] = cell
                if learned:
                    keys[agent, k] = key_d
                tie[k] = key_t
            next_k[agent] = 0
            fresh = False
            scratch.partner[agent] = NOBODY
            if params.swap:
                partner = _swap_partner(world, here_of, scratch, stamp, agent)
                scratch.partner[agent] = partner
                if partner != NOBODY:  # back away: the candidates from the worst up
                    for j in range(count // 2):
                        cand[agent, j], cand[agent, count - 1 - j] = cand[agent, count - 1 - j], cand[agent, j]
        if child == 1:  # the occupant it displaced found a cell: so has this agent
            if next_k[agent] == 0:
                _pull(here_of, scratch, stamp, params.rotations, agent)
            top -= 1
            continue
        if child == 0:  # the occupant could not move: try the next candidate
            next_k[agent] += 1
            child = -1
        pushed = False
        done = False
        while next_k[agent] < count:
            cell = cand[agent, next_k[agent]]
            if _claimed_by(scratch, cell, stamp) != NOBODY:  # vertex conflict
                next_k[agent] += 1
                continue
            other = _occupant(scratch, cell, stamp)
            if other != NOBODY and picked[other] == here:  # swap conflict
                next_k[agent] += 1
                continue
            if not params.rotations and other != agent and _closes_cycle(here_of, scratch, stamp, agent, other):
                next_k[agent] += 1
                continue
            _claim(scratch, cell, agent, stamp)
            if other != NOBODY and other != agent and picked[other] == UNSET:  # priority inheritance
                top += 1
                stack[top] = other
                fresh = True
                pushed = True
                break
            done = True
            break
        if pushed:
            continue
        if done:
            child = 1
            if next_k[agent] == 0:
                _pull(here_of, scratch, stamp, params.rotations, agent)
        else:  # no cell: it stays
            _claim(scratch, here, agent, stamp)
            child = 0
        top -= 1
    return child == 1


@njit(cache=True)
def _generate(world, tree, scratch, order, rng, node, constraint, params):
    """The configuration PIBT reaches from `node` under `constraint`, in scratch.next_cell; False if none.
    `order`: the `LearnedOrder` (empty weights: the distance order)."""
    counts = tree.counts
    counts[STAMP] += 1
    stamp = counts[STAMP]
    here_of = tree.config[node]
    n = here_of.shape[0]
    picked = scratch.next_cell
    for i in range(n):
        if here_of[i] == GONE:
            picked[i] = GONE
        else:
            picked[i] = UNSET
            scratch.now[here_of[i]] = i
            scratch.now_stamp[here_of[i]] = stamp
    keys = order.keys
    if order.weights.shape[0] > 0:  # the learned order scores every agent's moves in this configuration
        _learned_keys(world, order, here_of)
    c = constraint
    while tree.c_depth[c] > 0:  # the constrained agents' cells, no two the same
        cell = tree.c_cell[c]
        if _claimed_by(scratch, cell, stamp) != NOBODY:
            return False
        _claim(scratch, cell, tree.c_agent[c], stamp)
        c = tree.c_parent[c]
    c = constraint
    while tree.c_depth[c] > 0:  # and no two of them swapping (or, without rotations, in a cycle)
        agent = tree.c_agent[c]
        other = _occupant(scratch, tree.c_cell[c], stamp)
        if other != NOBODY and other != agent:
            if picked[other] == here_of[agent]:
                return False
            if not params.rotations and _closes_cycle(here_of, scratch, stamp, agent, other):
                return False
        c = tree.c_parent[c]
    for q in range(counts[ORDER_SIZE]):
        agent = scratch.order[q]
        if picked[agent] == UNSET and not _pibt(world, here_of, scratch, keys, stamp, rng, params, agent):
            return False
    if params.finish:
        for i in range(n):
            if picked[i] == world.goals[i]:
                picked[i] = GONE
    return True

"""The compiled search: one loop per tree kind over the four phases of an iteration, and the decision.

An iteration has four phases:

- SELECT: walk down from the root on a fresh copy of the root state, choosing each agent's (or the
  joint) action by UCT / PUCT or expanding an untried one, and applying each joint action the tree
  completes (with the env's rules) until a node is created or the state is terminal;
- COMPLETE (MAMCTS only): the agents below the new node's level, and the followers, get fill-policy
  actions and the joint step is applied (it counts as the first simulation step);
- EVALUATE: the leaf value, here the rollout return of the default policy;
- BACKUP: every node on the path gets the return of the joint step its incoming action belongs to,
  G_t = r_t + gamma * G_{t+1} (all agent levels of step t alike; discounting once per joint step).

`agents_iterations` / `joint_iterations` run phases `first..last` of `count` iterations. The
all-compiled search runs SELECT..BACKUP for every iteration in one call; with Python evaluators
(`hybrid.search`) they are called per phase, the evaluator running in between, and the state
between calls lives in `Scratch.info`.

Performance note: numba reference-counts every array passed to a function (also to an
inline="always" one), ~10 ns per array per call; a tree, a world and the scratch are ~50 arrays. So
the loops below unpack the tuples once and spell the selection rules out rather than calling a
helper per level or per child, and only a few calls (the transition, the fill policy, the rollout,
the backup) remain per iteration.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from envs.random import random_below, random_unit
from envs.rules import MOVES
from hybrid.mcts.rollouts import PolicyScratch, make_policy_scratch, policy_actions, rollout_return
from hybrid.mcts.sim import SimState, copy_state, simulate_step
from hybrid.mcts.tree import NO_NODE, ROOT, UNEXPANDED

SELECT, COMPLETE, EVALUATE, BACKUP = 0, 1, 2, 3  # the phases of an iteration
EXPANDED, TERMINAL = 0, 1  # how an iteration's walk ended
PATH_LEN, NUM_STEPS, LEAF, STATUS, FILLED = 0, 1, 2, 3, 4  # fields of Scratch.info
SIM_STEPS, ITERATIONS = 0, 1  # fields of Scratch.counters
JOINT_DRAWS = 8  # joint tree: fresh joint actions drawn before a node counts as fully expanded this visit


class Scratch(NamedTuple):
    """Per-iteration working memory of a search (sized for the tree's capacity)."""

    state: SimState  # the iteration's simulated state
    actions: np.ndarray  # (n,) int64, the joint action being assembled
    arrived: np.ndarray  # (n,) bool, out of step_agents
    hit: np.ndarray  # (n,) bool, out of update_subgoals
    path: np.ndarray  # (N + 1,) int64, nodes from the root down to the leaf
    rewards: np.ndarray  # (N + 2,) float64, reward of each simulated joint step of the tree walk (+ fill step)
    returns: np.ndarray  # (N + 3,) float64, G_t for each of those steps, the leaf value last
    info: np.ndarray  # (5,) int64, PATH_LEN, NUM_STEPS, LEAF, STATUS, FILLED of the current iteration
    counters: np.ndarray  # (2,) int64, SIM_STEPS (simulator joint steps), ITERATIONS (backed up)
    value: np.ndarray  # (1,) float64, the leaf value EVALUATE computed (when BACKUP runs in a later call)
    policy: PolicyScratch  # the default policies' working arrays


def make_scratch(num_agents: int, capacity: int, rows: int, cols: int, ranking: np.ndarray | None = None) -> Scratch:
    """Scratch for a tree of `capacity` nodes; `ranking`: PIBT's priority order of all agents (see rollouts)."""
    n = num_agents
    state = SimState(np.zeros((n, 2), np.int64), np.zeros(n, np.bool_), np.zeros((n, 2), np.int64),
                     np.zeros(1, np.int64))
    return Scratch(state, np.zeros(n, np.int64), np.zeros(n, np.bool_), np.zeros(n, np.bool_),
                   np.zeros(capacity + 1, np.int64), np.zeros(capacity + 2), np.zeros(capacity + 3),
                   np.zeros(5, np.int64), np.zeros(2, np.int64), np.zeros(1), make_policy_scratch(rows, cols, n, ranking))


@njit(cache=True, inline="always")
def _allowed_children(visits, available, widening_k, widening_alpha):
    """How many children a node visited `visits` times may have: all `available`, or progressively fewer."""
    if widening_alpha <= 0.0:
        return available
    return min(available, max(1, int(math.ceil(widening_k * visits ** widening_alpha))))


@njit(cache=True)
def _backup(visits, value_sum, stops, depth, bounds, path, rewards, returns, info, counters, value, gamma):
    """Credit every node on the iteration's path with the return of the joint step its action belongs to."""
    steps = info[NUM_STEPS]
    returns[steps] = value
    for t in range(steps - 1, -1, -1):
        returns[t] = rewards[t] + gamma * returns[t + 1]
    plen = info[PATH_LEN]
    lo, hi = bounds[0], bounds[1]
    for j in range(plen):
        node = path[j]
        credit = 0 if j == 0 else depth[path[j - 1]]
        visits[node] += 1
        value_sum[node] += returns[credit]
        if j > 0:
            mean = value_sum[node] / visits[node]
            lo = min(lo, mean)
            hi = max(hi, mean)
    bounds[0] = lo
    bounds[1] = hi
    stops[path[plen - 1]] += 1
    counters[ITERATIONS] += 1


@njit(cache=True)
def agents_iterations(tree, world, p, root, s, rng, ws, count, first, last, value_in):
    """Phases first..last of `count` MAMCTS iterations (see the module docstring).

    SELECT at a node: the agent of its level picks among the actions that stay on free cells (from its
    cell in this walk's state): with a prior, by PUCT over all of them (an unvisited edge has value 0, or
    the node's mean with `first_play`; the prior is the agent's row at the joint step's level-0
    node, `prior[anchor * n + agent]`);
    without, an untried one first (while progressive widening allows; the nearest to its goal first with
    `expand_order`, else uniformly), else by UCT V_j/k_j + C_p sqrt(2 ln k / k_j). An agent that has
    finished in this walk only waits. Ties go to the first action in action order.
    """
    st = s.state
    positions, active, step = st.positions, st.active, st.step
    actions, path, rewards, info = s.actions, s.path, s.rewards, s.info
    visits, value_sum, parent, action_of = tree.visits, tree.value_sum, tree.parent, tree.action
    depth, level, children, prior, bounds = tree.depth, tree.level, tree.children, tree.prior, tree.value_bounds
    agents, followers = tree.agents, tree.followers
    moves, num_moves, dist = world.moves, world.num_moves, world.dist
    n, m, nf = active.shape[0], agents.shape[0], followers.shape[0]
    for _ in range(count):
        if first <= SELECT:
            copy_state(root, st)
            for i in range(n):
                actions[i] = 0
            shift, scale = 0.0, 1.0
            if p.normalize_values and bounds[1] > bounds[0]:
                shift, scale = bounds[0], 1.0 / (bounds[1] - bounds[0])
            node = ROOT
            path[0] = ROOT
            plen, steps, status = 1, 0, TERMINAL
            anchor = ROOT  # the level-0 node of the current joint step: its prior rows hold this state's priors
            while step[0] < p.max_episode_steps:
                lvl = level[node]
                if lvl == 0:
                    anchor = node
                    anyone = False
                    for i in range(n):
                        anyone = anyone or active[i]
                    if not anyone:
                        break
                agent = agents[lvl]
                expand, a = False, 0
                if not active[agent]:  # finished in this simulated future: it only waits
                    expand = children[node, 0] == UNEXPANDED
                else:
                    r, c = positions[agent, 0], positions[agent, 1]
                    nvalid = num_moves[r, c]
                    if p.use_prior:
                        root_k = math.sqrt(max(visits[node], 1))
                        unvisited = 0.0  # first-play value: 0, or the node's own mean with first_play
                        if p.first_play and visits[node] > 0:
                            unvisited = (value_sum[node] / visits[node] - shift) * scale
                        best = -np.inf
                        for j in range(nvalid):
                            b = moves[r, c, j]
                            ch = children[node, b]
                            q, n_b = unvisited, 0
                            if ch != UNEXPANDED:
                                q, n_b = (value_sum[ch] / visits[ch] - shift) * scale, visits[ch]
                            score = q + p.c_p * prior[anchor * n + agent, b] * root_k / (1 + n_b)
                            if score > best:
                                best, a = score, b
                        expand = children[node, a] == UNEXPANDED
                    else:
                        nchild = 0
                        for j in range(nvalid):
                            if children[node, moves[r, c, j]] != UNEXPANDED:
                                nchild += 1
                        if nchild < _allowed_children(visits[node], nvalid, p.widening_k, p.widening_alpha):
                            expand = True
                            # an untried action: the nearest to the goal (random among equals), or uniform
                            best_d = np.iinfo(np.int64).max
                            ties = 0
                            for j in range(nvalid):
                                b = moves[r, c, j]
                                if children[node, b] == UNEXPANDED:
                                    d = dist[agent, r + MOVES[b, 0], c + MOVES[b, 1]] if p.expand_order else 0
                                    if d < best_d:
                                        best_d, ties = d, 1
                                    elif d == best_d:
                                        ties += 1
                            k = 0 if ties == 1 else random_below(rng, ties)
                            for j in range(nvalid):
                                b = moves[r, c, j]
                                if children[node, b] == UNEXPANDED:
                                    d = dist[agent, r + MOVES[b, 0], c + MOVES[b, 1]] if p.expand_order else 0
                                    if d == best_d:
                                        if k == 0:
                                            a = b
                                            break
                                        k -= 1
                        else:
                            log_k = math.log(visits[node])
                            best = -np.inf
                            for j in range(nvalid):
                                b = moves[r, c, j]
                                ch = children[node, b]
                                if ch != UNEXPANDED:
                                    score = ((value_sum[ch] / visits[ch] - shift) * scale
                                             + p.c_p * math.sqrt(2.0 * log_k / visits[ch]))
                                    if score > best:
                                        best, a = score, b
                if expand:
                    child = tree.num_nodes[0]
                    tree.num_nodes[0] = child + 1
                    parent[child] = node
                    action_of[child] = a
                    children[node, a] = child
                    level[child] = 0 if lvl == m - 1 else lvl + 1
                    depth[child] = depth[node] + 1 if lvl == m - 1 else depth[node]
                    visits[child] = 0
                    value_sum[child] = 0.0
                    tree.stops[child] = 0
                    for b in range(5):
                        children[child, b] = UNEXPANDED
                else:
                    child = children[node, a]
                actions[agent] = a
                path[plen] = child
                plen += 1
                if lvl == m - 1:
                    if nf > 0:
                        policy_actions(p.fill_policy, world, positions, active, followers, 0, nf, world.nobody,
                                       p.epsilon, rng, s.policy, actions)
                    rewards[steps] = simulate_step(world, p, st, actions, rng, ws, s.arrived, s.hit, s.counters)
                    steps += 1
                node = child
                if expand:
                    status = EXPANDED
                    break
            info[PATH_LEN] = plen
            info[NUM_STEPS] = steps
            info[LEAF] = node
            info[STATUS] = status
            info[FILLED] = 0
            if last == SELECT:
                return
        if first <= COMPLETE:
            lvl = level[info[LEAF]]
            if info[STATUS] == EXPANDED and lvl != 0:
                policy_actions(p.fill_policy, world, positions, active, agents, lvl, m, followers, p.epsilon, rng,
                               s.policy, actions)
                rewards[info[NUM_STEPS]] = simulate_step(world, p, st, actions, rng, ws, s.arrived, s.hit, s.counters)
                info[NUM_STEPS] += 1
                info[FILLED] = 1
            if last == COMPLETE:
                return
        value = value_in
        if first <= EVALUATE:
            value = 0.0
            if info[STATUS] == EXPANDED:
                value = rollout_return(p.rollout_policy, world, p, st, p.rollout_depth - info[FILLED], rng, ws,
                                       s.policy, actions, s.arrived, s.hit, s.counters)
            if last == EVALUATE:
                s.value[0] = value
                return
        _backup(visits, value_sum, tree.stops, depth, bounds, path, rewards, s.returns, info, s.counters, value,
                p.gamma)
        first = SELECT


# --- leaf batches for Python evaluators (agents tree) -----------------------------------------------------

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
    return Slots(np.zeros((size, capacity + 1), np.int64), np.zeros((size, capacity + 2)), np.zeros((size, 5), np.int64),
                 np.zeros((size, n, 2), np.int64), np.zeros((size, n), np.bool_), np.zeros((size, n, 2), np.int64),
                 np.zeros(size, np.int64), np.full(size, NO_NODE, np.int64), np.zeros(1, np.int64))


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
        agents_iterations(tree, world, p, root, s, rng, ws, 1, SELECT, COMPLETE, 0.0)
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
                agents_iterations(tree, world, p, root, s, rng, ws, 1, BACKUP, BACKUP, 0.0)
        else:
            agents_iterations(tree, world, p, root, s, rng, ws, 1, EVALUATE, BACKUP, 0.0)
    slots.filled[0] = k
    return done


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
            _backup(tree.visits, tree.value_sum, tree.stops, tree.depth, tree.value_bounds, path, slots.rewards[k],
                    s.returns, info, s.counters, values[k], gamma)
    slots.filled[0] = 0


# --- joint tree (Joint MCTS) ---------------------------------------------------------------------------

@njit(cache=True, inline="always")
def joint_key(actions):
    """FNV-1a hash of a joint action (n,) of codes 0..4."""
    h = np.uint64(14695981039346656037)
    for i in range(actions.shape[0]):
        h = (h ^ np.uint64(actions[i])) * np.uint64(1099511628211)
    return h


@njit(cache=True)
def _prior_actions(prior, node, world, st, rng, actions):
    """Every active agent's action drawn from its prior row at `node` (rows node * n + i), over valid actions."""
    n = actions.shape[0]
    for i in range(n):
        actions[i] = 0
        if not st.active[i]:
            continue
        r, c = st.positions[i, 0], st.positions[i, 1]
        nvalid = world.num_moves[r, c]
        total = 0.0
        for j in range(nvalid):
            total += prior[node * n + i, world.moves[r, c, j]]
        u = random_unit(rng) * total
        for j in range(nvalid):
            a = world.moves[r, c, j]
            actions[i] = a
            u -= prior[node * n + i, a]
            if u < 0.0:
                break


@njit(cache=True)
def joint_iterations(tree, world, p, root, s, rng, ws, count, first, last, value_in):
    """Phases first..last of `count` Joint MCTS iterations (COMPLETE does nothing: the tree decides every agent).

    SELECT at a node: while it has fewer children than the joint actions of non-obstacle moves here (or
    than progressive widening allows), draw a fresh joint action from the fill policy (or the prior),
    up to JOINT_DRAWS tries, and expand it; else choose a child by UCT (ties: the newest child).
    """
    st = s.state
    positions, active, step = st.positions, st.active, st.step
    actions, path, rewards, info = s.actions, s.path, s.rewards, s.info
    visits, value_sum, bounds = tree.visits, tree.value_sum, tree.value_bounds
    first_child, next_sibling, joint_action, keys = tree.first_child, tree.next_sibling, tree.joint_action, tree.joint_key
    num_moves = world.num_moves
    n = active.shape[0]
    for _ in range(count):
        if first <= SELECT:
            copy_state(root, st)
            shift, scale = 0.0, 1.0
            if p.normalize_values and bounds[1] > bounds[0]:
                shift, scale = bounds[0], 1.0 / (bounds[1] - bounds[0])
            node = ROOT
            path[0] = ROOT
            plen, steps, status = 1, 0, TERMINAL
            while step[0] < p.max_episode_steps:
                available = 1.0  # joint actions of non-obstacle moves here (a float: it is 5^n at worst)
                anyone = False
                for i in range(n):
                    if active[i]:
                        anyone = True
                        available *= num_moves[positions[i, 0], positions[i, 1]]
                if not anyone:
                    break
                allowed = _allowed_children(float(visits[node]), available, p.widening_k, p.widening_alpha)
                nchild = 0
                if allowed < visits.shape[0]:  # else no node can have that many children: skip the count
                    c = first_child[node]
                    while c != NO_NODE:
                        nchild += 1
                        c = next_sibling[c]
                child, expand = NO_NODE, False
                if nchild < allowed:
                    for _draw in range(JOINT_DRAWS):
                        if p.use_prior:
                            _prior_actions(tree.prior, node, world, st, rng, actions)
                        else:
                            policy_actions(p.fill_policy, world, positions, active, world.index, 0, n, world.nobody,
                                           p.epsilon, rng, s.policy, actions)
                        key = joint_key(actions)
                        dup = False
                        c = first_child[node]
                        while c != NO_NODE and not dup:
                            if keys[c] == key:
                                dup = True
                                for i in range(n):
                                    if joint_action[c, i] != actions[i]:
                                        dup = False
                                        break
                            c = next_sibling[c]
                        if not dup:
                            child = tree.num_nodes[0]
                            tree.num_nodes[0] = child + 1
                            tree.parent[child] = node
                            tree.depth[child] = tree.depth[node] + 1
                            tree.level[child] = 0
                            visits[child] = 0
                            value_sum[child] = 0.0
                            tree.stops[child] = 0
                            for i in range(n):
                                joint_action[child, i] = actions[i]
                            keys[child] = key
                            first_child[child] = NO_NODE
                            next_sibling[child] = first_child[node]
                            first_child[node] = child
                            expand = True
                            break
                if child == NO_NODE:  # UCT among the joint actions drawn so far
                    log_k = math.log(visits[node])
                    best = -np.inf
                    c = first_child[node]
                    while c != NO_NODE:
                        score = (value_sum[c] / visits[c] - shift) * scale + p.c_p * math.sqrt(2.0 * log_k / visits[c])
                        if score > best:
                            best, child = score, c
                        c = next_sibling[c]
                    for i in range(n):
                        actions[i] = joint_action[child, i]
                rewards[steps] = simulate_step(world, p, st, actions, rng, ws, s.arrived, s.hit, s.counters)
                steps += 1
                path[plen] = child
                plen += 1
                node = child
                if expand:
                    status = EXPANDED
                    break
            info[PATH_LEN] = plen
            info[NUM_STEPS] = steps
            info[LEAF] = node
            info[STATUS] = status
            info[FILLED] = 0
        if last <= COMPLETE:
            return
        value = value_in
        if first <= EVALUATE:
            value = 0.0
            if info[STATUS] == EXPANDED:
                value = rollout_return(p.rollout_policy, world, p, st, p.rollout_depth, rng, ws, s.policy, actions,
                                       s.arrived, s.hit, s.counters)
            if last == EVALUATE:
                s.value[0] = value
                return
        _backup(visits, value_sum, tree.stops, tree.depth, bounds, path, rewards, s.returns, info, s.counters, value,
                p.gamma)
        first = SELECT


# --- the decision ------------------------------------------------------------------------------------------

@njit(cache=True)
def agents_decide(tree, world, p, root, rng, ps, actions, decided, counts):
    """Follow the most visited chain from the root through the agent levels of the first joint step (ties:
    higher mean, then lower action); the agents below its end, and the followers, get fill-policy actions.
    Writes `actions` (n,), `decided` (n,) and `counts` (n, 5) (children's visits at each agent's level);
    returns the node the chain reaches after the last level (the next root for tree reuse) or NO_NODE."""
    actions[:] = 0
    decided[:] = False
    counts[:, :] = 0
    m = tree.agents.shape[0]
    node, lvl = ROOT, 0
    while lvl < m:
        agent = tree.agents[lvl]
        best, best_a, best_v, best_q = NO_NODE, 0, -1, -np.inf
        for a in range(5):
            ch = tree.children[node, a]
            if ch == UNEXPANDED:
                continue
            counts[agent, a] = tree.visits[ch]
            q = tree.value_sum[ch] / tree.visits[ch]
            if tree.visits[ch] > best_v or (tree.visits[ch] == best_v and q > best_q):
                best, best_a, best_v, best_q = ch, a, tree.visits[ch], q
        if best == NO_NODE:
            break
        actions[agent] = best_a
        decided[agent] = True
        node = best
        lvl += 1
    policy_actions(p.fill_policy, world, root.positions, root.active, tree.agents, lvl, m, tree.followers,
                   p.epsilon, rng, ps, actions)
    return node if lvl == m else NO_NODE


@njit(cache=True)
def joint_decide(tree, root, actions, decided, counts):
    """The root's most visited joint action (ties: higher mean, then the older node); `counts` (n, 5) are the
    root visits of each agent's actions (marginals). Returns the chosen child (the next root) or NO_NODE."""
    actions[:] = 0
    decided[:] = False
    counts[:, :] = 0
    n = actions.shape[0]
    best, best_v, best_q = NO_NODE, -1, -np.inf
    c = tree.first_child[ROOT]
    while c != NO_NODE:
        v = tree.visits[c]
        q = tree.value_sum[c] / v
        for i in range(n):
            if root.active[i]:
                counts[i, tree.joint_action[c, i]] += v
        if v > best_v or (v == best_v and (q > best_q or (q == best_q and c < best))):
            best, best_v, best_q = c, v, q
        c = tree.next_sibling[c]
    if best != NO_NODE:
        for i in range(n):
            if root.active[i]:
                actions[i] = tree.joint_action[best, i]
                decided[i] = True
    return best

"""The compiled search: one iteration loop for both tree kinds and its steps as named helpers (the decision that
ends a search: `hybrid.mcts.decision`).

An iteration has four steps (mctx's simulate / expand / backward, with the env's rules in the walk):

- SELECT (`_agents_walk`, `_joint_walk`): walk down from the root on a fresh copy of the root state,
  choosing each agent's action (PUCT `_puct_score`, UCT `_uct_score`, or an untried one,
  `_untried_action`) or the joint action (`_draw_new_joint`, `_uct_child`), creating the node the walk
  ends at (`_expand_agent`, `_expand_joint`) and applying each joint action the tree completes
  (`sim.step_reward`, with the env's rules) until a node is created or the state is terminal;
- COMPLETE (the end of `_agents_walk`, MAMCTS only): the agents below the new node's level, and the
  followers, get fill-policy actions and the joint step is applied (it counts as the first simulation step);
- EVALUATE (`_evaluate`): the leaf value, here the rollout return of the default policy;
- BACKUP (`_backup`): every node on the path gets the return of the joint step its incoming action
  belongs to, G_t = r_t + gamma * G_{t+1} (all agent levels of step t alike; discounting once per joint step).

`run_iterations` is that loop, `count` times, in the kernel of the tree's kind (`AGENT_ITERATIONS`,
`JOINT_ITERATIONS`: the same loop around the kind's walk, so a search compiles only the walk it uses), each in
two variants, without and with the learned policies' code (`_variants`). With Python evaluators
(`hybrid.mcts.search`) the steps are called one by one instead (`select_leaf` = the walk, `evaluate_leaf`,
`backup_leaf`; `hybrid.mcts.batches.agents_collect` gathers a batch of walks), the evaluator running in between;
the state between calls lives in `Scratch.info`.

Compile time (a first run's cost: numba compiles each kernel on first use) grows with every inlined copy of a
helper, since each copy is typed, lowered and optimised again: the walk fills the agents the tree did not decide
at one call site of `policy_actions` (the followers after the last level and COMPLETE's agents below a new node
alike), which cut a quarter of the agents kernels' compile time.

Performance note: numba reference-counts every array handed to a helper, inlined (`inline="always"`)
or not, the arrays inside a NamedTuple argument included: ~10 ns per array per call, and a tree, a
world and the scratch are ~60 arrays. (A tiny helper's counts can be pruned by LLVM; in these loops they
are not: handing the tuples to separate SELECT, COMPLETE, EVALUATE and BACKUP helpers made
subgoal_mamcts ~15 % slower.) So the helpers are sized by how often they run: per child only scalar
helpers (`_scaled`, `_puct_score`, `_uct_score`, `_allowed_children`); per level or joint step, helpers
of a few arrays (`_any_active`, `_count_children`, `_joint_actions_available`, `_uct_child`); the
walk (`_agents_walk`, `_joint_walk`) once per iteration, unpacking the arrays it uses once; once per
expansion the node-creating helpers; EVALUATE and BACKUP are spelled out in `run_iterations` on arrays
unpacked once per call. The transition is `sim.step_reward`, which takes the three world tables it reads
rather than the SimWorld's 11 arrays.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from envs.random import random_below, random_unit
from envs.rules import MOVES
from hybrid.mcts.rollouts import PolicyScratch, make_policy_scratch, policy_actions, rollout_return, uses_learned
from hybrid.mcts.sim import SimState, copy_state, step_reward
from hybrid.mcts.tree import NO_NODE, ROOT, UNEXPANDED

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
    policy: PolicyScratch  # the default policies' working arrays


def make_scratch(
    num_agents: int,
    capacity: int,
    rows: int,
    cols: int,
    ranking: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> Scratch:
    """Scratch for a tree of `capacity` nodes; `ranking`: PIBT's priority order of all agents, `weights` the
    "linear" policy's (see rollouts)."""
    n = num_agents
    state = SimState(
        np.zeros((n, 2), np.int64), np.zeros(n, np.bool_), np.zeros((n, 2), np.int64), np.zeros(1, np.int64)
    )
    return Scratch(
        state,
        np.zeros(n, np.int64),
        np.zeros(n, np.bool_),
        np.zeros(n, np.bool_),
        np.zeros(capacity + 1, np.int64),
        np.zeros(capacity + 2),
        np.zeros(capacity + 3),
        np.zeros(5, np.int64),
        np.zeros(2, np.int64),
        make_policy_scratch(rows, cols, n, ranking, weights),
    )


@njit(cache=True, inline="always")
def _allowed_children(visits, available, widening_k, widening_alpha):
    """How many children a node visited `visits` times may have: all `available`, or progressively fewer."""
    if widening_alpha <= 0.0:
        return available
    return min(available, max(1, int(math.ceil(widening_k * visits**widening_alpha))))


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


@njit(cache=True, inline="always")
def _backup_walk(tree, s, value, gamma):
    """BACKUP: credit the path of the walk in `s` with `value` as its leaf value."""
    _backup(
        tree.visits,
        tree.value_sum,
        tree.stops,
        tree.depth,
        tree.value_bounds,
        s.path,
        s.rewards,
        s.returns,
        s.info,
        s.counters,
        value,
        gamma,
    )


# --- the walk, both tree kinds -----------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _value_scale(p, bounds):
    """(shift, scale) of the node values in the selection score: min-max normalisation with
    `p.normalize_values` once two means differ (bounds (2,): min, max), else (0, 1)."""
    if p.normalize_values and bounds[1] > bounds[0]:
        return bounds[0], 1.0 / (bounds[1] - bounds[0])
    return 0.0, 1.0


@njit(cache=True, inline="always")
def _any_active(active):
    """Whether any agent of `active` (n,) is still active."""
    for i in range(active.shape[0]):
        if active[i]:
            return True
    return False


@njit(cache=True, inline="always")
def _end_walk(info, plen, steps, leaf, status, filled):
    """Record how the walk ended in `info` (5,): `filled` 1 when its last joint step was completed by the fill policy
    (the rollout's first step)."""
    info[PATH_LEN] = plen
    info[NUM_STEPS] = steps
    info[LEAF] = leaf
    info[STATUS] = status
    info[FILLED] = filled


@njit(cache=True, inline="always")
def _scaled(mean, shift, scale):
    """A node's mean value as the selection score sees it (min-max normalised with shift, scale)."""
    return (mean - shift) * scale


@njit(cache=True, inline="always")
def _puct_score(q, prior, root_k, child_visits, c_p):
    """PUCT's Q + C_p P sqrt(k) / (1 + k_j) of one edge (root_k = sqrt(k))."""
    return q + c_p * prior * root_k / (1 + child_visits)


@njit(cache=True, inline="always")
def _uct_score(q, log_k, child_visits, c_p):
    """UCT's V_j/k_j + C_p sqrt(2 ln k / k_j) of one child (q = its scaled mean, log_k = ln k)."""
    return q + c_p * math.sqrt(2.0 * log_k / child_visits)


# --- agents tree (MAMCTS): one agent's choice per level ----------------------------------------------------


@njit(cache=True, inline="always")
def _untried_action(children, moves, num_moves, dist, node, agent, r, c, nearest, rng):
    """An untried action valid at (r, c) (`world.moves`, `num_moves`): with `nearest` (expand_order
    "heuristic") the nearest to the agent's goal by `dist` (random among equals), else uniformly (one draw
    when there is a choice)."""
    nvalid = num_moves[r, c]
    best_d = np.iinfo(np.int64).max
    ties = 0
    for j in range(nvalid):
        b = moves[r, c, j]
        if children[node, b] == UNEXPANDED:
            d = dist[agent, r + MOVES[b, 0], c + MOVES[b, 1]] if nearest else 0
            if d < best_d:
                best_d, ties = d, 1
            elif d == best_d:
                ties += 1
    k = 0 if ties == 1 else random_below(rng, ties)
    for j in range(nvalid):
        b = moves[r, c, j]
        if children[node, b] == UNEXPANDED:
            d = dist[agent, r + MOVES[b, 0], c + MOVES[b, 1]] if nearest else 0
            if d == best_d:
                if k == 0:
                    return b
                k -= 1
    return 0


@njit(cache=True, inline="always")
def _expand_agent(tree, node, a, last_level):
    """EXPAND: a new child of `node` by action `a` (the next level, or level 0 of the next joint step after
    the `last_level`); returns it."""
    child = tree.num_nodes[0]
    tree.num_nodes[0] = child + 1
    tree.parent[child] = node
    tree.action[child] = a
    tree.children[node, a] = child
    tree.level[child] = 0 if last_level else tree.level[node] + 1
    tree.depth[child] = tree.depth[node] + 1 if last_level else tree.depth[node]
    tree.visits[child] = 0
    tree.value_sum[child] = 0.0
    tree.stops[child] = 0
    for b in range(5):
        tree.children[child, b] = UNEXPANDED
    return child


@njit(cache=True, inline="always")
def _agents_walk(tree, world, p, root, s, rng, ws, learned):
    """SELECT and COMPLETE in the agents tree. SELECT: at each level its agent picks among the actions that
    stay on free cells (from its cell in this walk's state): with a prior by PUCT over all of them (an
    unvisited edge's Q is 0, or the node's mean with `p.first_play`; P is the agent's row at the joint
    step's level-0 node, `prior[anchor * n + agent]`); without, an untried one first while progressive widening allows
    (`_untried_action`), else by UCT. Ties go to the first action in action order. An agent that has
    finished in this walk only waits. After the last level the followers get fill-policy actions and the
    joint step is applied. COMPLETE: a walk that created a node below level 0 fills the agents below it (and
    the followers) by the fill policy and applies that joint step (FILLED: the rollout's first step). `learned`:
    the kernel's variant (see `uses_learned`).
    (The per-level loop is spelled out with its arrays unpacked once: see the performance note.)"""
    st, actions, path, rewards = s.state, s.actions, s.path, s.rewards
    positions, active, step = st.positions, st.active, st.step
    visits, value_sum, children, prior = tree.visits, tree.value_sum, tree.children, tree.prior
    level, agents, followers = tree.level, tree.agents, tree.followers
    moves, num_moves = world.moves, world.num_moves
    copy_state(root, st)
    for i in range(actions.shape[0]):
        actions[i] = 0
    shift, scale = _value_scale(p, tree.value_bounds)
    n, m, nf = active.shape[0], agents.shape[0], followers.shape[0]
    node = ROOT
    path[0] = ROOT
    plen, steps, status, filled = 1, 0, TERMINAL, 0
    anchor = ROOT  # the level-0 node of the current joint step: its prior rows hold this state's priors
    while step[0] < p.max_episode_steps:
        lvl = level[node]
        if lvl == 0:
            anchor = node
            if not _any_active(active):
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
                    unvisited = _scaled(value_sum[node] / visits[node], shift, scale)
                best = -np.inf
                for j in range(nvalid):
                    b = moves[r, c, j]
                    ch = children[node, b]
                    q, n_b = unvisited, 0
                    if ch != UNEXPANDED:
                        q, n_b = _scaled(value_sum[ch] / visits[ch], shift, scale), visits[ch]
                    score = _puct_score(q, prior[anchor * n + agent, b], root_k, n_b, p.c_p)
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
                    a = _untried_action(children, moves, num_moves, world.dist, node, agent, r, c, p.expand_order, rng)
                else:
                    log_k = math.log(visits[node])
                    best = -np.inf
                    for j in range(nvalid):
                        b = moves[r, c, j]
                        ch = children[node, b]
                        if ch != UNEXPANDED:
                            score = _uct_score(
                                _scaled(value_sum[ch] / visits[ch], shift, scale), log_k, visits[ch], p.c_p
                            )
                            if score > best:
                                best, a = score, b
        last_level = lvl == m - 1
        child = _expand_agent(tree, node, a, last_level) if expand else children[node, a]
        actions[agent] = a
        path[plen] = child
        plen += 1
        node = child
        complete = expand and not last_level  # COMPLETE: the agents below the new node, then the followers
        if last_level or complete:  # one fill site for both (each inlined copy of the policies costs compile time)
            listed, first, extra = (agents, lvl + 1, followers) if complete else (followers, 0, world.nobody)
            policy_actions(
                p.fill_policy,
                world,
                positions,
                active,
                listed,
                first,
                m if complete else nf,
                extra,
                p.epsilon,
                rng,
                s.policy,
                actions,
                learned,
            )
            rewards[steps] = step_reward(
                world.free, world.goals, world.subgoal_cells, p, st, actions, rng, ws, s.arrived, s.hit, s.counters
            )
            steps += 1
        if expand:
            status = EXPANDED
            filled = 1 if complete else 0
            break
    _end_walk(s.info, plen, steps, node, status, filled)


# --- joint tree (Joint MCTS): one joint action per node ------------------------------------------------------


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


@njit(cache=True, inline="always")
def _joint_actions_available(num_moves, positions, active):
    """How many joint actions of non-obstacle moves the active agents have (a float: 5^n at worst)."""
    available = 1.0
    for i in range(active.shape[0]):
        if active[i]:
            available *= num_moves[positions[i, 0], positions[i, 1]]
    return available


@njit(cache=True, inline="always")
def _count_children(first_child, next_sibling, node):
    """How many children `node` has (the length of its child list)."""
    count = 0
    c = first_child[node]
    while c != NO_NODE:
        count += 1
        c = next_sibling[c]
    return count


@njit(cache=True, inline="always")
def _has_child(tree, node, actions, key):
    """Whether `node` has a child by the joint action `actions` (n,) of hash `key`."""
    c = tree.first_child[node]
    while c != NO_NODE:
        if tree.joint_key[c] == key:
            same = True
            for i in range(actions.shape[0]):
                if tree.joint_action[c, i] != actions[i]:
                    same = False
                    break
            if same:
                return True
        c = tree.next_sibling[c]
    return False


@njit(cache=True, inline="always")
def _expand_joint(tree, node, actions, key):
    """EXPAND: a new child of `node` by the joint action `actions` (n,) of hash `key`, at the head of its
    child list; returns it."""
    child = tree.num_nodes[0]
    tree.num_nodes[0] = child + 1
    tree.parent[child] = node
    tree.depth[child] = tree.depth[node] + 1
    tree.level[child] = 0
    tree.visits[child] = 0
    tree.value_sum[child] = 0.0
    tree.stops[child] = 0
    for i in range(actions.shape[0]):
        tree.joint_action[child, i] = actions[i]
    tree.joint_key[child] = key
    tree.first_child[child] = NO_NODE
    tree.next_sibling[child] = tree.first_child[node]
    tree.first_child[node] = child
    return child


@njit(cache=True, inline="always")
def _draw_new_joint(tree, world, p, node, s, rng, learned):
    """Up to JOINT_DRAWS joint actions drawn into `s.actions` from the prior (or the fill policy) until one is
    not yet a child of `node`; that one is expanded and returned, else NO_NODE."""
    st, actions = s.state, s.actions
    n = actions.shape[0]
    for _draw in range(JOINT_DRAWS):
        if p.use_prior:
            _prior_actions(tree.prior, node, world, st, rng, actions)
        else:
            policy_actions(
                p.fill_policy,
                world,
                st.positions,
                st.active,
                world.everyone,
                0,
                n,
                world.nobody,
                p.epsilon,
                rng,
                s.policy,
                actions,
                learned,
            )
        key = joint_key(actions)
        if not _has_child(tree, node, actions, key):
            return _expand_joint(tree, node, actions, key)
    return NO_NODE


@njit(cache=True, inline="always")
def _uct_child(visits, value_sum, first_child, next_sibling, node, c_p, shift, scale):
    """The child of `node` with the best UCT score (ties: the newest child)."""
    log_k = math.log(visits[node])
    best, child = -np.inf, NO_NODE
    c = first_child[node]
    while c != NO_NODE:
        score = _uct_score(_scaled(value_sum[c] / visits[c], shift, scale), log_k, visits[c], c_p)
        if score > best:
            best, child = score, c
        c = next_sibling[c]
    return child


@njit(cache=True, inline="always")
def _joint_walk(tree, world, p, root, s, rng, ws, learned):
    """SELECT in the joint tree (it has no COMPLETE: the tree decides every agent). At a node: while it has
    fewer children than the joint actions of non-obstacle moves here (or than progressive widening
    allows), a fresh joint action is drawn and expanded (`_draw_new_joint`); else (or when every draw
    was a duplicate) UCT chooses a child. Each joint action is applied at once."""
    st, actions, path, rewards = s.state, s.actions, s.path, s.rewards
    positions, active, step = st.positions, st.active, st.step
    visits, value_sum, first_child, next_sibling = tree.visits, tree.value_sum, tree.first_child, tree.next_sibling
    joint_action, num_moves = tree.joint_action, world.num_moves
    n = active.shape[0]
    copy_state(root, st)
    shift, scale = _value_scale(p, tree.value_bounds)
    node = ROOT
    path[0] = ROOT
    plen, steps, status = 1, 0, TERMINAL
    while step[0] < p.max_episode_steps:
        if not _any_active(active):
            break
        allowed = _allowed_children(
            float(visits[node]), _joint_actions_available(num_moves, positions, active), p.widening_k, p.widening_alpha
        )
        nchild = 0
        if allowed < visits.shape[0]:  # else no node can have that many children: skip the count
            nchild = _count_children(first_child, next_sibling, node)
        child, expand = NO_NODE, False
        if nchild < allowed:
            child = _draw_new_joint(tree, world, p, node, s, rng, learned)
            expand = child != NO_NODE
        if child == NO_NODE:  # UCT among the joint actions drawn so far
            child = _uct_child(visits, value_sum, first_child, next_sibling, node, p.c_p, shift, scale)
            for i in range(n):
                actions[i] = joint_action[child, i]
        rewards[steps] = step_reward(
            world.free, world.goals, world.subgoal_cells, p, st, actions, rng, ws, s.arrived, s.hit, s.counters
        )
        steps += 1
        path[plen] = child
        plen += 1
        node = child
        if expand:
            status = EXPANDED
            break
    _end_walk(s.info, plen, steps, node, status, 0)


# --- one iteration, both tree kinds ------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _walk(tree, world, p, root, s, rng, ws, learned):
    """SELECT (and COMPLETE) of the tree's kind: `_joint_walk` or `_agents_walk`."""
    if tree.first_child.shape[0] > 0:
        _joint_walk(tree, world, p, root, s, rng, ws, learned)
    else:
        _agents_walk(tree, world, p, root, s, rng, ws, learned)


@njit(cache=True, inline="always")
def _evaluate(world, p, s, rng, ws, learned):
    """EVALUATE: the leaf value of the walk in `s`, the default policy's rollout return over the rollout depth
    left (0 for a walk that ended in a terminal state)."""
    if s.info[STATUS] != EXPANDED:
        return 0.0
    return rollout_return(
        p.rollout_policy,
        world,
        p,
        s.state,
        p.rollout_depth - s.info[FILLED],
        rng,
        ws,
        s.policy,
        s.actions,
        s.arrived,
        s.hit,
        s.counters,
        learned,
    )


# Every kernel that runs a default policy is compiled in two variants, built by a `_make_*(learned)` below: with
# `learned` False the learned policies' branches (`rollouts.LEARNED_CODES`) are pruned from its code (numba takes
# the closure's constant as a compile-time one), True keeps them. `uses_learned(p)` picks the variant, so the
# presets without a learned policy (every paper preset, the README's) never compile the linear policy's code, and
# their kernels compile about a fifth faster. numba caches each variant apart (its index key hashes the closure).


def _variants(make):
    """(variant without the learned policies, variant with them) of the kernel `make(learned)` builds."""
    return make(False), make(True)


# EVALUATE and BACKUP are spelled out on arrays unpacked once in both iteration kernels, rather than through
# `_evaluate` / `_backup_walk` (see the performance note).


def _make_agent_iterations(learned):
    @njit(cache=True)
    def run_agent_iterations(tree, world, p, root, s, rng, ws, count):
        """`run_iterations` in the agents tree (MAMCTS)."""
        st, info = s.state, s.info
        visits, value_sum, stops, depth = tree.visits, tree.value_sum, tree.stops, tree.depth
        bounds = tree.value_bounds
        for _ in range(count):
            _agents_walk(tree, world, p, root, s, rng, ws, learned)
            value = 0.0
            if info[STATUS] == EXPANDED:
                value = rollout_return(
                    p.rollout_policy,
                    world,
                    p,
                    st,
                    p.rollout_depth - info[FILLED],
                    rng,
                    ws,
                    s.policy,
                    s.actions,
                    s.arrived,
                    s.hit,
                    s.counters,
                    learned,
                )
            _backup(
                visits, value_sum, stops, depth, bounds, s.path, s.rewards, s.returns, info, s.counters, value, p.gamma
            )

    return run_agent_iterations


def _make_joint_iterations(learned):
    @njit(cache=True)
    def run_joint_iterations(tree, world, p, root, s, rng, ws, count):
        """`run_iterations` in the joint tree (Joint MCTS): `run_agent_iterations` with the joint walk."""
        st, info = s.state, s.info
        visits, value_sum, stops, depth = tree.visits, tree.value_sum, tree.stops, tree.depth
        bounds = tree.value_bounds
        for _ in range(count):
            _joint_walk(tree, world, p, root, s, rng, ws, learned)
            value = 0.0
            if info[STATUS] == EXPANDED:
                value = rollout_return(
                    p.rollout_policy,
                    world,
                    p,
                    st,
                    p.rollout_depth - info[FILLED],
                    rng,
                    ws,
                    s.policy,
                    s.actions,
                    s.arrived,
                    s.hit,
                    s.counters,
                    learned,
                )
            _backup(
                visits, value_sum, stops, depth, bounds, s.path, s.rewards, s.returns, info, s.counters, value, p.gamma
            )

    return run_joint_iterations


AGENT_ITERATIONS = _variants(_make_agent_iterations)
JOINT_ITERATIONS = _variants(_make_joint_iterations)


def run_iterations(tree, world, p, root, s, rng, ws, count):
    """`count` iterations with the compiled parts: the walk (SELECT, COMPLETE), EVALUATE (the rollout return),
    BACKUP, in the kernel of the tree's kind (`AGENT_ITERATIONS`, `JOINT_ITERATIONS`) and of the search's
    policies (`uses_learned`). The two kinds' kernels differ only in their walk: one kernel for both kinds
    compiled both walks into every search, a third more of the first run's compile time (the MAMCTS presets
    never use the joint walk)."""
    kernels = JOINT_ITERATIONS if tree.first_child.shape[0] > 0 else AGENT_ITERATIONS
    kernels[uses_learned(p)](tree, world, p, root, s, rng, ws, count)


def _make_select_leaf(learned):
    @njit(cache=True)
    def select_leaf(tree, world, p, root, s, rng, ws):
        """SELECT and COMPLETE of one iteration, for a Python driver (the walk's end is in `s.info`, its state in
        `s.state`)."""
        _walk(tree, world, p, root, s, rng, ws, learned)

    return select_leaf


def _make_evaluate_leaf(learned):
    @njit(cache=True)
    def evaluate_leaf(world, p, s, rng, ws):
        """EVALUATE of the walk `select_leaf` left in `s`: the compiled rollout return, for a Python driver."""
        return _evaluate(world, p, s, rng, ws, learned)

    return evaluate_leaf


SELECT_LEAF = _variants(_make_select_leaf)
EVALUATE_LEAF = _variants(_make_evaluate_leaf)


def select_leaf(tree, world, p, root, s, rng, ws):
    """SELECT and COMPLETE of one iteration (`SELECT_LEAF`'s variant for the search's policies)."""
    SELECT_LEAF[uses_learned(p)](tree, world, p, root, s, rng, ws)


def evaluate_leaf(world, p, s, rng, ws) -> float:
    """EVALUATE of the walk `select_leaf` left in `s` (`EVALUATE_LEAF`'s variant for the search's policies)."""
    return EVALUATE_LEAF[uses_learned(p)](world, p, s, rng, ws)


@njit(cache=True)
def backup_leaf(tree, s, value, gamma):
    """BACKUP of the walk `select_leaf` left in `s` with the leaf value `value`, for a Python driver."""
    _backup_walk(tree, s, value, gamma)

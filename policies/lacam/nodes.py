"""The high-level nodes of a LaCAM search (`policies.lacam`; lacam3's `hnode`): a node's configuration, cost,
heuristic and priorities, its queue of constraints (the lazy low-level constraint tree: one constraint fixes
the next cell of the first `depth` agents in the node's priority order), LaCAM*'s neighbour lists, the stack
`open`, the root, and the node's priority order."""

from __future__ import annotations

import numpy as np
from numba import njit

from policies.lacam.state import (
    BEST,
    CONSTRAINTS,
    EDGES,
    EMPTY_SLOT,
    FIRST_COST,
    GOAL,
    GONE,
    NO_LINK,
    NO_NODE,
    NOBODY,
    NODES,
    OPEN_SIZE,
    ORDER_NODE,
    ORDER_SIZE,
)
from policies.lacam.table import _hash, _insert


@njit(cache=True, inline="always")
def _edge_cost(world, a, b):
    """Sum of loss of one step from configuration a to b: the agents on the grid in a not resting on their goal."""
    cost = 0
    for i in range(a.shape[0]):
        if a[i] != GONE and (a[i] != world.goals[i] or b[i] != world.goals[i]):
            cost += 1
    return cost


@njit(cache=True, inline="always")
def _new_constraint(tree, parent, agent, cell, depth):
    counts = tree.counts
    c = counts[CONSTRAINTS]
    counts[CONSTRAINTS] = c + 1
    tree.c_parent[c] = parent
    tree.c_agent[c] = agent
    tree.c_cell[c] = cell
    tree.c_depth[c] = depth
    tree.c_next[c] = NO_LINK
    return c


@njit(cache=True, inline="always")
def _connect(tree, a, b):
    """LaCAM*: make b a neighbour of a (once)."""
    e = tree.first_edge[a]
    while e != NO_LINK:
        if tree.e_to[e] == b:
            return
        e = tree.e_next[e]
    k = tree.counts[EDGES]
    tree.counts[EDGES] = k + 1
    tree.e_to[k] = b
    tree.e_next[k] = tree.first_edge[a]
    tree.first_edge[a] = k


@njit(cache=True, inline="always")
def _push(tree, node):
    size = tree.counts[OPEN_SIZE]
    tree.open[size] = node
    tree.counts[OPEN_SIZE] = size + 1


@njit(cache=True)
def _add_node(world, tree, cells, key, parent, anytime, undirected):
    """Node for configuration `cells` reached from `parent` (NO_NODE: the root, whose priorities the caller
    sets); returns its index."""
    counts = tree.counts
    node = counts[NODES]
    counts[NODES] = node + 1
    n = cells.shape[0]
    h = 0
    for i in range(n):
        tree.config[node, i] = cells[i]
        at_goal = cells[i] == GONE or world.dist[i, cells[i]] == 0
        if cells[i] != GONE:
            h += world.dist[i, cells[i]]
        if parent == NO_NODE:
            continue
        tree.priority[node, i] = 0 if at_goal else tree.priority[parent, i] + 1
    tree.parent[node] = parent
    tree.cost[node] = 0 if parent == NO_NODE else tree.cost[parent] + _edge_cost(world, tree.config[parent], cells)
    tree.heuristic[node] = h
    tree.key[node] = key
    c = _new_constraint(tree, NO_LINK, NOBODY, GONE, 0)
    tree.queue_head[node] = c
    tree.queue_tail[node] = c
    tree.first_edge[node] = NO_LINK
    _insert(tree.table, key, node)
    best = counts[BEST]
    if best == NO_NODE or h < tree.heuristic[best]:
        counts[BEST] = node
    if anytime and parent != NO_NODE:
        _connect(tree, parent, node)
        if undirected:
            _connect(tree, node, parent)
    return node


@njit(cache=True)
def start_search(world, tree, cells, priority):
    """Put the root (configuration `cells`, flat cells or GONE; agents' `priority` (n,) int) on an empty tree."""
    counts = tree.counts
    counts[:] = 0
    counts[GOAL] = NO_NODE
    counts[BEST] = NO_NODE
    counts[ORDER_NODE] = NO_NODE
    counts[FIRST_COST] = -1
    tree.table[:] = EMPTY_SLOT
    root = _add_node(world, tree, cells, _hash(cells), NO_NODE, False, False)
    tree.priority[root, :] = priority
    _push(tree, root)


@njit(cache=True, inline="always")
def _load_order(world, tree, scratch, node):
    """scratch.order: the agents on the grid in `node`, highest priority first (ties by the root's rank)."""
    counts = tree.counts
    if counts[ORDER_NODE] == node:
        return
    n = world.goals.shape[0]
    key = scratch.order_key
    m = 0
    for i in range(n):
        if tree.config[node, i] == GONE:
            key[i] = 2 * n
        else:
            key[i] = world.rank[i] - np.int64(tree.priority[node, i]) * n
            m += 1
    scratch.order[:] = np.argsort(key)
    counts[ORDER_NODE] = node
    counts[ORDER_SIZE] = m

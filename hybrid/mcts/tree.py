"""The search tree as preallocated arrays (mctx's `Tree`), for both tree kinds.

Node 0 is the root; the node created in iteration i is node `num_nodes` at that moment, so a tree
of capacity N = iterations + 1 (plus the nodes kept from the previous decision, see `reroot`) never
runs out and memory is known up front; under a time budget the search starts smaller and grows the
tree as it needs (`grow_tree`), so memory follows the iterations the budget allows. A node is a decision point:

- agents tree (MAMCTS): at a node of `level` k, agent `agents[k]` chooses one of its 5 actions; the
  edge to the child is `children[node, action]`; after the last level the `followers` (active agents
  given no level, if the tree is capped) get fill-policy actions, the joint action is applied and
  the child is level 0 of the next joint step (`depth` + 1).
- joint tree (Joint MCTS): at every node all agents choose; children are joint actions sampled
  lazily, kept in a linked list (`first_child`, `next_sibling`) with the joint action of each node
  in `joint_action[node]`, so memory is O(N * n), never 5^n.

Arrays of the other kind are allocated with zero size, so both kinds share one compiled signature.
`stops[i]` counts the iterations that ended at node i (its own evaluation when it was created, or
a terminal state), so `visits[i] == stops[i] + sum(visits of i's children)` always holds.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

ROOT = 0
NO_PARENT = -1  # parent of the root
UNEXPANDED = -1  # children[node, action] of an edge that has no node yet
NO_NODE = -1  # end of a child / sibling list in the joint tree
NO_ACTION = -1  # action[] of the root and of joint-tree nodes (their action is a row of joint_action)

AGENTS_TREE, JOINT_TREE = 0, 1
TREE_KINDS = {"agents": AGENTS_TREE, "joint": JOINT_TREE}


class Tree(NamedTuple):
    """One search tree; every field is a numpy array (the shape is noted beside it)."""

    visits: np.ndarray  # (N,) int64, iterations that passed through the node
    value_sum: np.ndarray  # (N,) float64, sum of the returns backed up through the node
    stops: np.ndarray  # (N,) int64, iterations that ended at the node
    parent: np.ndarray  # (N,) int64, NO_PARENT for the root
    action: np.ndarray  # (N,) int64, the action (0..4) of the parent's agent that leads here; NO_ACTION
    depth: np.ndarray  # (N,) int64, joint steps from the root to the node's decision point
    level: np.ndarray  # (N,) int64, agents tree: index into `agents` of the agent choosing here; joint: 0
    children: np.ndarray  # (N, 5) int64 agents tree / (0, 5) joint: child per action or UNEXPANDED
    prior: np.ndarray  # (N * n, 5) float64, row node * n + agent: each agent's prior over its actions in the
    #                    node's state (agents tree: rows of level-0 nodes only, the joint state every level of
    #                    that joint step decides in; 0.2 each until evaluated) / (0, 5) without a prior
    first_child: np.ndarray  # (N,) int64 joint tree / (0,): head of the child list or NO_NODE
    next_sibling: np.ndarray  # (N,) int64 joint tree / (0,): next child of the same parent or NO_NODE
    joint_action: np.ndarray  # (N, n) int8 joint tree / (0, n): the joint action leading to the node
    joint_key: np.ndarray  # (N,) uint64 joint tree / (0,): hash of joint_action, for duplicate checks
    agents: np.ndarray  # (m,) int64, the agent of each level (active agents at the root, in tree order)
    followers: np.ndarray  # (k,) int64, agents tree: the other active agents, which act by the fill policy
    num_nodes: np.ndarray  # (1,) int64, nodes in use
    value_bounds: np.ndarray  # (2,) float64, min and max of backed-up node means (min-max normalisation)

    @property
    def kind(self) -> int:
        return JOINT_TREE if self.first_child.shape[0] > 0 else AGENTS_TREE

    @property
    def capacity(self) -> int:
        return self.visits.shape[0]

    @property
    def size(self) -> int:
        return int(self.num_nodes[0])

    def nbytes(self) -> int:
        """Bytes held by all the tree's arrays."""
        return sum(a.nbytes for a in self)

    def children_of(self, node: int) -> list[int]:
        """The children of `node` (agents tree: in action order; joint tree: newest first)."""
        if self.kind == AGENTS_TREE:
            return [int(c) for c in self.children[node] if c != UNEXPANDED]
        out, c = [], int(self.first_child[node])
        while c != NO_NODE:
            out.append(c)
            c = int(self.next_sibling[c])
        return out


def make_tree(
    kind: int,
    capacity: int,
    num_agents: int,
    agents: np.ndarray,
    with_prior: bool = False,
    followers: np.ndarray | None = None,
) -> Tree:
    """An empty tree (only the root) of `capacity` nodes for `num_agents` agents; `agents` (m,) the levels,
    `followers` (k,) the active agents without a level (agents tree; none by default)."""
    n_agent = capacity if kind == AGENTS_TREE else 0
    n_joint = capacity if kind == JOINT_TREE else 0
    tree = Tree(
        visits=np.zeros(capacity, dtype=np.int64),
        value_sum=np.zeros(capacity, dtype=np.float64),
        stops=np.zeros(capacity, dtype=np.int64),
        parent=np.full(capacity, NO_PARENT, dtype=np.int64),
        action=np.full(capacity, NO_ACTION, dtype=np.int64),
        depth=np.zeros(capacity, dtype=np.int64),
        level=np.zeros(capacity, dtype=np.int64),
        children=np.full((n_agent, 5), UNEXPANDED, dtype=np.int64),
        prior=np.full((capacity * num_agents if with_prior else 0, 5), 0.2, dtype=np.float64),
        first_child=np.full(n_joint, NO_NODE, dtype=np.int64),
        next_sibling=np.full(n_joint, NO_NODE, dtype=np.int64),
        joint_action=np.zeros((n_joint, num_agents), dtype=np.int8),
        joint_key=np.zeros(n_joint, dtype=np.uint64),
        agents=np.ascontiguousarray(agents, dtype=np.int64),
        followers=np.zeros(0, dtype=np.int64) if followers is None else np.ascontiguousarray(followers, dtype=np.int64),
        num_nodes=np.ones(1, dtype=np.int64),
        value_bounds=np.array([np.inf, -np.inf]),
    )
    return tree


@njit(cache=True)
def _subtree_nodes(tree, new_root, out):
    """Breadth-first list of the nodes under `new_root` (itself first) into `out`; returns how many."""
    out[0] = new_root
    head, tail = 0, 1
    joint = tree.first_child.shape[0] > 0
    while head < tail:
        node = out[head]
        head += 1
        if joint:
            c = tree.first_child[node]
            while c != NO_NODE:
                out[tail] = c
                tail += 1
                c = tree.next_sibling[c]
        else:
            for a in range(5):
                c = tree.children[node, a]
                if c != UNEXPANDED:
                    out[tail] = c
                    tail += 1
    return tail


@njit(cache=True)
def _copy_subtree(tree, nodes, count, depth_shift, out):
    """Copy `nodes[:count]` (breadth-first, root first) of `tree` into the empty tree `out`, renumbered."""
    new_id = np.full(tree.visits.shape[0], NO_NODE, dtype=np.int64)
    for k in range(count):
        new_id[nodes[k]] = k
    joint = tree.first_child.shape[0] > 0
    lo, hi = np.inf, -np.inf
    for k in range(count):
        old = nodes[k]
        out.visits[k] = tree.visits[old]
        out.value_sum[k] = tree.value_sum[old]
        out.stops[k] = tree.stops[old]
        out.depth[k] = tree.depth[old] - depth_shift
        out.level[k] = tree.level[old]
        if k == 0:
            out.parent[k] = NO_PARENT
            out.action[k] = NO_ACTION
        else:
            out.parent[k] = new_id[tree.parent[old]]
            out.action[k] = tree.action[old]
            mean = tree.value_sum[old] / tree.visits[old]
            lo = min(lo, mean)
            hi = max(hi, mean)
        if joint:
            out.joint_action[k, :] = tree.joint_action[old, :]
            out.joint_key[k] = tree.joint_key[old]
            c = tree.first_child[old]
            out.first_child[k] = NO_NODE if c == NO_NODE else new_id[c]
            s = tree.next_sibling[old]
            out.next_sibling[k] = NO_NODE if (k == 0 or s == NO_NODE) else new_id[s]
        else:
            for a in range(5):
                c = tree.children[old, a]
                out.children[k, a] = UNEXPANDED if c == UNEXPANDED else new_id[c]
        if out.prior.shape[0] > 0 and tree.prior.shape[0] > 0:
            n = tree.joint_action.shape[1]
            out.prior[k * n : (k + 1) * n, :] = tree.prior[old * n : (old + 1) * n, :]
    out.num_nodes[0] = count
    out.value_bounds[0] = lo
    out.value_bounds[1] = hi


def tree_nbytes(kind: int, capacity: int, num_agents: int, with_prior: bool) -> int:
    """Bytes `make_tree` would allocate (what a search reserves up front without a time budget)."""
    per_node = 7 * 8  # visits, value_sum, stops, parent, action, depth, level
    per_node += 5 * 8 if kind == AGENTS_TREE else 3 * 8 + num_agents  # children / siblings, key, joint action
    per_node += num_agents * 5 * 8 if with_prior else 0
    return capacity * per_node


def physical_memory() -> int | None:
    """Bytes of memory this machine has, or None where the OS does not say."""
    import os

    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def grow_tree(tree: Tree, capacity: int) -> Tree:
    """The same tree in arrays of `capacity` nodes (>= its size): what a search under a time budget grows
    into, instead of reserving room for every iteration it may never reach."""
    if capacity < tree.size:
        raise ValueError(f"cannot shrink a tree of {tree.size} nodes to {capacity}")
    n = tree.joint_action.shape[1]
    out = make_tree(tree.kind, capacity, n, tree.agents, with_prior=tree.prior.shape[0] > 0, followers=tree.followers)
    size = tree.size
    for name in ("visits", "value_sum", "stops", "parent", "action", "depth", "level"):
        getattr(out, name)[:size] = getattr(tree, name)[:size]
    if tree.kind == AGENTS_TREE:
        out.children[:size] = tree.children[:size]
    else:
        for name in ("first_child", "next_sibling", "joint_action", "joint_key"):
            getattr(out, name)[:size] = getattr(tree, name)[:size]
    if tree.prior.shape[0] > 0:
        out.prior[: size * n] = tree.prior[: size * n]
    out.num_nodes[:] = tree.num_nodes
    out.value_bounds[:] = tree.value_bounds
    return out


def reroot(tree: Tree, new_root: int, extra_capacity: int, max_keep: int) -> Tree | None:
    """A new tree whose root is `new_root`'s subtree (renumbered, depths shifted so the root is at 0) with
    room for `extra_capacity` more nodes; None if that subtree has more than `max_keep` nodes."""
    scratch = np.empty(tree.size, dtype=np.int64)
    count = int(_subtree_nodes(tree, new_root, scratch))
    if count > max_keep:
        return None
    kind = tree.kind
    out = make_tree(
        kind,
        count + extra_capacity,
        tree.joint_action.shape[1],
        tree.agents,
        with_prior=tree.prior.shape[0] > 0,
        followers=tree.followers,
    )
    _copy_subtree(tree, scratch, count, int(tree.depth[new_root]), out)
    return out


def check_invariants(tree: Tree) -> None:
    """Raise AssertionError naming the first broken invariant of `tree` (slow, plain Python: tests, debugging).

    Visits of a node's children plus its stops equal its visits; the stops sum to the root's visits;
    parents come before children; each edge array agrees with `parent` / `action`; levels and depths
    follow the tree kind's rules; values are finite; nothing beyond `num_nodes` is used.
    """
    size, cap = tree.size, tree.capacity
    assert 1 <= size <= cap, f"num_nodes {size} outside 1..{cap}"
    assert tree.parent[ROOT] == NO_PARENT, "the root has a parent"
    assert np.all(np.isfinite(tree.value_sum[:size])), "non-finite value sums"
    assert np.all(tree.visits[size:] == 0) and np.all(tree.stops[size:] == 0), "visits beyond num_nodes"
    assert int(tree.stops[:size].sum()) == int(tree.visits[ROOT]), "stops do not sum to the root's visits"
    m = tree.agents.shape[0]
    child_visits = np.zeros(size, dtype=np.int64)
    for c in range(1, size):
        p = int(tree.parent[c])
        assert 0 <= p < c, f"node {c} has parent {p} (parents come first)"
        assert tree.visits[c] >= 1, f"node {c} was never visited"
        child_visits[p] += tree.visits[c]
        if tree.kind == AGENTS_TREE:
            a = int(tree.action[c])
            assert 0 <= a < 5 and tree.children[p, a] == c, f"node {c}: edge {p} -[{a}]-> does not point to it"
            last = tree.level[p] == m - 1
            assert tree.level[c] == (0 if last else tree.level[p] + 1), f"node {c}: level {tree.level[c]}"
            assert tree.depth[c] == tree.depth[p] + int(last), f"node {c}: depth {tree.depth[c]}"
        else:
            assert tree.depth[c] == tree.depth[p] + 1, f"node {c}: depth {tree.depth[c]}"
            assert np.all((tree.joint_action[c] >= 0) & (tree.joint_action[c] < 5)), f"node {c}: bad joint action"
    for p in range(size):
        kids = tree.children_of(p)
        assert all(0 < c < size and tree.parent[c] == p for c in kids), f"node {p}: a child list entry is wrong"
        assert len(kids) == int(np.count_nonzero(tree.parent[1:size] == p)), f"node {p}: children missing"
        if tree.kind == JOINT_TREE:
            actions = {tuple(tree.joint_action[c]) for c in kids}
            assert len(actions) == len(kids), f"node {p}: two children with the same joint action"
        assert tree.visits[p] == tree.stops[p] + child_visits[p], (
            f"node {p}: {tree.visits[p]} visits, {tree.stops[p]} stops + {child_visits[p]} through children"
        )

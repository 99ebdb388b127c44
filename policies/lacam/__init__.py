"""`LaCAMPolicy` and `lacam_search`: LaCAM (Okumura, "LaCAM: Search-Based Algorithm for Quick Multi-Agent
Pathfinding", AAAI 2023) and, with `anytime=True`, LaCAM* (Okumura, "Improving LaCAM for Scalable
Eventually Optimal Multi-Agent Pathfinding", IJCAI 2023), compiled. We learned from Okumura's papers and
his lacam3 sources and wrote our own; docs/lacam.md describes what we kept and what we left out.

Classic MAPF: every agent moves to a neighbour or waits each step, no two agents share a cell, no two swap
cells, and the plan ends when every agent stands on its goal (agents that left the grid, the inactive
ones under `on_target="finish"`, block no one; with `finish=True` an agent also leaves the plan when it
steps onto its goal, as the env removes it).

The search, over configurations (one cell per agent):

- **High level.** A depth-first search over configurations: `open` is a stack, `table` a hash table of the
  configurations seen. A node keeps its configuration, its parent, its cost from the root (the sum of
  loss: per step, the agents not resting on their goals), its heuristic (the sum of the agents' BFS
  distances to their goals; 0 exactly at the goal configuration), PIBT-like priorities and a queue of
  constraints still to try.
- **Low level (lazy constraint tree).** A constraint fixes the next cell of the first `depth` agents in
  the node's priority order. The queue starts with the empty constraint; each constraint taken from the
  front adds, for the next agent in the order, one child per cell it could take next (its own and its
  free neighbours, shuffled), at the back. So the tree is breadth-first and grows only as the search asks.
- **Configuration generator.** PIBT (`_pibt`, the same priority inheritance with backtracking as
  `policies.pibt.pibt_step`, on flat cells) moves the unconstrained agents around the constrained ones, in
  the node's priority order; candidates sorted by distance to the goal, ties by one 64-bit draw each. With
  the swap technique of LaCAM*'s paper (`_swap_partner`), an agent that faces another in a corridor where
  they must pass each other backs away and pulls the other along until there is room to swap. Without
  `rotations` no cycle of agents may move into each other's cells. It fails (no successor from this
  constraint) when constraints conflict or an agent finds no cell.
- **Iteration.** Look at the top node: at the goal, stop (LaCAM*: record it and go on); with no
  constraint left, pop it; else take its next constraint, grow the constraint tree one level, generate a
  configuration; a new one becomes a node on top of the stack, a known one goes on top again (LaCAM*: it
  also becomes a neighbour, and cheaper costs spread through the neighbours, Dijkstra-style, `_rewire`).
  LaCAM* prunes nodes whose cost plus heuristic cannot beat the best solution and stops when the stack
  is empty (the cost is then optimal) or the budget ends. As lacam3 does, it also jumps: a known
  configuration sends it back to the root instead with chance RANDOM_RESTART, and once a solution is
  known a random node of the stack goes on top with chance RANDOM_TOP per iteration.
- **Priorities.** At the root 0 for everyone (or the caller's `priority`), ties by the distance from the
  start (farther first), then by index; a child's agent gets its parent's priority + 1 unless it stands on its goal (then 0).

Every array lives in a `SearchTree` (growable: the compiled `_search` returns `NEED_ROOM` at an iteration
boundary, the Python side doubles what is short and calls again), so the search also stops between two
iterations to check the clock (`time_budget`). Everything random comes from one SplitMix64 generator
(`envs.random`): same seed, same plan, as long as the time budget does not bind. The plain-Python
`policies.lacam.reference.reference_lacam` runs the same search step by step (the oracle of the tests).

The package, one file per concept (as lacam3 splits `hnode`, `pibt` and `planner`): `state` (the arrays,
sentinels and status codes), `table` (the configuration hash table), `nodes` (high-level nodes and their
constraint queues), `generator` (PIBT with swap, the learned order), `search` (an iteration, rewiring, the
compiled driver, `lacam_search`), `policy` (`LaCAMPolicy`, `LaCAMLNSPolicy`, their budgets) and `reference`
(the plain-Python twin). This module re-exports their public names.
"""

from policies.lacam.nodes import start_search
from policies.lacam.policy import (
    DEFAULT_NODE_LIMIT,
    MIN_NODE_LIMIT,
    NODE_WORK,
    REFINE_WORK,
    LaCAMLNSPolicy,
    LaCAMPolicy,
    default_node_limit,
    order_weights,
)
from policies.lacam.search import STATUS_NAMES, LaCAMResult, check_budget, config_cells, lacam_search
from policies.lacam.state import (
    BEST,
    CHUNK,
    CONSTRAINTS,
    EDGES,
    EMPTY_SLOT,
    EXHAUSTED,
    FIRST_COST,
    FOUND,
    GOAL,
    GONE,
    ITERATIONS,
    NEED_ROOM,
    NO_LINK,
    NO_NODE,
    NOBODY,
    NODE_LIMIT,
    NODES,
    NUM_COUNTS,
    OPEN_SIZE,
    ORDER_NODE,
    ORDER_SIZE,
    RANDOM_RESTART,
    RANDOM_TOP,
    RUNNING,
    STAMP,
    UNSET,
    LearnedOrder,
    SearchParams,
    SearchScratch,
    SearchTree,
    SearchWorld,
    make_order,
    make_scratch,
    make_tree,
    make_world,
)

__all__ = [
    "BEST",
    "CHUNK",
    "CONSTRAINTS",
    "DEFAULT_NODE_LIMIT",
    "EDGES",
    "EMPTY_SLOT",
    "EXHAUSTED",
    "FIRST_COST",
    "FOUND",
    "GOAL",
    "GONE",
    "ITERATIONS",
    "LaCAMLNSPolicy",
    "LaCAMPolicy",
    "LaCAMResult",
    "LearnedOrder",
    "MIN_NODE_LIMIT",
    "NEED_ROOM",
    "NOBODY",
    "NODES",
    "NODE_LIMIT",
    "NODE_WORK",
    "NO_LINK",
    "NO_NODE",
    "NUM_COUNTS",
    "OPEN_SIZE",
    "ORDER_NODE",
    "ORDER_SIZE",
    "RANDOM_RESTART",
    "RANDOM_TOP",
    "REFINE_WORK",
    "RUNNING",
    "STAMP",
    "STATUS_NAMES",
    "SearchParams",
    "SearchScratch",
    "SearchTree",
    "SearchWorld",
    "UNSET",
    "check_budget",
    "config_cells",
    "default_node_limit",
    "lacam_search",
    "make_order",
    "make_scratch",
    "make_tree",
    "make_world",
    "order_weights",
    "start_search",
]

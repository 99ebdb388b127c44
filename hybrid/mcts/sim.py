"""The simulated world inside the search: arrays the compiled kernels share, and one shaped joint step.

The search never steps an env object: it copies the root's arrays into a `SimState` and advances
them with `envs.core.step_agents` (the paper's rollback, without pickling), under the env's own
collision and on-target rules. Collision randomness and policy randomness are drawn from the
search's own SplitMix64 generator, never from the env's, so the planner cannot peek at the
env's future random priorities and each pass down the tree samples fresh outcomes (an open-loop
tree: a node is a sequence of actions, its statistics average over the collision outcomes).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from envs.core import step_agents
from envs.grid_tables import fill_move_table
from envs.rules import MOVES, NOTHING
from policies.subgoals import cached_subgoal_table, update_subgoals


class SimWorld(NamedTuple):
    """What never changes during a search, with per-cell move tables so the policies need no branching."""

    free: np.ndarray  # (rows, cols) bool
    goals: np.ndarray  # (n, 2) int64
    dist: np.ndarray  # (n, rows, cols) int64 BFS distance of every cell to each agent's goal
    moves: np.ndarray  # (rows, cols, 5) int64, the actions that stay on free cells, wait first, in action order
    num_moves: np.ndarray  # (rows, cols) int64, how many of `moves` are filled (envs.grid_tables.fill_move_table)
    closer: np.ndarray  # (n, rows, cols, 4) int64, agent's moves that decrease its goal distance, in action order
    num_closer: np.ndarray  # (n, rows, cols) int64, how many of `closer` are filled
    everyone: np.ndarray  # (n,) int64, 0..n-1 (the agent list of "every agent")
    nobody: np.ndarray  # (0,) int64, the empty agent list
    unfixed: np.ndarray  # (n,) bool, all False (no agent fixed, for policies.pibt.pibt_step)
    subgoal_cells: np.ndarray  # (n, rows, cols, 2) int64, policies.subgoals.subgoal_table of `dist`


@njit(cache=True)
def _move_tables(free, dist, moves, num_moves, closer, num_closer):
    rows, cols = free.shape
    fill_move_table(free, moves, num_moves)
    for i in range(dist.shape[0]):
        for r in range(rows):
            for c in range(cols):
                k = 0
                for a in range(1, 5):
                    nr, nc = r + MOVES[a, 0], c + MOVES[a, 1]
                    if 0 <= nr < rows and 0 <= nc < cols and dist[i, nr, nc] == dist[i, r, c] - 1:
                        closer[i, r, c, k] = a
                        k += 1
                num_closer[i, r, c] = k


_CACHE: dict[int, tuple[np.ndarray, SimWorld]] = {}
_CACHE_LIMIT = 64


def make_sim_world(free: np.ndarray, goals: np.ndarray, dist: np.ndarray) -> SimWorld:
    """A `SimWorld` for `free`, `goals` and their distance tables, with the move and subgoal tables filled in.

    Cached by the identity of `dist` (envs.grid_tables.goal_distances returns one read-only table per
    map and goals), so a planner pays for the tables once per scenario.
    """
    hit = _CACHE.get(id(dist))
    if hit is not None and hit[0] is dist:
        return hit[1]
    rows, cols = free.shape
    n = len(goals)
    key = dist
    dist = np.ascontiguousarray(dist, dtype=np.int64)
    world = SimWorld(
        np.ascontiguousarray(free, dtype=np.bool_),
        np.ascontiguousarray(goals, dtype=np.int64),
        dist,
        np.zeros((rows, cols, 5), np.int64),
        np.zeros((rows, cols), np.int64),
        np.zeros((n, rows, cols, 4), np.int64),
        np.zeros((n, rows, cols), np.int64),
        np.arange(n, dtype=np.int64),
        np.zeros(0, np.int64),
        np.zeros(n, np.bool_),
        cached_subgoal_table(key),
    )
    _move_tables(world.free, world.dist, world.moves, world.num_moves, world.closer, world.num_closer)
    if not key.flags.writeable:
        if len(_CACHE) >= _CACHE_LIMIT:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[id(key)] = (key, world)
    return world


class SimState(NamedTuple):
    """A joint state the search simulates from: the env's positions and flags plus the subgoal tracker."""

    positions: np.ndarray  # (n, 2) int64
    active: np.ndarray  # (n,) bool
    subgoals: np.ndarray  # (n, 2) int64, each agent's current subgoal (policies.subgoals)
    step: np.ndarray  # (1,) int64, joint steps taken in the episode


class Params(NamedTuple):
    """Scalar settings of one search, as kernel codes (built from a `SearchConfig` by `hybrid.search`)."""

    c_p: float  # exploration coefficient
    gamma: float  # discount per joint step
    r_target: float  # reward for an agent reaching its goal
    r_subgoal: float  # reward for an agent reaching its subgoal (0: the tracker is not run)
    rollout_depth: int  # most joint steps simulated by the default policies after the tree (>= 1)
    rollout_policy: int  # hybrid.mcts.rollouts code of the simulation policy
    fill_policy: int  # hybrid.mcts.rollouts code of the policy for actions the tree did not decide
    epsilon: float  # randomness of the A*-subgoal policy
    normalize_values: bool  # min-max normalise node values in the selection score (MuZero)
    widening_k: float  # progressive widening: a node visited k times may have ceil(widening_k * k**widening_alpha)
    widening_alpha: float  # children; widening_alpha <= 0 turns widening off (every untried action first)
    expand_order: bool  # code of SearchConfig.expand_order, True: "heuristic" (agents tree: expand the untried
    #                     action nearest the goal first), False: "random"
    use_prior: bool  # SearchConfig.prior_fn is not None: select by PUCT with the stored priors instead of UCT
    first_play: bool  # code of SearchConfig.first_play, True: "parent" (PUCT: an unvisited edge's value is its
    #                   node's mean value), False: "zero"
    rollout_tail: bool  # code of SearchConfig.rollout_tail, True: "distance" (rollouts end with each active
    #                     agent's discounted shortest-path arrival reward), False: None
    collision: int  # envs.rules collision code
    on_target: int  # envs.rules on-target code
    max_episode_steps: int  # the episode's K_max
    num_agents: int  # n, the reward's divisor (the paper's eq. 2)


def sim_state(positions: np.ndarray, active: np.ndarray, subgoals: np.ndarray, step: int) -> SimState:
    """A `SimState` owning copies of the given arrays."""
    return SimState(
        np.array(positions, dtype=np.int64),
        np.array(active, dtype=np.bool_),
        np.array(subgoals, dtype=np.int64),
        np.array([step], dtype=np.int64),
    )


@njit(cache=True)
def copy_state(src, dst):
    """Copy `SimState` src into dst in place (element loops: numba's slice assignment costs ~15x more here)."""
    for i in range(src.active.shape[0]):
        dst.positions[i, 0] = src.positions[i, 0]
        dst.positions[i, 1] = src.positions[i, 1]
        dst.active[i] = src.active[i]
        dst.subgoals[i, 0] = src.subgoals[i, 0]
        dst.subgoals[i, 1] = src.subgoals[i, 1]
    dst.step[0] = src.step[0]


@njit(cache=True, inline="always")
def goal_reward(goals, positions, arrivals, p):
    """The goal part of a step's reward, times n: r_target per arrival when agents leave at their goal (the
    paper's); when they stay (on_target "nothing", classic MAPF), (1 - gamma) * r_target per agent standing
    on its goal after the step, so that arriving for good at step t is worth gamma^t * r_target, as with
    "finish", while stepping off a goal costs and coming back earns nothing extra (no bouncing)."""
    if p.on_target != NOTHING:
        return p.r_target * arrivals
    on_goal = 0
    for i in range(goals.shape[0]):
        if positions[i, 0] == goals[i, 0] and positions[i, 1] == goals[i, 1]:
            on_goal += 1
    return (1.0 - p.gamma) * p.r_target * on_goal


@njit(cache=True)
def simulate_step(world, p, state, actions, rng, ws, arrived, hit, counters):
    """Apply `actions` (n,) to `state` in place with the env's rules; returns the shaped reward
    (1/n) * (goal_reward + r_subgoal * subgoal hits), the paper's eq. 2 under "finish".
    counters[0] counts simulator steps."""
    return step_reward(world.free, world.goals, world.subgoal_cells, p, state, actions, rng, ws, arrived, hit, counters)


@njit(cache=True)
def step_reward(free, goals, subgoal_cells, p, state, actions, rng, ws, arrived, hit, counters):
    """`simulate_step` with the three `SimWorld` tables it reads passed one by one: what the search loops call
    once per joint step (numba reference-counts each array a call is handed, the 11 of a SimWorld included)."""
    arrivals = step_agents(
        free, goals, state.positions, state.active, actions, p.collision, p.on_target, rng, ws, arrived
    )
    hits = 0
    if p.r_subgoal != 0.0:
        hits = update_subgoals(subgoal_cells, goals, state.positions, state.active, state.subgoals, hit)
    state.step[0] += 1
    counters[0] += 1
    return (goal_reward(goals, state.positions, arrivals, p) + p.r_subgoal * hits) / p.num_agents

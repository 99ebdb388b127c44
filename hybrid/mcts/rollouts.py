"""The default policies the search simulates with, and the rollout-return leaf value.

A policy is picked by an integer code (`POLICIES`), not passed as a numba function: one compiled
search loop then serves every policy (`cache=True` keeps working, and there is no specialisation
per function object), and a new compiled policy is one more branch in `policy_actions` and
`rollout_return`. The learned policies' branches (`LEARNED_CODES`) are left out of the variant of each
search kernel that the other policies run (`uses_learned`, `hybrid.mcts.kernels`' `_variants`), so a
first run without them does not compile their code. Policies that
are not compiled (a torch network) plug in as the leaf value or the prior instead (`hybrid.mcts.parts`).

- "random": a uniform choice among the actions that do not run into an obstacle or off the grid
  (waiting included), as the tree offers them.
- "astar_subgoal": with probability 1 - epsilon a move that decreases the agent's BFS distance to
  its goal (other agents ignored; ties broken uniformly at random; wait when on the goal), otherwise
  a "random" action.
- "pibt": one step of PIBT (`policies.pibt.pibt_step`, the kernel of `policies.PIBTPolicy`: priority
  inheritance with backtracking, so the proposed moves have no vertex or swap conflict) for all
  active agents in a priority order fixed for the search (`PolicyScratch.ranking`; the planner draws
  one per episode, as `policies.PIBTPolicy` does); the listed agents take their PIBT moves. Active
  agents that are not listed (the ones the tree has decided) keep their actions and PIBT plans the
  listed ones around them. Its draws
  are PIBT's (one 64-bit draw per candidate cell of every agent that picks). About twice the cost of
  the others.
- "linear_pibt": PIBT (as "pibt") whose candidate cells are ordered by the learned linear policy's scores
  (`policies.linear_policy.linear_keys`, the same weights as "linear") instead of the goal distance: learned
  preferences, PIBT's conflict resolution. PIBT's draws (ties of equal score).
- "linear": the learned linear policy of `policies.linear_policy` (weights `PolicyScratch.weights`, from a
  checkpoint: `SearchConfig.rollout_weights`): each active agent draws its action from the softmax of
  its legal actions' scores, the other agents seen where they stand; one draw per agent with a choice.

Random draws, in order, per agent: "random" draws one integer when more than one action is valid;
"astar_subgoal" draws one float, then one integer among the candidates when there are several.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from envs.core import step_agents
from envs.random import random_below, random_unit
from envs.rules import NOTHING, NUM_ACTIONS
from hybrid.mcts.sim import copy_state, goal_reward
from policies.linear_policy import NUM_FEATURES, linear_actions, linear_keys
from policies.pibt import PIBTScratch, make_pibt_scratch, pibt_step
from policies.subgoals import update_subgoals

RANDOM, ASTAR_SUBGOAL, PIBT, LINEAR, LINEAR_PIBT = 0, 1, 2, 3, 4
POLICIES = {
    "random": RANDOM,
    "astar_subgoal": ASTAR_SUBGOAL,
    "pibt": PIBT,
    "linear": LINEAR,
    "linear_pibt": LINEAR_PIBT,
}
LEARNED_POLICIES = ("linear", "linear_pibt")  # the policies that read `PolicyScratch.weights`
LEARNED_CODES = (LINEAR, LINEAR_PIBT)  # their codes: a search kernel is compiled with or without their branches


def uses_learned(p) -> bool:
    """Whether the search of `Params` p rolls out or fills with a learned policy: which compiled variant of each
    kernel it runs (the variant without them leaves out their code and compiles in a fraction of the time)."""
    return p.rollout_policy in LEARNED_CODES or p.fill_policy in LEARNED_CODES


@njit(cache=True)
def random_action(world, r, c, rng):
    """A uniform action among the valid ones from (r, c) (one-off use; the loops below inline this)."""
    count = world.num_moves[r, c]
    if count == 1:
        return 0
    return world.moves[r, c, random_below(rng, count)]


@njit(cache=True)
def astar_action(world, agent, r, c, epsilon, rng):
    """A move down the agent's goal distance table w.p. 1 - epsilon (random among equals; wait on the goal),
    else `random_action` (one-off use; the loops below inline this)."""
    if random_unit(rng) < epsilon:
        return random_action(world, r, c, rng)
    count = world.num_closer[agent, r, c]
    if count == 0:
        return 0
    if count == 1:
        return world.closer[agent, r, c, 0]
    return world.closer[agent, r, c, random_below(rng, count)]


class PolicyScratch(NamedTuple):
    """Working arrays of the policies ("pibt", "linear", "linear_pibt"; the learned ones use PIBT's `occupied_now`
    as their map of the agents)."""

    pibt: PIBTScratch  # policies.pibt's arrays
    ranking: np.ndarray  # (n,) int64, every agent from PIBT's highest priority down (fixed for a search)
    order: np.ndarray  # (n,) int64, the active agents of `ranking`
    plan: np.ndarray  # (n,) int64, PIBT's joint action
    fixed: np.ndarray  # (n,) bool, agents PIBT plans around (their actions are given)
    weights: np.ndarray  # (NUM_FEATURES,) float64, the "linear" policy's weights (zeros: uniform)
    scores: np.ndarray  # (5,) float64, its scratch
    keys: np.ndarray  # (n, 5) float64, "linear_pibt"'s candidate keys (pibt_step's `keys`; [:0] for "pibt")


def make_policy_scratch(
    rows: int, cols: int, num_agents: int, ranking: np.ndarray | None = None, weights: np.ndarray | None = None
) -> PolicyScratch:
    """Policy arrays; `ranking` is PIBT's priority order of all agents (agent index order if None), `weights`
    the "linear" policy's (`policies.linear_policy`; zeros if None)."""
    n = num_agents
    ranking = np.arange(n, dtype=np.int64) if ranking is None else np.ascontiguousarray(ranking, dtype=np.int64)
    weights = np.zeros(NUM_FEATURES) if weights is None else np.ascontiguousarray(weights, dtype=np.float64)
    return PolicyScratch(
        make_pibt_scratch(rows, cols, n),
        ranking,
        np.zeros(n, np.int64),
        np.zeros(n, np.int64),
        np.zeros(n, np.bool_),
        weights,
        np.zeros(5),
        np.zeros((n, NUM_ACTIONS)),
    )


# The loops below spell the policies out instead of calling `random_action` / `astar_action` per agent: a
# numba call that passes arrays costs ~10 ns per array in reference counting (even with inline="always"),
# which would triple the cost of a simulated step. The tests check they agree with the one-off functions.


@njit(cache=True, inline="always")
def _agent_action(code, world, r, c, i, epsilon, rng):
    """Agent i's action at (r, c) under the "random" or "astar_subgoal" default policy."""
    if code == ASTAR_SUBGOAL and random_unit(rng) >= epsilon:
        count = world.num_closer[i, r, c]
        if count == 0:
            return 0
        if count == 1:
            return world.closer[i, r, c, 0]
        return world.closer[i, r, c, random_below(rng, count)]
    count = world.num_moves[r, c]
    return 0 if count == 1 else world.moves[r, c, random_below(rng, count)]


@njit(cache=True, inline="always")
def policy_actions(code, world, positions, active, agents, start, stop, extra, epsilon, rng, ps, actions, learned=True):
    """actions[i] for i in agents[start:stop] and then in extra: policy `code`'s action if agent i is active,
    else 0 (wait). "pibt" plans one PIBT step for all active agents in the priority order `ps.ranking`
    and hands out the listed agents' moves (no plan, and no draw, when no agent is listed). `learned`: whether
    `code` may be a learned policy (see LEARNED_CODES; a constant False leaves their branches out of the code)."""
    first = stop - start
    total = first + extra.shape[0]
    if total == 0:
        return
    if code == PIBT or (learned and code == LINEAR_PIBT):  # the active agents not listed keep theirs, planned around
        for i in range(active.shape[0]):
            ps.fixed[i] = True
            ps.plan[i] = actions[i]
        for t in range(total):
            ps.fixed[agents[start + t] if t < first else extra[t - first]] = False
        m = 0
        for k in range(ps.ranking.shape[0]):
            i = ps.ranking[k]
            if active[i] and not ps.fixed[i]:
                ps.order[m] = i
                m += 1
        if learned and code == LINEAR_PIBT:
            linear_keys(
                world.free, world.dist, ps.pibt.occupied_now, positions, world.goals, active, ps.weights, ps.keys
            )
        pibt_step(
            world.free,
            world.dist,
            world.moves,
            world.num_moves,
            positions,
            active,
            ps.order[:m],
            ps.fixed,
            rng,
            ps.pibt,
            ps.plan,
            ps.keys if learned and code == LINEAR_PIBT else ps.keys[:0],
        )
        for t in range(total):
            i = agents[start + t] if t < first else extra[t - first]
            actions[i] = ps.plan[i] if active[i] else 0
        return
    if learned and code == LINEAR:  # every active agent seen where it stands; the listed ones choose
        linear_actions(
            world.free,
            world.dist,
            ps.pibt.occupied_now,
            positions,
            world.goals,
            active,
            agents[start:stop],
            extra,
            ps.weights,
            False,
            rng,
            ps.scores,
            actions,
        )
        return
    for t in range(total):
        i = agents[start + t] if t < first else extra[t - first]
        if not active[i]:
            actions[i] = 0
            continue
        actions[i] = _agent_action(code, world, positions[i, 0], positions[i, 1], i, epsilon, rng)


@njit(cache=True, inline="always")
def rollout_return(code, world, p, state, steps, rng, ws, ps, actions, arrived, hit, counters, learned=True):
    """Discounted return sum_j gamma^j r_j of at most `steps` joint steps of policy `code` from `state`
    (advanced in place), stopping early when every agent has finished or the episode's last step is done;
    with `p.rollout_tail`, plus the discounted goal reward of every agent still active at the end, as if
    it walked its shortest path alone (if it would arrive within the episode). `learned` as in `policy_actions`.
    The step is `hybrid.mcts.sim.simulate_step` spelled out (see the note above)."""
    value = 0.0
    discount = 1.0
    positions, active, subgoals = state.positions, state.active, state.subgoals
    n = active.shape[0]
    last = min(steps, p.max_episode_steps - state.step[0])
    done = 0
    while done < last:
        m = 0
        if code == PIBT or (learned and code == LINEAR_PIBT):
            for k in range(n):
                if active[ps.ranking[k]]:
                    ps.order[m] = ps.ranking[k]
                    m += 1
            if m == 0:
                break
            if learned and code == LINEAR_PIBT:
                linear_keys(
                    world.free, world.dist, ps.pibt.occupied_now, positions, world.goals, active, ps.weights, ps.keys
                )
            pibt_step(
                world.free,
                world.dist,
                world.moves,
                world.num_moves,
                positions,
                active,
                ps.order[:m],
                world.unfixed,
                rng,
                ps.pibt,
                actions,
                ps.keys if learned and code == LINEAR_PIBT else ps.keys[:0],
            )
        elif learned and code == LINEAR:
            for i in range(n):
                m += active[i]
            if m == 0:
                break
            linear_actions(
                world.free,
                world.dist,
                ps.pibt.occupied_now,
                positions,
                world.goals,
                active,
                world.everyone,
                world.nobody,
                ps.weights,
                False,
                rng,
                ps.scores,
                actions,
            )
        else:  # every active agent by the same rule as policy_actions (a loop over all agents, no index lists)
            for i in range(n):
                if not active[i]:
                    actions[i] = 0
                    continue
                m += 1
                actions[i] = _agent_action(code, world, positions[i, 0], positions[i, 1], i, p.epsilon, rng)
            if m == 0:
                break
        arrivals = step_agents(
            world.free, world.goals, positions, active, actions, p.collision, p.on_target, rng, ws, arrived
        )
        hits = 0
        if p.r_subgoal != 0.0:
            hits = update_subgoals(world.subgoal_cells, world.goals, positions, active, subgoals, hit)
        done += 1
        value += discount * (goal_reward(world.goals, positions, arrivals, p) + p.r_subgoal * hits) / p.num_agents
        discount *= p.gamma
    state.step[0] += done
    counters[0] += done
    if p.rollout_tail:
        value += discount * distance_tail(world.dist, positions, active, state.step[0], p)
    return value


@njit(cache=True)
def distance_tail(dist, positions, active, step, p):
    """The goal rewards still to come, discounted from `step` on, if every active agent walked its shortest
    path unhindered and then stayed (`SearchConfig.rollout_tail="distance"`); only arrivals within the
    episode count. Under on_target "nothing" an agent already on its goal is worth r_target (it stays)."""
    value = 0.0
    for i in range(active.shape[0]):
        if active[i]:
            d = dist[i, positions[i, 0], positions[i, 1]]
            if 0 < d and step + d <= p.max_episode_steps:
                value += p.gamma ** (d - 1) * p.r_target / p.num_agents
            elif d == 0 and p.on_target == NOTHING:
                value += p.r_target / p.num_agents
    return value


@njit(cache=True)
def rollout_value(code, world, p, start, steps, rng, ws, ps, scratch_state, actions, arrived, hit, counters):
    """`rollout_return` from a copy of `start` (left unchanged): what a Python evaluator can call."""
    copy_state(start, scratch_state)
    return rollout_return(code, world, p, scratch_state, steps, rng, ws, ps, actions, arrived, hit, counters)

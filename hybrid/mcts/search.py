"""`search`: the one public MCTS routine. The tree kind, the leaf value and the prior come in as arguments.

With the compiled parts (rollout-return value, uniform prior) the whole loop runs compiled, in
chunks when a time budget is set. With a Python `value_fn` or `prior_fn` (hybrid.mcts.parts) the loop is
split: select + expand (compiled), the evaluator (Python), backup (compiled). The agents tree
gathers up to `config.leaf_batch` walks per evaluator call (`kernels.agents_collect`, virtual visits
while a walk waits for its value); the joint tree asks for one state at a time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from envs.core import make_workspace
from envs.grid_tables import goal_distances, legal_actions
from envs.state import EnvState, StateError, World, check_cells
from hybrid.errors import ConfigError, SearchInputError
from hybrid.mcts.batches import Slots, agents_collect, agents_settle, make_slots
from hybrid.mcts.config import SearchConfig
from hybrid.mcts.decision import agents_decide, joint_decide
from hybrid.mcts.kernels import (
    EXPANDED,
    FILLED,
    ITERATIONS,
    LEAF,
    SIM_STEPS,
    STATUS,
    backup_leaf,
    evaluate_leaf,
    make_scratch,
    run_iterations,
    select_leaf,
)
from hybrid.mcts.ordering import agent_order
from hybrid.mcts.parts import LeafBatch, checked_priors, checked_values, masked_prior
from hybrid.mcts.rollouts import POLICIES
from hybrid.mcts.safety import paired_values, policy_joint_action
from hybrid.mcts.sim import SimState, SimWorld, make_sim_world, sim_state
from hybrid.mcts.tree import (
    AGENTS_TREE,
    JOINT_TREE,
    NO_NODE,
    ROOT,
    TREE_KINDS,
    UNEXPANDED,
    Tree,
    grow_tree,
    make_tree,
    physical_memory,
    tree_nbytes,
)
from policies.subgoals import init_subgoals

FIRST_CHUNK = 8  # with a time budget: iterations before the first look at the clock
CLOCK_SHARE = 0.02  # then chunks sized to take about this share of the budget (the overshoot it allows)
GROW_FROM = 1024  # with a time budget: the first tree's capacity (nodes); it doubles when full


@dataclass(frozen=True, eq=False)
class SearchResult:
    """What one decision's search produced and saw."""

    action: np.ndarray  # (n,) int64, the joint action chosen
    decided: np.ndarray  # (n,) bool, chosen by the tree (False: by the fill policy, or a finished agent)
    visit_counts: np.ndarray  # (n, 5) int64, visits of each agent's actions at its level of the chosen chain
    #                           (joint tree: root visits summed per agent action)
    agents: np.ndarray  # (m,) int64, the agent of each tree level (the active agents, in tree order)
    tree: Tree  # the search tree's arrays
    next_root: int  # the node the chosen joint action leads to (for reuse), or NO_NODE
    iterations: int  # iterations done in this decision
    sim_steps: int  # simulator joint steps made in this decision (tree walks, fill steps, rollouts)
    wall_time: float  # seconds spent in `search`
    kept_default: bool = False  # `default_check_runs`: the fill policy's joint action was kept over the tree's

    @property
    def level_visits(self) -> np.ndarray:
        """(m, 5) int64: `visit_counts` in tree-level order."""
        return self.visit_counts[self.agents]

    def action_values(self) -> np.ndarray:
        """(n, 5) float64: the mean backed-up return of each agent's actions where `visit_counts` counts them,
        NaN where an action was not tried (agents tree: the children at the agent's level of the most visited
        chain; joint tree: the root's children grouped by the agent's action). Read from the tree, for viewers
        and diagnostics; the search itself never calls it."""
        tree, n = self.tree, len(self.action)
        sums, visits = np.zeros((n, 5)), np.zeros((n, 5))
        if tree.kind == JOINT_TREE:
            count = int(tree.num_nodes[0])
            rows = np.arange(n)
            for kid in np.flatnonzero(tree.parent[:count] == ROOT):
                np.add.at(sums, (rows, tree.joint_action[kid].astype(np.int64)), tree.value_sum[kid])
                np.add.at(visits, (rows, tree.joint_action[kid].astype(np.int64)), tree.visits[kid])
        else:
            node: int = ROOT
            for agent in tree.agents:
                best: int = NO_NODE
                best_key: tuple[int, float] = (-1, -np.inf)
                for a in range(5):
                    child = int(tree.children[node, a])
                    if child == UNEXPANDED or tree.visits[child] == 0:
                        continue
                    sums[agent, a], visits[agent, a] = tree.value_sum[child], tree.visits[child]
                    key = (int(tree.visits[child]), float(tree.value_sum[child] / tree.visits[child]))
                    if key > best_key:  # agents_decide's rule: most visits, then the higher mean, then the lower action
                        best, best_key = child, key
                if best == NO_NODE:
                    break
                node = best
        counted = (visits > 0) & (self.visit_counts > 0)  # joint tree: no values for agents off the grid
        return np.where(counted, sums / np.maximum(visits, 1), np.nan)

    def root_prior(self) -> np.ndarray | None:
        """(n, 5): each agent's prior over its actions at the root, or None when the search has no prior."""
        rows = self.tree.prior[ROOT * len(self.action) : (ROOT + 1) * len(self.action)]
        return rows.copy() if rows.shape[0] else None


def search(
    world: World,
    state: EnvState,
    config: SearchConfig,
    rng: np.ndarray,
    *,
    subgoals: np.ndarray | None = None,
    agents: np.ndarray | None = None,
    tree: Tree | None = None,
    pibt_ranking: np.ndarray | None = None,
) -> SearchResult:
    """Search from `state` of `world` and choose a joint action.

    rng: (1,) uint64 SplitMix64 state (envs.random.new_rng), advanced in place; the env's own
    generator is never used. subgoals: (n, 2) the subgoal tracker's state (computed from the
    positions if None). agents: the level order of a new agents tree (from `config.agent_order` if
    None). tree: a tree to continue (e.g. `hybrid.mcts.tree.reroot` of the last one) instead of a new one;
    it needs room for `config.iterations` more nodes. pibt_ranking: the "pibt" policy's priority order
    of all n agents (agent index order if None). With `config.tree_agents` set, only the first that
    many agents of the order get tree levels; the others follow the fill policy at every step.
    """
    start = time.perf_counter()
    if not isinstance(config, SearchConfig):
        raise SearchInputError(f"config must be a hybrid.SearchConfig, got {type(config).__name__}")
    kind = TREE_KINDS[config.tree]
    n = world.num_agents
    _check_inputs(world, state, rng, subgoals, agents, pibt_ranking)
    dist = goal_distances(world.free, world.goals)
    sim_world = make_sim_world(world.free, world.goals, dist)
    if subgoals is None:
        subgoals = np.zeros((n, 2), dtype=np.int64)
        init_subgoals(sim_world.subgoal_cells, np.ascontiguousarray(state.positions, dtype=np.int64), subgoals)
    root = sim_state(state.positions, state.active, subgoals, state.step)
    if tree is None:
        if agents is None:
            agents = (
                agent_order(config.agent_order, dist, root.positions, root.active)
                if kind == AGENTS_TREE
                else np.flatnonzero(root.active)
            )
        agents = np.asarray(agents, dtype=np.int64)
        cap = len(agents) if kind == JOINT_TREE or config.tree_agents is None else config.tree_agents
        capacity = config.iterations + 1 if config.time_budget is None else min(config.iterations + 1, GROW_FROM)
        check_tree_memory(config, kind, len(agents), n)
        tree = make_tree(
            kind, capacity, n, agents[:cap], with_prior=config.prior_fn is not None, followers=agents[cap:]
        )
    elif tree.kind != kind:
        raise ConfigError(
            f"the tree passed in is a {'joint' if tree.kind == JOINT_TREE else 'agents'} tree, "
            f"the config asks for {config.tree!r}"
        )
    elif tree.capacity - tree.size < config.iterations and config.time_budget is None:
        raise ConfigError(
            f"the tree passed in has room for {tree.capacity - tree.size} nodes, "
            f"{config.iterations} iterations need that many"
        )
    params = config.params(world)
    scratch = make_scratch(
        n, tree.capacity, world.free.shape[0], world.free.shape[1], pibt_ranking, config.linear_weights()
    )
    ws = make_workspace(world.free.shape[0], world.free.shape[1], n)
    joint = kind == JOINT_TREE
    if np.any(root.active):
        evaluators = config.value_fn is not None or config.prior_fn is not None
        if tree.visits[ROOT] == 0:
            _set_prior(tree, ROOT, root, config, world, sim_world, rng, scratch.policy.ranking)
        deadline = None if config.time_budget is None else start + config.time_budget
        chunk = (1 if joint else config.leaf_batch) if evaluators else FIRST_CHUNK
        slots = make_slots(config.leaf_batch, tree.capacity, n) if evaluators and not joint else None
        done = 0
        while done < config.iterations:
            count = config.iterations - done if deadline is None else min(chunk, config.iterations - done)
            if tree.capacity - tree.size < count:  # a time budget's tree: grow it (each iteration adds <= 1 node)
                needed = max(2 * tree.capacity, tree.size + count)
                tree = grow_tree(tree, min(needed, tree.size + config.iterations - done))
                scratch = _regrown_scratch(scratch, n, tree.capacity, world)
                slots = make_slots(config.leaf_batch, tree.capacity, n) if slots is not None else None
            tick = time.perf_counter()
            if slots is not None:
                count = _run_agents_batch(tree, sim_world, params, root, scratch, rng, ws, count, slots, config, world)
            elif evaluators:
                _run_joint_with_evaluators(tree, sim_world, params, root, scratch, rng, ws, count, config, world)
            else:
                run_iterations(tree, sim_world, params, root, scratch, rng, ws, count)
            done += count
            if deadline is not None:
                now = time.perf_counter()
                if now >= deadline:
                    break
                if not evaluators:  # the next chunk: a small share of the budget, and never past the deadline
                    per_iteration = max((now - tick) / count, 1e-9)
                    share = min(CLOCK_SHARE * (deadline - start), deadline - now)
                    chunk = max(1, int(share / per_iteration))
    action = np.zeros(n, dtype=np.int64)
    decided = np.zeros(n, dtype=np.bool_)
    counts = np.zeros((n, 5), dtype=np.int64)
    if joint:
        next_root = joint_decide(tree, root, action, decided, counts)
    else:
        next_root = agents_decide(tree, sim_world, params, root, rng, scratch.policy, action, decided, counts)
    kept = False
    if config.default_check_runs and np.any(root.active):
        kept = _keep_default_unless_beaten(action, config, sim_world, params, root, rng, scratch, ws)
        if kept:
            next_root, decided[:] = NO_NODE, False
    return SearchResult(
        action=action,
        decided=decided,
        visit_counts=counts,
        agents=tree.agents.copy(),
        tree=tree,
        next_root=int(next_root),
        iterations=int(scratch.counters[ITERATIONS]),
        sim_steps=int(scratch.counters[SIM_STEPS]),
        wall_time=time.perf_counter() - start,
        kept_default=kept,
    )


def check_tree_memory(config: SearchConfig, kind: int, levels: int, num_agents: int) -> None:
    """A ConfigError if the tree this config reserves up front (iterations + 1 nodes without a time budget)
    would not fit in this machine's memory: refused before the search, not a MemoryError in the middle."""
    if config.time_budget is not None:
        return  # the tree grows with the iterations the budget allows
    need = tree_nbytes(kind, config.iterations + 1, num_agents, config.prior_fn is not None)
    have = physical_memory()
    if have is not None and need > have // 2:
        raise ConfigError(
            f"iterations={config.iterations} reserves a tree of {need / 2**30:.1f} GiB for {num_agents} agents, more "
            f"than half of this machine's {have / 2**30:.1f} GiB; use fewer iterations or set time_budget "
            f"(the tree then grows only as far as the budget gets)"
        )


def _regrown_scratch(old, num_agents: int, capacity: int, world: World):
    """Scratch for a grown tree, carrying the counters, the "pibt" ranking and the "linear" weights over."""
    rows, cols = world.free.shape
    new = make_scratch(num_agents, capacity, rows, cols, old.policy.ranking, old.policy.weights)
    new.counters[:] = old.counters
    return new


def _keep_default_unless_beaten(action, config, sim_world, params, root, rng, scratch, ws) -> bool:
    """Replace `action` in place by the fill policy's joint action at the root unless paired rollouts
    (`config.default_check_runs` of them) value the search's higher; True if the default was kept."""
    n = action.shape[0]
    default = np.zeros(n, dtype=np.int64)
    policy_joint_action(POLICIES[config.fill_policy], sim_world, root, params.epsilon, rng, scratch.policy, default)
    if np.array_equal(default, action):
        return False
    state = sim_state(root.positions, root.active, root.subgoals, int(root.step[0]))
    flags = np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.bool_)
    values = paired_values(
        POLICIES[config.rollout_policy],
        sim_world,
        params,
        root,
        np.stack([action, default]),
        config.default_check_runs,
        params.rollout_depth,
        rng,
        ws,
        scratch.policy,
        state,
        np.zeros(n, dtype=np.int64),
        *flags,
        scratch.counters,
    )
    if values[0] > values[1]:
        return False
    action[:] = default
    return True


def _check_inputs(world: World, state: EnvState, rng, subgoals, agents, ranking) -> None:
    """SearchInputError naming the argument that does not fit the world's n agents."""
    n = world.num_agents
    if not isinstance(state, EnvState) or np.shape(state.positions) != (n, 2) or np.shape(state.active) != (n,):
        raise SearchInputError(f"state must be an envs.EnvState of {n} agents (env.get_state())")
    try:
        check_cells(world, state.positions)
    except StateError as exc:
        raise SearchInputError(str(exc)) from None
    if not isinstance(rng, np.ndarray) or rng.shape != (1,) or rng.dtype != np.uint64:
        raise SearchInputError("rng must be a (1,) uint64 array from envs.random.new_rng(seed)")
    if subgoals is not None and np.shape(subgoals) != (n, 2):
        raise SearchInputError(f"subgoals must have shape ({n}, 2), got {np.shape(subgoals)}")
    if agents is not None:
        listed = np.asarray(agents).tolist()
        if sorted(listed) != np.flatnonzero(state.active).tolist():
            raise SearchInputError(f"agents must list every active agent once, got {listed}")
    if ranking is not None and sorted(np.asarray(ranking).tolist()) != list(range(n)):
        raise SearchInputError(f"pibt_ranking must be a permutation of 0..{n - 1}")


def _run_agents_batch(tree, sim_world, params, root, scratch, rng, ws, count, slots: Slots, config, world) -> int:
    """Up to `count` MAMCTS iterations in batches of `config.leaf_batch` walks, one evaluator call per batch;
    returns the iterations run."""
    n = world.num_agents
    defer = config.value_fn is not None
    done = 0
    while done < count:
        done += int(agents_collect(tree, sim_world, params, root, scratch, rng, ws, count - done, defer, slots))
        size = int(slots.filled[0])
        values, priors = np.zeros(0), np.zeros((0, n, 5))
        if size:
            budget = params.rollout_depth - slots.info[:size, FILLED]
            batch = LeafBatch(
                world=world,
                dist=sim_world.dist,
                positions=slots.positions[:size].copy(),
                active=slots.active[:size].copy(),
                subgoals=slots.subgoals[:size].copy(),
                step=slots.step[:size].copy(),
                rng=rng,
                budget=budget,
                prior_agents=tree.agents,
                ranking=scratch.policy.ranking.copy(),
            )
            if config.prior_fn is not None:
                priors = masked_prior(
                    checked_priors(config.prior_fn(batch), size, n),
                    _valid_mask(sim_world, batch.positions),
                    config.prior_mix,
                    config.prior_temperature,
                )
            if defer:
                values = checked_values(config.value_fn(batch), size)
        agents_settle(tree, scratch, slots, defer, values, priors, params.gamma)
    return done


def _run_joint_with_evaluators(tree, sim_world, params, root, scratch, rng, ws, count, config, world) -> None:
    """The joint tree's split loop, one state per evaluator call: the same iteration as
    `kernels.run_iterations`, with the Python prior of a new node after SELECT and the Python value (or
    the compiled rollout) as EVALUATE."""
    for _ in range(count):
        select_leaf(tree, sim_world, params, root, scratch, rng, ws)
        expanded = scratch.info[STATUS] == EXPANDED
        if expanded:
            _set_prior(
                tree, int(scratch.info[LEAF]), scratch.state, config, world, sim_world, rng, scratch.policy.ranking
            )
        if config.value_fn is None:
            value = evaluate_leaf(sim_world, params, scratch, rng, ws)
        elif expanded:
            batch = _batch(
                world,
                sim_world.dist,
                scratch.state,
                rng,
                scratch.policy.ranking,
                params.rollout_depth - int(scratch.info[FILLED]),
            )
            value = float(checked_values(config.value_fn(batch), 1)[0])
        else:
            value = 0.0
        backup_leaf(tree, scratch, value, params.gamma)


def _batch(
    world: World, dist: np.ndarray, state: SimState, rng: np.ndarray, ranking: np.ndarray, budget: int = 0
) -> LeafBatch:
    """A one-state LeafBatch; `ranking` (the search's PIBT order) is copied, so no evaluator can change it."""
    return LeafBatch(
        world=world,
        dist=dist,
        positions=state.positions[None].copy(),
        active=state.active[None].copy(),
        subgoals=state.subgoals[None].copy(),
        step=state.step.copy(),
        rng=rng,
        budget=np.array([budget], dtype=np.int64),
        ranking=ranking.copy(),
    )


def _valid_mask(sim_world: SimWorld, positions: np.ndarray) -> np.ndarray:
    """(..., 5) bool for positions (..., 2): which actions of each agent stay on free cells."""
    flat = legal_actions(sim_world.free, positions.reshape(-1, 2))
    return flat.reshape(positions.shape[:-1] + (5,))


def _set_prior(
    tree: Tree,
    node: int,
    state: SimState,
    config: SearchConfig,
    world: World,
    sim_world: SimWorld,
    rng: np.ndarray,
    ranking: np.ndarray,
) -> None:
    """Ask `config.prior_fn` for the node's decision state and store the masked priors of its edges (nothing
    without a prior function)."""
    prior_fn = config.prior_fn
    if prior_fn is None:
        return
    n = world.num_agents
    prior = checked_priors(prior_fn(_batch(world, sim_world.dist, state, rng, ranking)), 1, n)[0]
    prior = masked_prior(prior, _valid_mask(sim_world, state.positions), config.prior_mix, config.prior_temperature)
    tree.prior[node * n : (node + 1) * n] = prior

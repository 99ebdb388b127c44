"""The injected parts that may live outside compiled code: a leaf value and a prior over actions.

The compiled defaults (rollout-return value with a compiled default policy, uniform prior = UCT)
need nothing from here. A Python evaluator (e.g. `hybrid.NetworkEvaluator`, a torch network) is any callable taking a
`LeafBatch` of B joint states (all agents of a state in one call) and returning

- a `ValueFn`: (B,) finite floats, the value of each state (what the discounted return from it
  would be under the search's reward);
- a `PriorFn`: (B, n, 5) non-negative floats, a distribution over each agent's actions (the search
  zeroes moves into obstacles and renormalises).

The search then runs select + expand (compiled), calls the evaluator, and backs up (compiled). The
agents tree gathers up to `SearchConfig.leaf_batch` states per call; the joint tree asks for one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from envs.state import World
from hybrid.errors import EvaluatorError

if TYPE_CHECKING:
    from hybrid.mcts.config import SearchConfig


@dataclass(frozen=True, eq=False)
class LeafBatch:
    """B simulated joint states for an evaluator, with the world they live in."""

    world: World  # the env's static arrays and rule codes
    dist: np.ndarray  # (n, rows, cols) int64 BFS distances to each agent's goal
    positions: np.ndarray  # (B, n, 2) int64
    active: np.ndarray  # (B, n) bool
    subgoals: np.ndarray  # (B, n, 2) int64, the subgoal tracker's state
    step: np.ndarray  # (B,) int64, episode step of each state
    rng: np.ndarray  # (1,) uint64, the search's generator: draw from it to stay reproducible
    budget: np.ndarray  # (B,) int64, joint steps the compiled rollout-return value would simulate from here
    prior_agents: np.ndarray | None = None  # (m,) int64: the only agents whose priors the search reads (the
    #                                         agents tree's levels); None: all of them
    ranking: np.ndarray | None = None  # (n,) int64, the "pibt" policy's priority order in this search (what
    #                                    its compiled rollouts use; a planner draws one per episode)

    @property
    def size(self) -> int:
        return self.positions.shape[0]


class ValueFn(Protocol):
    def __call__(self, batch: LeafBatch) -> np.ndarray:
        """(B,) values of the batch's states."""


class PriorFn(Protocol):
    def __call__(self, batch: LeafBatch) -> np.ndarray:
        """(B, n, 5) action distributions of every agent in each of the batch's states."""


def checked_values(values: object, size: int) -> np.ndarray:
    """The value evaluator's output as (size,) float64, or an EvaluatorError saying what is wrong."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise EvaluatorError(f"value_fn must return {size} numbers, got {type(values).__name__}") from None
    if arr.shape != (size,):
        raise EvaluatorError(f"value_fn must return {size} values (one per state), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise EvaluatorError(f"value_fn returned non-finite values: {arr}")
    return arr


def checked_priors(priors: object, size: int, num_agents: int) -> np.ndarray:
    """The prior evaluator's output as (size, n, 5) float64, or an EvaluatorError saying what is wrong."""
    try:
        arr = np.asarray(priors, dtype=np.float64)
    except (TypeError, ValueError):
        raise EvaluatorError(f"prior_fn must return an array of numbers, got {type(priors).__name__}") from None
    if arr.shape != (size, num_agents, 5):
        raise EvaluatorError(f"prior_fn must return shape ({size}, {num_agents}, 5), got {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise EvaluatorError("prior_fn must return finite, non-negative numbers")
    return arr


def masked_prior(prior: np.ndarray, valid: np.ndarray, mix: float = 0.0, temperature: float = 1.0) -> np.ndarray:
    """`prior` (..., 5) raised to 1 / temperature (`SearchConfig.prior_temperature`; below 1 sharpens), invalid
    actions zeroed and rows renormalised (uniform over valid if all zero), then (1 - mix) * that + mix * uniform
    over the valid actions (`SearchConfig.prior_mix`)."""
    out = np.where(valid, prior if temperature == 1.0 else prior ** (1.0 / temperature), 0.0)
    total = out.sum(axis=-1, keepdims=True)
    uniform = valid / valid.sum(axis=-1, keepdims=True)
    out = np.where(total > 0, out / np.where(total > 0, total, 1.0), uniform)
    return out if mix == 0.0 else (1.0 - mix) * out + mix * uniform


class RolloutValue:
    """The compiled rollout-return leaf value behind the `ValueFn` protocol.

    What the search computes itself when `value_fn` is None, as a Python evaluator: an example of the
    protocol, and the check (tests/test_mcts.py) that the split loop builds the same tree as the
    all-compiled one. It draws from `batch.rng`, so the search's draws stay in order. The "pibt"
    policy uses `pibt_ranking` as its priority order, or else the search's (`batch.ranking`), or else
    agent index order.
    """

    def __init__(self, config: SearchConfig, pibt_ranking: np.ndarray | None = None):
        self.config = config
        self.pibt_ranking = pibt_ranking

    def __call__(self, batch: LeafBatch) -> np.ndarray:
        from envs.core import make_workspace
        from hybrid.mcts.rollouts import POLICIES, make_policy_scratch, rollout_value
        from hybrid.mcts.sim import make_sim_world, sim_state

        world = batch.world
        n, (rows, cols) = world.num_agents, world.free.shape
        sim_world = make_sim_world(world.free, world.goals, batch.dist)
        params = self.config.params(world)
        ranking = self.pibt_ranking if self.pibt_ranking is not None else batch.ranking
        ws, ps = (
            make_workspace(rows, cols, n),
            make_policy_scratch(rows, cols, n, ranking, self.config.linear_weights()),
        )
        scratch = sim_state(np.zeros((n, 2)), np.zeros(n), np.zeros((n, 2)), 0)
        actions, arrived, hit, counters = (
            np.zeros(n, np.int64),
            np.zeros(n, np.bool_),
            np.zeros(n, np.bool_),
            np.zeros(2, np.int64),
        )
        out = np.zeros(batch.size)
        for b in range(batch.size):
            start = sim_state(batch.positions[b], batch.active[b], batch.subgoals[b], int(batch.step[b]))
            out[b] = rollout_value(
                POLICIES[self.config.rollout_policy],
                sim_world,
                params,
                start,
                int(batch.budget[b]),
                batch.rng,
                ws,
                ps,
                scratch,
                actions,
                arrived,
                hit,
                counters,
            )
        return out

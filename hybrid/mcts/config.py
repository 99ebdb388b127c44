"""Search settings as one frozen dataclass, and the named presets (the paper's three and ours).

A preset is a `SearchConfig` with some fields bound (the mctx way: one search, arguments bound);
`hybrid.make_planner(name, **overrides)` replaces fields by name, so an ablation is a list of
override sets. Every field is validated here, at the edge, with a `ConfigError` naming the field.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from envs.settings import GAMMA
from envs.state import World
from hybrid.errors import ConfigError
from hybrid.mcts.ordering import ORDERS
from hybrid.mcts.rollouts import LEARNED_POLICIES, POLICIES
from hybrid.mcts.sim import Params
from hybrid.mcts.tree import TREE_KINDS
from policies.base import PolicyError
from policies.lacam import order_weights
from policies.linear_policy import load_linear
from policies.shipped import DAGGER_NAME, LINEAR_CHECKPOINT, LINEAR_CLASSIC_NAME, PPO_NAME, shipped_linear

EXPAND_ORDERS = ("random", "heuristic")
FIRST_PLAY = ("zero", "parent")
ROLLOUT_TAILS = (None, "distance")
PIBT_PRIORITIES = ("random", "elapsed")
ANCHORS = (None, "lacam", "lacam_lns")


@dataclass(frozen=True)
class SearchConfig:
    """Everything that decides how one planner searches. Defaults: the paper's settings, MAMCTS tree."""

    tree: str = "agents"  # "agents": MAMCTS agent levels; "joint": Joint MCTS (joint actions as edges)
    iterations: int = 1000  # selection-expansion iterations per decision (also the tree's node budget)
    time_budget: float | None = None  # seconds per decision (anytime: stop early once spent); None: no limit
    seed: int = 0  # the search's generator (collision outcomes and policy draws in simulation)
    c_p: float = 1.0  # exploration coefficient C_p of UCT (of PUCT with a prior)
    gamma: float = GAMMA  # discount per joint step (the paper's 0.9)
    r_target: float = 1.0  # reward for an agent reaching its goal (divided by n, eq. 2)
    r_subgoal: float = 0.0  # reward for an agent reaching its subgoal (divided by n); 0 turns subgoals off
    rollout_depth: int | None = None  # joint steps simulated by the default policies; None: to the episode's end
    rollout_policy: str = "random"  # default policy of the simulation: "random" | "astar_subgoal" | "pibt" |
    #                                 "linear" | "linear_pibt" (hybrid.mcts.rollouts)
    rollout_tail: str | None = None  # what a rollout adds at its end: None (nothing) | "distance" (each active
    #                                  agent's goal reward discounted by its shortest-path distance, as if unhindered)
    fill_policy: str = "random"  # the same choice, for the actions the tree did not decide (MAMCTS: levels below
    #                              the leaf or the final chain, and followers; Joint MCTS: new joint actions)
    epsilon: float = 0.2  # A*-subgoal policy: probability of a random valid action instead of a shortest move
    normalize_values: bool = False  # min-max normalise values in the selection score (MuZero)
    reuse_tree: bool = False  # keep the subtree of the chosen joint action for the next decision
    agent_order: str = "index"  # MAMCTS level order: "index" (the paper) | "conflicts" (most conflicted first)
    tree_agents: int | None = None  # MAMCTS: levels for only the first this many agents of the order; the
    #                                 others follow the fill policy at every step; None: every active agent
    widening_alpha: float = 0.0  # progressive widening: ceil(widening_k * visits**alpha) children; 0: off
    widening_k: float = 1.0
    expand_order: str = "random"  # MAMCTS: which untried action a node expands first: "random" | "heuristic"
    leaf_batch: int = 1  # agents tree with a Python value_fn / prior_fn: walks gathered per evaluator call
    #                      (virtual visits spread them out); 1: strictly sequential. Joint tree: must be 1
    value_fn: Callable | None = None  # Python leaf value (hybrid.mcts.parts.ValueFn); None: compiled rollout return
    prior_fn: Callable | None = None  # Python prior (hybrid.mcts.parts.PriorFn); None: uniform (UCT)
    prior_mix: float = 0.0  # with a prior: stored as (1 - prior_mix) * prior + prior_mix * uniform over valid moves
    prior_temperature: float = 1.0  # with a prior: each row raised to 1 / T and renormalised first (T < 1 sharpens)
    first_play: str = "zero"  # agents tree with a prior (PUCT): an unvisited edge's value, "zero" (AlphaZero's;
    #                           0 is the lowest normalised value) | "parent" (its node's mean: first-play urgency)
    default_check_runs: int = 0  # after the search, compare its joint action with the fill policy's own over
    #                              this many paired rollouts (hybrid.mcts.safety) and keep the policy's unless
    #                              the search's is better: a search never worse than its default; 0: off
    pibt_priorities: str = "random"  # the "pibt" policy's priority order in a search: "random" (a permutation
    #                                  drawn at the episode's first decision) | "elapsed" (PIBT's own, as
    #                                  policies.PIBTPolicy: steps since each agent was last on its goal, at each
    #                                  decision; agents on their goals yield, which classic MAPF needs)
    rollout_weights: str | None = (
        None  # the "linear" and "linear_pibt" policies' checkpoint (policies.linear_policy.save_linear);
    )
    #                                     None: the shipped one (policies.shipped, linear-v1); a shipped
    #                                     checkpoint's name (e.g. "linear-classic-v1") also works
    anchor: str | None = None  # None: search alone | "lacam_lns" ("lacam"): play a LaCAM*+LNS (plain LaCAM) plan
    #                            and let the search change it only where an exact repair is cheaper
    #                            (hybrid.mcts.anchored; classic MAPF under the soft rule, elsewhere the plan is
    #                            played as it is)
    anchor_order: str = "distance"  # the anchor's LaCAM: PIBT's candidate order, "distance" | "learned" (the
    #                                 shipped linear-classic-v1) | a linear-rollout checkpoint path
    #                                 (policies.LaCAMPolicy's `order`)

    def __post_init__(self) -> None:
        _choice("tree", self.tree, tuple(TREE_KINDS))
        _choice("rollout_policy", self.rollout_policy, tuple(POLICIES))
        _choice("fill_policy", self.fill_policy, tuple(POLICIES))
        _choice("agent_order", self.agent_order, ORDERS)
        _choice("expand_order", self.expand_order, EXPAND_ORDERS)
        _choice("first_play", self.first_play, FIRST_PLAY)
        _choice("rollout_tail", self.rollout_tail, ROLLOUT_TAILS)
        _choice("pibt_priorities", self.pibt_priorities, PIBT_PRIORITIES)
        _choice("anchor", self.anchor, ANCHORS)
        _integer("iterations", self.iterations, 1)
        _integer("leaf_batch", self.leaf_batch, 1)
        _integer("default_check_runs", self.default_check_runs, 0)
        if self.tree == "joint" and self.leaf_batch != 1:
            raise ConfigError(
                f"leaf_batch must be 1 with tree='joint' (it evaluates one state at a time), got {self.leaf_batch}"
            )
        _integer("seed", self.seed, 0)
        if self.rollout_depth is not None:
            _integer("rollout_depth", self.rollout_depth, 1)
        if self.tree_agents is not None:
            _integer("tree_agents", self.tree_agents, 1)
        if self.time_budget is not None:
            _number("time_budget", self.time_budget, 0.0, math.inf, low_open=True)
        _number("c_p", self.c_p, 0.0, math.inf)
        _number("gamma", self.gamma, 0.0, 1.0)
        _number("r_target", self.r_target, -math.inf, math.inf)
        _number("r_subgoal", self.r_subgoal, -math.inf, math.inf)
        _number("epsilon", self.epsilon, 0.0, 1.0)
        _number("prior_mix", self.prior_mix, 0.0, 1.0)
        _number("prior_temperature", self.prior_temperature, 0.0, math.inf, low_open=True)
        _number("widening_alpha", self.widening_alpha, 0.0, 1.0)
        _number("widening_k", self.widening_k, 0.0, math.inf, low_open=True)
        for name in ("normalize_values", "reuse_tree"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.rollout_weights is not None and not isinstance(self.rollout_weights, str):
            raise ConfigError(f"rollout_weights must be a checkpoint path or None, got {self.rollout_weights!r}")
        self.linear_weights()  # a missing or broken checkpoint is refused now, not at the first search
        _check_anchor_order(self.anchor_order)
        for name in ("value_fn", "prior_fn"):
            fn = getattr(self, name)
            if fn is not None and not callable(fn):
                raise ConfigError(f"{name} must be None or a callable taking a hybrid.LeafBatch, got {fn!r}")

    def replace(self, **overrides: Any) -> SearchConfig:
        """A copy with some fields replaced; unknown names raise a ConfigError listing the valid ones."""
        unknown = sorted(set(overrides) - set(FIELD_NAMES))
        if unknown:
            raise ConfigError(f"unknown planner option(s) {unknown}; valid options: {list(FIELD_NAMES)}")
        return dataclasses.replace(self, **overrides)

    def linear_weights(self) -> np.ndarray | None:
        """The learned policies' weights when the rollout or fill policy is "linear" or "linear_pibt", else None."""
        if self.rollout_policy not in LEARNED_POLICIES and self.fill_policy not in LEARNED_POLICIES:
            return None
        return _load_weights(str(shipped_linear(self.rollout_weights or LINEAR_CHECKPOINT)))

    def params(self, world: World) -> Params:
        """The kernel's scalar settings for this config in `world`."""
        depth = world.max_episode_steps if self.rollout_depth is None else self.rollout_depth
        return Params(
            c_p=float(self.c_p),
            gamma=float(self.gamma),
            r_target=float(self.r_target),
            r_subgoal=float(self.r_subgoal),
            rollout_depth=int(depth),
            rollout_policy=POLICIES[self.rollout_policy],
            fill_policy=POLICIES[self.fill_policy],
            epsilon=float(self.epsilon),
            normalize_values=bool(self.normalize_values),
            widening_k=float(self.widening_k),
            widening_alpha=float(self.widening_alpha),
            expand_order=self.expand_order == "heuristic",
            use_prior=self.prior_fn is not None,
            first_play=self.first_play == "parent",
            rollout_tail=self.rollout_tail == "distance",
            collision=int(world.collision),
            on_target=int(world.on_target),
            max_episode_steps=int(world.max_episode_steps),
            num_agents=int(world.num_agents),
        )


@functools.lru_cache(maxsize=16)
def _load_weights(path: str) -> np.ndarray:
    try:
        weights = load_linear(path)
    except PolicyError as error:
        raise ConfigError(f"rollout_weights: {error}") from None
    weights.setflags(write=False)
    return weights


def _check_anchor_order(order: object) -> None:
    """A ConfigError unless `order` names a LaCAM candidate order (checkpoints read once, as `_load_weights`)."""
    try:
        if isinstance(order, str):
            _read_anchor_order(order)
        else:
            order_weights(order)
    except PolicyError as error:
        raise ConfigError(f"anchor_order: {error}") from None


@functools.lru_cache(maxsize=16)
def _read_anchor_order(order: str) -> None:
    order_weights(order)


FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(SearchConfig))


def _choice(name: str, value: object, options: tuple[str | None, ...]) -> None:
    if value not in options:
        raise ConfigError(f"{name} must be one of {list(options)}, got {value!r}")


def _integer(name: str, value: object, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ConfigError(f"{name} must be an integer >= {low}, got {value!r}")


def _number(name: str, value: object, low: float, high: float, low_open: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    if float(value) < low or float(value) > high or (low_open and value == low):
        bound = f"{'>' if low_open else '>='} {low}" + ("" if high == math.inf else f" and <= {high}")
        raise ConfigError(f"{name} must be {bound}, got {value!r}")


PRIOR, LEAF_VALUE, ROLLOUT = "prior", "leaf value", "rollout policy"  # the roles a network takes in a preset


class NetworkSlot:
    """Stands for a network evaluator in a preset that needs one (`prior_fn` or `value_fn`).

    `hybrid.make_planner(name, checkpoint=PATH)` or `net=PolicyValueNet` replaces every slot with the
    network's evaluator (hybrid.mcts.guidance); a search that meets a slot still unfilled (a config taken
    from `PRESETS` by hand) raises a ConfigError saying what to pass.
    """

    def __init__(self, preset: str, role: str, checkpoint: str | None = None):
        self.preset, self.role = preset, role
        self.checkpoint = checkpoint  # the shipped net the preset uses by default (policies.shipped); None: guided-v1

    def __call__(self, batch: object) -> None:
        raise ConfigError(
            f"planner preset {self.preset!r} needs a network for its {self.role}: build it with "
            f"hybrid.make_planner({self.preset!r}) (the shipped checkpoint), checkpoint=PATH "
            f"or net=PolicyValueNet"
        )

    def __repr__(self) -> str:
        return f"NetworkSlot({self.preset!r}, {self.role!r})"


# The paper's three planners as it states them, and ours (see docs/planners.md for every reading); the
# network-guided ones (docs/guidance.md) are ours with the network's prior (PUCT) and, for guided_mamcts,
# its value instead of the rollout; nn_rollout_mamcts keeps UCT and rolls out with the network's policy.
# The network presets gather 16 leaves per forward pass (leaf_batch, benchmarks/guided_iterations.py).
PAPER = SearchConfig()
PLUS = PAPER.replace(
    tree="agents",
    r_subgoal=0.1,
    rollout_depth=10,
    rollout_policy="pibt",
    fill_policy="pibt",
    normalize_values=True,
    agent_order="conflicts",
    tree_agents=4,
)
CLASSIC = PLUS.replace(
    iterations=200, pibt_priorities="elapsed", rollout_tail="distance", default_check_runs=16, anchor="lacam_lns"
)
PRESETS: Mapping[str, SearchConfig] = MappingProxyType(
    {
        "joint_mcts": PAPER.replace(tree="joint"),
        "mamcts": PAPER.replace(tree="agents"),
        "subgoal_mamcts": PAPER.replace(tree="agents", r_subgoal=0.1, rollout_depth=10),
        "subgoal_mamcts_plus": PLUS,
        "guided_mamcts": PLUS.replace(
            prior_fn=NetworkSlot("guided_mamcts", PRIOR),
            value_fn=NetworkSlot("guided_mamcts", LEAF_VALUE),
            leaf_batch=16,
        ),
        "nn_prior_mamcts": PLUS.replace(prior_fn=NetworkSlot("nn_prior_mamcts", PRIOR), leaf_batch=16),
        "nn_rollout_mamcts": PLUS.replace(value_fn=NetworkSlot("nn_rollout_mamcts", ROLLOUT), leaf_batch=16),
        # classic MAPF (agents stay on their goals, POGEMA's benchmark): a LaCAM*+LNS plan played, the tree's levels
        # for its delayed agents, PIBT's own priorities in the rollouts, the distance tail, and a proposal kept only
        # when an exact repair of the plan is cheaper (hybrid.mcts.anchored, docs/benchmark.md); with anchor=None
        # (the search alone) PIBT's joint action is kept unless paired rollouts value the tree's higher
        "classic_mamcts": CLASSIC,
        # classic_mamcts guided by linear-classic-v1, the linear policy learned against LaCAM's plan cost
        # (train.order_search): its scores order PIBT's candidates in the anchor's LaCAM* and in the tree's rollouts
        # (docs/benchmark.md, "A learned order and the learned-guided preset")
        "classic_guided_mamcts": CLASSIC.replace(
            anchor_order="learned",
            rollout_policy="linear_pibt",
            rollout_weights=LINEAR_CLASSIC_NAME,
        ),
        # subgoal_mamcts_plus rolling out with the learned linear policy (policies.linear_policy, compiled; the
        # shipped linear-v1 imitates LaCAM) instead of PIBT: docs/guidance.md, "A learned rollout"
        "linear_rollout_mamcts": PLUS.replace(rollout_policy="linear"),
        # subgoal_mamcts_plus rolling out with PIBT whose candidates are ordered by linear-v1's scores instead of
        # the distance ("linear_pibt"; the tree's fill stays PIBT): docs/guidance.md, "A learned rollout"
        "linear_pibt_mamcts": PLUS.replace(rollout_policy="linear_pibt"),
        # nn_prior_mamcts made for 200 iterations: the DAgger net, a flatter prior and the distance tail
        # (docs/guidance.md, "The targets": level with subgoal_mamcts_plus at 1000 on labmaze, ahead on
        # cooperative, over 15 seeds)
        # nn_prior_mamcts with the shared-policy PPO net as its prior (docs/guidance.md, "A prior from PPO")
        "ppo_prior_mamcts": PLUS.replace(
            prior_fn=NetworkSlot("ppo_prior_mamcts", PRIOR, checkpoint=PPO_NAME), leaf_batch=16
        ),
        "dagger_mamcts": PLUS.replace(
            prior_fn=NetworkSlot("dagger_mamcts", PRIOR, checkpoint=DAGGER_NAME),
            leaf_batch=16,
            iterations=200,
            prior_temperature=1.5,
            rollout_tail="distance",
        ),
    }
)


def needs_network(config: SearchConfig) -> bool:
    """Whether `config` still has a `NetworkSlot` to fill (a network-guided preset)."""
    return isinstance(config.prior_fn, NetworkSlot) or isinstance(config.value_fn, NetworkSlot)


# The presets that take `checkpoint=` / `net=` in make_planner (and need one of them).
NETWORK_PRESETS: tuple[str, ...] = tuple(name for name, config in PRESETS.items() if needs_network(config))


def preset(name: str) -> SearchConfig:
    """The preset `name`, or a ConfigError listing the presets."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown planner {name!r}; presets: {list(PRESETS)}") from None

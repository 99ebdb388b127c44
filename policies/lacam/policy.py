"""LaCAM as agents (`policies.lacam`): `LaCAMPolicy` (plan once, play the plan, replan when the env departs
from it, PIBT after an unsolved search), `LaCAMLNSPolicy` (`lacam_lns`: LaCAM* then LNS), their budgets
(`default_node_limit`, `REFINE_WORK`) and candidate orders (`order_weights`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.grid_tables import goal_distances
from envs.random import new_rng
from envs.rules import FINISH, SOFT
from envs.settings import EnvSettings
from policies.base import Continuity, EpisodeTracker, PolicyError, check_seed
from policies.interface import AgentInput, AgentInterface
from policies.lacam.search import check_budget, config_cells, lacam_search
from policies.linear_policy import load_linear
from policies.lns import check_refine_budget, refine_plan
from policies.pibt import PIBTPolicy
from policies.plan_execution import PlanExecution


class LaCAMPolicy(AgentInterface):
    """LaCAM as an agent: plans once at the first decision of an episode, then plays the plan step by step.

    The plan is played as `policies.plan_execution.PlanExecution` does it: in lockstep under the soft rule;
    under the sequential rules (planned there without rotations, which they never move) each agent takes
    its next step once the agents the plan puts on its next cell before it have passed, so a follower that
    the rule held back catches up without a new plan. Only when the env shows a state the plan cannot
    explain (another snapshot, an unexpected move) does it plan again, from that state, with the priorities
    carried on (how long each agent has been away from its goal). If a search ends without a solution
    (budget), the agent plays the path to the best configuration it found and then PIBT
    (`policies.PIBTPolicy`, same seed) for the rest of the episode, without searching again.

    `last_plan_info` describes the last search (status, solved, nodes, iterations, seconds, cost, length, the
    step it planned at, and `fallback`: None, or "pibt" once the agent plays PIBT); `plans` counts the
    searches of this episode. `node_limit` bounds each search (None: `default_node_limit`, 100,000 but fewer on a
    crowded map, so one plan takes seconds, not minutes; and `time_budget` seconds, if given: a wall
    clock, so a search it stops depends on the machine and its load); `anytime`
    runs LaCAM* (the search goes on improving the plan's sum of loss until the budget ends); `swap=False`
    leaves PIBT's swap technique out of the generator. `anytime_work` (LaCAM*): after the first solution,
    search on for `anytime_work / n` more configurations (n agents on the grid; a budget of about the same
    work at every team size, the same plan on every machine). `refine` > 0 shortens a solved plan with that many
    iterations of LNS (`policies.lns.refine_plan`, `neighbourhood` agents each, at most `refine_work` A*
    expansions and `refine_time` seconds), within the steps left in the episode; under the sequential rules
    without following. `order`: how PIBT orders each agent's moves inside the search, "distance" (LaCAM's
    own), "learned" (the shipped linear-classic-v1's scores) or the path of a linear-rollout checkpoint
    (`lacam_search`'s `weights`).
    """

    def __init__(
        self,
        seed: int = 0,
        settings: EnvSettings | None = None,
        time_budget: float | None = None,
        node_limit: int | None = None,
        anytime: bool = False,
        swap: bool = True,
        refine: int = 0,
        refine_time: float | None = None,
        neighbourhood: int = 8,
        anytime_work: int | None = None,
        refine_work: int | None = None,
        order: str = "distance",
    ):
        self.seed = check_seed(seed)
        limit, self.time_budget = check_budget(1 if node_limit is None else node_limit, time_budget)
        self.node_limit: int | None = None if node_limit is None else limit  # None: `default_node_limit` per plan
        if anytime_work is not None:
            check_budget(anytime_work, None)
        self.anytime_work = anytime_work
        self.anytime = bool(anytime)
        self.swap = bool(swap)
        check_refine_budget(refine, refine_time, neighbourhood, refine_work)
        self.refine, self.refine_time, self.neighbourhood = int(refine), refine_time, int(neighbourhood)
        self.refine_work = None if refine_work is None else int(refine_work)
        self.order = order
        self._weights = order_weights(order)
        self._input = AgentInput(settings)
        self._tracker = EpisodeTracker()
        self._pibt = PIBTPolicy(seed=seed, settings=self._input.settings)
        self.reset()

    def reset(self) -> None:
        self._tracker.clear()
        self._input.reset()
        self._pibt.reset()
        self._rng = new_rng(self.seed)
        self._execution: PlanExecution | None = None
        self._decided = -1  # the env step of the last decision
        self._fallback = False
        self._last_on_goal = np.zeros(0, dtype=np.int64)  # (n,) last step each agent stood on its goal
        self.plans = 0
        self.last_plan_info: dict[str, Any] = {}

    def act(self, source: Any) -> np.ndarray:
        world, state = self._input.read(source)
        if world.num_agents == 0:  # an empty team: nothing to plan, an empty joint action (docs/agents.md)
            return np.zeros(0, dtype=np.int64)
        if self._tracker.observe(world, state.step) == Continuity.NEW_EPISODE:
            self._start_episode(world)
        on_goal = np.all(state.positions == world.goals, axis=1)
        self._last_on_goal[on_goal] = state.step
        self._last_on_goal = np.minimum(self._last_on_goal, state.step)  # a restored earlier snapshot
        if self._fallback:
            return self._pibt.act(source)
        cells = config_cells(world.free, world.goals, state.positions, state.active, world.on_target == FINISH)
        execution = self._execution
        if execution is not None and state.step == self._decided + 1:
            follows = execution.observe(cells)
        else:  # the same step again, or any other: the plan holds if the agents stand where their clocks say
            follows = execution is not None and execution.matches(cells)
        if execution is None or not follows:
            execution = self._replan(world, state)
        self._decided = state.step
        if execution.done:
            if self.last_plan_info["solved"]:
                return np.zeros(world.num_agents, dtype=np.int64)
            self._fallback = True
            self.last_plan_info["fallback"] = "pibt"
            return self._pibt.act(source)
        return execution.decide()

    def plan_ahead(self) -> np.ndarray | None:
        """The plan from the configuration now on ((T + 1, n) flat cells, row 0 now), while a solved plan is being
        played in lockstep (the soft rule) right after `act`; None otherwise (no plan, PIBT fallback, the
        sequential rules' per-agent clocks)."""
        execution = self._execution
        if execution is None or self._fallback or not execution.lockstep or not self.last_plan_info.get("solved"):
            return None
        clock = np.unique(execution.clock)
        return execution.plan[int(clock[0]) :] if len(clock) == 1 else None

    def adopt_plan(self, cells: np.ndarray) -> np.ndarray:
        """Play `cells` ((T + 1, n) flat cells, row 0 the configuration of the last `act`) instead of the plan
        being played, in its place (the next `act` follows it); its first joint action."""
        execution = self._execution
        if execution is None or self.plan_ahead() is None:
            raise PolicyError("adopt_plan needs a solved plan played in lockstep (call act first, soft rule)")
        cells = np.ascontiguousarray(cells, dtype=np.int64)
        if not np.array_equal(cells[0], execution.plan[execution.clock[0]]):
            raise PolicyError("the plan to adopt must start at the configuration now")
        self._execution = PlanExecution(cells, execution.goals, execution.cols, SOFT)
        self.last_plan_info["adopted"] = self.last_plan_info.get("adopted", 0) + 1
        return self._execution.decide()

    def _start_episode(self, world: Any) -> None:
        self._rng = new_rng(self.seed)
        self._pibt.reset()
        self._execution = None
        self._decided = -1
        self._fallback = False
        self.plans = 0
        self.last_plan_info = {}
        self._dist = goal_distances(world.free, world.goals)
        self._last_on_goal = np.zeros(world.num_agents, dtype=np.int64)

    def _replan(self, world: Any, state: Any) -> PlanExecution:
        on_grid = state.active.sum()
        result = lacam_search(
            world.free,
            world.goals,
            state.positions,
            state.active,
            finish=world.on_target == FINISH,
            rng=self._rng,
            node_limit=self.node_limit or default_node_limit(int(on_grid), int(world.free.sum())),
            time_budget=self.time_budget,
            anytime=self.anytime,
            rotations=world.collision == SOFT,
            swap=self.swap,
            priority=state.step - self._last_on_goal,
            dist=self._dist,
            extra_nodes=None if self.anytime_work is None else max(1, self.anytime_work // max(int(on_grid), 1)),
            weights=self._weights,
        )
        self.plans += 1
        self.last_plan_info = {
            "status": result.status,
            "solved": result.solved,
            "nodes": result.nodes,
            "iterations": result.iterations,
            "seconds": result.seconds,
            "cost": result.cost,
            "length": result.length,
            "step": state.step,
            "fallback": None,
        }
        plan = result.cells
        if result.solved and self.refine > 0:
            refined = refine_plan(
                world.free,
                world.goals,
                plan,
                finish=world.on_target == FINISH,
                no_follow=world.collision != SOFT,
                horizon=world.max_episode_steps - state.step,
                rng=self._rng,
                iterations=self.refine,
                time_budget=self.refine_time,
                work_limit=self.refine_work,
                size=self.neighbourhood,
                dist=self._dist,
            )
            plan = refined.cells
            self.last_plan_info["refined"] = {
                "cost_before": refined.cost_before,
                "cost": refined.cost,
                "iterations": refined.iterations,
                "accepted": refined.accepted,
                "seconds": refined.seconds,
                "expansions": refined.expansions,
            }
            self.last_plan_info["length"] = len(plan) - 1
        cols = world.free.shape[1]
        goals = (world.goals[:, 0] * cols + world.goals[:, 1]).astype(np.int64)
        self._execution = PlanExecution(plan, goals, cols, world.collision)
        return self._execution


DEFAULT_NODE_LIMIT = 100_000  # LaCAMPolicy's node limit where configurations are cheap (every suite shipped here)
NODE_WORK = 200_000  # default_node_limit's budget of nodes x n x d^4 (n agents, d their density)
MIN_NODE_LIMIT = 500


def default_node_limit(agents: int, free_cells: int) -> int:
    """`LaCAMPolicy`'s node limit when none is given: `DEFAULT_NODE_LIMIT`, lowered to `NODE_WORK / (n d^4)`
    (n agents on the grid, d = n / free cells; at least `MIN_NODE_LIMIT`) where a configuration is expensive.

    A configuration costs PIBT over n agents times the revisits a crowded map forces, which grow steeply
    with the density: a 16x16 map packed with 181 agents took ~6 s per 1,000 configurations, so 100,000
    would be ~10 minutes; here it gets ~1,100 (seconds). The bound binds only where n d^4 > 2: every suite
    shipped here is at most about 1 (pogema-mazes' 64 agents on 179 cells), so their plans are exactly
    those of the fixed 100,000. No clock: the same plan on every machine."""
    density = agents / max(free_cells, 1)
    cost = agents * density**4
    if cost * DEFAULT_NODE_LIMIT <= NODE_WORK:
        return DEFAULT_NODE_LIMIT
    return max(MIN_NODE_LIMIT, int(NODE_WORK / cost))


def order_weights(order: object) -> np.ndarray | None:
    """The weights of a `LaCAMPolicy` `order`: None for "distance", the shipped linear-classic-v1 for "learned",
    else those of the linear-rollout checkpoint at that path (a one-line PolicyError if it is none)."""
    if order == "distance":
        return None
    if not isinstance(order, str) or not order:
        raise PolicyError(f"order must be 'distance', 'learned' or a linear-rollout checkpoint path, got {order!r}")
    from policies.shipped import LINEAR_CLASSIC_CHECKPOINT, shipped_linear

    return load_linear(LINEAR_CLASSIC_CHECKPOINT if order == "learned" else shipped_linear(order))


REFINE_WORK = 400_000_000  # lacam_lns's LNS work budget: about 60 s at the 3-10 M expansions/s measured here


class LaCAMLNSPolicy(LaCAMPolicy):
    """LaCAM* whose solved plan is shortened by LNS before it is played (`lacam_lns`): LaCAM* goes on for
    200,000 / n configurations after its first solution, then 5000 LNS iterations of 8 agents, none begun after
    `REFINE_WORK` A* expansions (`policies.lns`; about a minute here; no clock, so the same plan on every
    machine and under any load). Our strongest planner for classic MAPF's sum of costs: docs/benchmark.md. Any
    `LaCAMPolicy` option overrides these defaults."""

    DEFAULTS: dict[str, Any] = {"anytime": True, "anytime_work": 200_000, "refine": 5000, "refine_work": REFINE_WORK}

    def __init__(self, seed: int = 0, settings: EnvSettings | None = None, **options: Any):
        super().__init__(seed, settings, **{**self.DEFAULTS, **options})

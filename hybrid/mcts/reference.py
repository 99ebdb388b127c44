"""The slow, obviously correct search: plain Python over node objects, the oracle of `hybrid.mcts.kernels`.

It implements the same algorithm as the compiled loop for the all-compiled parts (rollout-return
leaf value, uniform prior), with every option of the tree (both kinds, normalisation, progressive
widening, heuristic expansion, both policies), and draws its random numbers in the same order
from the plain-Python twin of the generator, so a test can demand identical trees. It uses
`envs.reference.reference_step` for the transition, `policies.subgoals.reference_*` for the
tracker and `policies.pibt.reference_pibt_step` for the "pibt" policy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from envs.grid_tables import UNREACHABLE, goal_distances
from envs.random import py_random_below, py_random_u64
from envs.reference import reference_step
from envs.rules import NOTHING
from envs.state import EnvState, World
from hybrid.mcts.config import SearchConfig
from hybrid.mcts.ordering import agent_order
from policies.pibt import reference_pibt_step
from policies.subgoals import reference_subgoal_of, reference_update_subgoals

Cell = tuple[int, int]
_STEPS = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))


def py_random_unit(rng: list[int]) -> float:
    """Plain-Python twin of `envs.random.random_unit`."""
    return float(py_random_u64(rng) >> 11) * (1.0 / 9007199254740992.0)


def numba_int_power(base: float, exp: int) -> float:
    """`base ** exp` for an integer exp >= 0 as numba compiles it (square and multiply, not C's pow(), which
    rounds differently: 0.9 ** 4 is 0.6561000000000001 here and 0.6561 with pow())."""
    result = 1.0
    while exp:
        if exp & 1:
            result *= base
        exp >>= 1
        base *= base
    return result


@dataclass
class Node:
    """One tree node; `children` maps an agent's action (agents tree) or a joint action tuple (joint tree)."""

    id: int
    parent: Node | None
    action: int | tuple[int, ...] | None
    depth: int
    level: int
    visits: int = 0
    value_sum: float = 0.0
    stops: int = 0
    children: dict = field(default_factory=dict)  # insertion order = creation order


@dataclass
class Sim:
    positions: list[Cell]
    active: list[bool]
    subgoals: list[Cell]
    step: int


class ReferenceSearch:
    """One decision's search, step by step; `run(iterations)` then `decide()`."""

    def __init__(
        self,
        world: World,
        state: EnvState,
        config: SearchConfig,
        seed_state: int,
        subgoals: np.ndarray | None = None,
        agents: np.ndarray | None = None,
        pibt_ranking: np.ndarray | None = None,
    ):
        if config.value_fn is not None or config.prior_fn is not None:
            raise ValueError("the reference covers the compiled parts only (no value_fn / prior_fn)")
        self.world, self.config = world, config
        self.free = np.asarray(world.free)
        self.goals = [(int(r), int(c)) for r, c in world.goals]
        self.n = len(self.goals)
        self.dist = goal_distances(world.free, world.goals)
        self.rng = [int(seed_state)]
        self.depth_limit = world.max_episode_steps if config.rollout_depth is None else config.rollout_depth
        positions = [(int(r), int(c)) for r, c in state.positions]
        cells = (
            [reference_subgoal_of(self.dist[i], positions[i]) for i in range(self.n)] if subgoals is None else subgoals
        )
        self.root_state = Sim(
            positions, [bool(a) for a in state.active], [(int(r), int(c)) for r, c in cells], int(state.step)
        )
        self.joint = config.tree == "joint"
        if agents is None:
            agents = (
                agent_order(config.agent_order, self.dist, np.asarray(state.positions), np.asarray(state.active))
                if not self.joint
                else np.flatnonzero(state.active)
            )
        cap = len(agents) if self.joint or config.tree_agents is None else config.tree_agents
        self.agents = [int(a) for a in agents][:cap]
        self.followers = [int(a) for a in agents][cap:]
        self.ranking = list(range(self.n)) if pibt_ranking is None else [int(a) for a in pibt_ranking]
        self.nodes: list[Node] = [Node(0, None, None, 0, 0)]
        self.lo, self.hi = math.inf, -math.inf
        self.sim_steps = 0

    # --- the world --------------------------------------------------------------------------------
    def valid(self, cell: Cell) -> list[int]:
        rows, cols = self.free.shape
        return [
            a
            for a, (dr, dc) in enumerate(_STEPS)
            if 0 <= cell[0] + dr < rows and 0 <= cell[1] + dc < cols and self.free[cell[0] + dr, cell[1] + dc]
        ]

    def fill(self, name: str, sim: Sim, agents: list[int], actions: list[int]) -> None:
        """actions[i] for the listed agents: the policy's action if active, else 0 ("pibt": one plan for the
        listed ones around the other active agents' current actions; none when no agent is listed)."""
        if name == "pibt" and agents:
            fixed = {i: actions[i] for i in range(self.n) if sim.active[i] and i not in agents}
            order = np.array([i for i in self.ranking if sim.active[i] and i not in fixed], dtype=np.int64)
            plan = reference_pibt_step(
                self.free,
                self.dist,
                np.array(sim.positions, dtype=np.int64),
                np.array(sim.active),
                order,
                self.rng,
                fixed,
            )
            for i in agents:
                actions[i] = int(plan[i]) if sim.active[i] else 0
            return
        for i in agents:
            actions[i] = self.policy(name, i, sim.positions[i]) if sim.active[i] else 0

    def policy(self, name: str, agent: int, cell: Cell) -> int:
        if name == "astar_subgoal" and py_random_unit(self.rng) >= self.config.epsilon:
            d = self.dist[agent, cell[0], cell[1]]
            closer = [a for a in range(1, 5) if self._dist_after(agent, cell, a) == d - 1]
            if len(closer) <= 1:
                return closer[0] if closer else 0
            return closer[py_random_below(self.rng, len(closer))]
        valid = self.valid(cell)
        return 0 if len(valid) == 1 else valid[py_random_below(self.rng, len(valid))]

    def _dist_after(self, agent: int, cell: Cell, a: int) -> int:
        """The agent's goal distance after action `a` from `cell` (UNREACHABLE off the grid)."""
        r, c = cell[0] + _STEPS[a][0], cell[1] + _STEPS[a][1]
        if 0 <= r < self.free.shape[0] and 0 <= c < self.free.shape[1]:
            return int(self.dist[agent, r, c])
        return UNREACHABLE

    def step(self, sim: Sim, actions: list[int]) -> float:
        """Apply `actions` to `sim`; the step reward r = (goal reward + r_subgoal * hits) / n."""
        return self.advance(sim, actions) / self.n

    def advance(self, sim: Sim, actions: list[int]) -> float:
        """Apply `actions` to `sim`; returns the goal reward + r_subgoal * hits, not yet divided by n: the goal
        reward is r_target per arrival, or under on_target "nothing" (1 - gamma) * r_target per agent standing
        on its goal (`hybrid.mcts.sim.goal_reward`)."""
        cfg, world = self.config, self.world
        pos, act, arrived = reference_step(
            self.free,
            world.goals,
            np.array(sim.positions),
            np.array(sim.active),
            np.array(actions),
            world.collision,
            world.on_target,
            self.rng,
        )
        sim.positions = [(int(r), int(c)) for r, c in pos]
        sim.active = [bool(a) for a in act]
        hits = 0
        if cfg.r_subgoal != 0.0:
            new, hit = reference_update_subgoals(self.dist, world.goals, pos, act, np.array(sim.subgoals))
            sim.subgoals = [(int(r), int(c)) for r, c in new]
            hits = int(hit.sum())
        sim.step += 1
        self.sim_steps += 1
        if world.on_target == NOTHING:
            on_goal = sum(1 for i, cell in enumerate(sim.positions) if cell == tuple(world.goals[i]))
            return (1.0 - float(cfg.gamma)) * float(cfg.r_target) * on_goal + float(cfg.r_subgoal) * hits
        return float(cfg.r_target) * int(arrived.sum()) + float(cfg.r_subgoal) * hits

    def terminal(self, sim: Sim) -> bool:
        return sim.step >= self.world.max_episode_steps or not any(sim.active)

    def rollout(self, sim: Sim, steps: int) -> float:
        value, discount = 0.0, 1.0
        for _ in range(steps):
            if self.terminal(sim):
                break
            actions = [0] * self.n
            self.fill(self.config.rollout_policy, sim, list(range(self.n)), actions)
            # (discount * R) / n, not discount * (R / n): the compiled rollout_return's rounding, bit for bit
            # (the last bit decides UCT ties between children of equal value, e.g. PIBT's near-deterministic rollouts)
            value += discount * self.advance(sim, actions) / self.n
            discount *= self.config.gamma
        if self.config.rollout_tail == "distance":  # summed first, then discounted, as `distance_tail` does
            tail = 0.0
            for i in range(self.n):
                d = int(self.dist[i][sim.positions[i]]) if sim.active[i] else 0
                if 0 < d and sim.step + d <= self.world.max_episode_steps:
                    tail += numba_int_power(self.config.gamma, d - 1) * float(self.config.r_target) / self.n
                elif d == 0 and sim.active[i] and self.world.on_target == NOTHING:  # on its goal, and it stays
                    tail += float(self.config.r_target) / self.n
            value += discount * tail
        return value

    # --- the tree ---------------------------------------------------------------------------------
    def allowed(self, visits: int, available: float) -> float:
        if self.config.widening_alpha <= 0.0:
            return available
        return min(available, max(1, int(math.ceil(self.config.widening_k * visits**self.config.widening_alpha))))

    def score(self, parent: Node, child: Node) -> float:
        q = child.value_sum / child.visits
        if self.config.normalize_values and self.hi > self.lo:
            q = (q - self.lo) * (1.0 / (self.hi - self.lo))
        return q + self.config.c_p * math.sqrt(2.0 * math.log(parent.visits) / child.visits)

    def new_child(self, node: Node, action) -> Node:
        if self.joint:
            child = Node(len(self.nodes), node, action, node.depth + 1, 0)
        else:
            last = node.level == len(self.agents) - 1
            child = Node(len(self.nodes), node, action, node.depth + int(last), 0 if last else node.level + 1)
        self.nodes.append(child)
        node.children[action] = child
        return child

    def pick_untried(self, node: Node, agent: int, cell: Cell, valid: list[int]) -> int:
        untried = [a for a in valid if a not in node.children]
        if self.config.expand_order == "heuristic":
            best = min(self._dist_after(agent, cell, a) for a in untried)
            untried = [a for a in untried if self._dist_after(agent, cell, a) == best]
        return untried[0] if len(untried) == 1 else untried[py_random_below(self.rng, len(untried))]

    def iterate(self) -> None:
        sim = Sim(
            list(self.root_state.positions),
            list(self.root_state.active),
            list(self.root_state.subgoals),
            self.root_state.step,
        )
        node, path, rewards = self.nodes[0], [self.nodes[0]], []
        actions = [0] * self.n
        expanded = False
        while not self.terminal(sim):
            if self.joint:
                node, expanded = self._joint_edge(node, sim, actions)
                rewards.append(self.step(sim, actions))
            else:
                agent = self.agents[node.level]
                last = node.level == len(self.agents) - 1
                if sim.active[agent]:
                    valid = self.valid(sim.positions[agent])
                    if sum(a in node.children for a in valid) < self.allowed(node.visits, len(valid)):
                        a, expanded = self.pick_untried(node, agent, sim.positions[agent], valid), True
                    else:
                        a = max(
                            (
                                (self.score(node, node.children[b]), -j, b)
                                for j, b in enumerate(valid)
                                if b in node.children
                            )
                        )[2]
                else:
                    a, expanded = 0, 0 not in node.children
                actions[agent] = a
                node = self.new_child(node, a) if expanded else node.children[a]
                if last:
                    self.fill(self.config.fill_policy, sim, self.followers, actions)
                    rewards.append(self.step(sim, actions))
            path.append(node)
            if expanded:
                break
        filled = 0
        if expanded and not self.joint and node.level != 0:
            self.fill(self.config.fill_policy, sim, self.agents[node.level :] + self.followers, actions)
            rewards.append(self.step(sim, actions))
            filled = 1
        value = self.rollout(sim, self.depth_limit - filled) if expanded else 0.0
        returns = [0.0] * (len(rewards) + 1)
        returns[len(rewards)] = value
        for t in range(len(rewards) - 1, -1, -1):
            returns[t] = rewards[t] + self.config.gamma * returns[t + 1]
        for j, nd in enumerate(path):
            nd.visits += 1
            nd.value_sum += returns[0 if j == 0 else path[j - 1].depth]
            if j > 0:
                mean = nd.value_sum / nd.visits
                self.lo, self.hi = min(self.lo, mean), max(self.hi, mean)
        path[-1].stops += 1

    def _joint_edge(self, node: Node, sim: Sim, actions: list[int]) -> tuple[Node, bool]:
        available = 1.0
        for i in range(self.n):
            if sim.active[i]:
                available *= len(self.valid(sim.positions[i]))
        if len(node.children) < self.allowed(node.visits, available):
            for _ in range(8):
                proposal = [0] * self.n
                self.fill(self.config.fill_policy, sim, list(range(self.n)), proposal)
                joint = tuple(proposal)
                if joint not in node.children:
                    actions[:] = joint
                    return self.new_child(node, joint), True
        newest_first = list(node.children.values())[::-1]
        best = max(((self.score(node, ch), -k, ch.id) for k, ch in enumerate(newest_first)))
        child = self.nodes[best[2]]
        actions[:] = child.action
        return child, False

    def run(self, iterations: int) -> ReferenceSearch:
        for _ in range(iterations):
            self.iterate()
        return self

    # --- the decision -------------------------------------------------------------------------------
    def decide(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(action (n,), decided (n,), visit counts (n, 5)) as `hybrid.mcts.kernels.*_decide` define them."""
        action = np.zeros(self.n, dtype=np.int64)
        decided = np.zeros(self.n, dtype=bool)
        counts = np.zeros((self.n, 5), dtype=np.int64)
        root = self.nodes[0]
        if self.joint:
            best = None
            for ch in root.children.values():
                for i in range(self.n):
                    if self.root_state.active[i]:
                        counts[i, ch.action[i]] += ch.visits
                key = (ch.visits, ch.value_sum / ch.visits, -ch.id)
                if best is None or key > best[0]:
                    best = (key, ch)
            if best is not None:
                for i in range(self.n):
                    if self.root_state.active[i]:
                        action[i], decided[i] = best[1].action[i], True
            return action, decided, counts
        node, level = root, 0
        while level < len(self.agents):
            agent = self.agents[level]
            if not node.children:
                break
            for a, ch in node.children.items():
                counts[agent, a] = ch.visits
            best = max(node.children.items(), key=lambda kv: (kv[1].visits, kv[1].value_sum / kv[1].visits, -kv[0]))
            action[agent], decided[agent] = best[0], True
            node, level = best[1], level + 1
        rest = [int(a) for a in action]
        self.fill(self.config.fill_policy, self.root_state, self.agents[level:] + self.followers, rest)
        for agent in self.agents[level:] + self.followers:
            action[agent] = rest[agent]
        return action, decided, counts

    def arrays(self) -> dict[str, np.ndarray]:
        """The tree as the compiled Tree's arrays name them (for comparison), nodes in creation order."""
        return {
            "visits": np.array([nd.visits for nd in self.nodes], dtype=np.int64),
            "value_sum": np.array([nd.value_sum for nd in self.nodes]),
            "stops": np.array([nd.stops for nd in self.nodes], dtype=np.int64),
            "parent": np.array([-1 if nd.parent is None else nd.parent.id for nd in self.nodes], dtype=np.int64),
            "depth": np.array([nd.depth for nd in self.nodes], dtype=np.int64),
            "level": np.array([nd.level for nd in self.nodes], dtype=np.int64),
        }

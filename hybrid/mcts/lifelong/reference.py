"""Plain-Python twins of `hybrid.mcts.lifelong.kernels` (slow, obviously correct): the oracle of its tests.

They draw from the same generators in the same order (`envs.random.py_random_u64` mirrors `random_u64`),
step with `envs.reference.reference_step` and plan with `policies.pibt.reference_pibt_step`, so a seed gives
the compiled search's numbers exactly. The cache of drawn goals' tables is modelled by its capacity alone
(`GoalCache`): a goal the compiled cache has no room for parks its agent, here too.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from envs.grid_tables import reference_distance_tables
from envs.random import py_random_below
from envs.reference import reference_step
from envs.rules import FINISH, MOVES, NOTHING, RESTART
from policies.pibt import reference_pibt_step


@dataclass
class GoalCache:
    """Which goal cells have a cached table (insertion order matters only through `capacity`)."""

    capacity: int
    cells: set[tuple[int, int]] = field(default_factory=set)

    def has(self, cell: tuple[int, int]) -> bool:
        """Whether `cell`'s table is (or could now be) cached, caching it if there is room."""
        if cell in self.cells:
            return True
        if len(self.cells) >= self.capacity:
            return False
        self.cells.add(cell)
        return True


def _components(free: np.ndarray) -> dict[tuple[int, int], list[tuple[int, int]]]:
    """Each free cell's 4-connected component as a row-major list of cells."""
    rows, cols = free.shape
    seen: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for r in range(rows):
        for c in range(cols):
            if not free[r, c] or (r, c) in seen:
                continue
            comp, todo = [(r, c)], [(r, c)]
            seen[(r, c)] = comp
            while todo:
                cr, cc = todo.pop()
                for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    nr, nc = cr + dr, cc + dc
                    if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc] and (nr, nc) not in seen:
                        seen[(nr, nc)] = comp
                        comp.append((nr, nc))
                        todo.append((nr, nc))
            comp.sort()
    return seen


def reference_rollout_value(
    free: np.ndarray,
    collision: int,
    on_target: int,
    positions: np.ndarray,
    goals: np.ndarray,
    future: np.ndarray,
    active: np.ndarray,
    last: np.ndarray,
    tie: np.ndarray,
    step: int,
    max_steps: int,
    first_actions: np.ndarray,
    horizon: int,
    gamma: float,
    progress: float,
    resample: bool,
    rng: list[int],
    cache: GoalCache,
) -> float:
    """`kernels.rollout_value`: the discounted score of `first_actions` then PIBT, over `horizon` steps; an
    arrival takes the agent's next goal of `future` (n, k, 2) while it has one, then (with `resample`) a drawn
    one, else it parks."""
    n = len(positions)
    pos, goal = np.array(positions, dtype=np.int64), np.array(goals, dtype=np.int64)
    act, last = np.array(active, dtype=bool), np.array(last, dtype=np.int64)
    dist = reference_distance_tables(free, goal)
    components = _components(free)
    done = [False] * n
    touched = [False] * n
    known = [0] * n
    actions = np.array(first_actions, dtype=np.int64)
    total, discount = 0.0, 1.0
    for t in range(min(horizon, max_steps - step)):
        s = step + t
        if t > 0:
            order = sorted((i for i in range(n) if act[i]), key=lambda i: (-((s - last[i]) + tie[i]), i))
            actions = reference_pibt_step(free, dist, pos, act, np.array(order, dtype=np.int64), rng)
        new_pos, new_act, _ = reference_step(free, goal, pos, act, actions, collision, on_target, [0])
        reward = 0.0
        for i in range(n):
            if not act[i] or done[i]:
                continue
            before, after = tuple(pos[i]), tuple(new_pos[i])
            reward += progress * float(dist[i][before] - dist[i][after])
            at_goal, was_at_goal = after == tuple(goal[i]), before == tuple(goal[i])
            if on_target == NOTHING and was_at_goal and not at_goal:
                reward -= 1.0
            if not at_goal:
                continue
            last[i] = s + 1
            if was_at_goal:
                continue
            reward += 1.0
            parked = on_target == FINISH
            if on_target == RESTART:
                parked = True
                has_known = known[i] < future.shape[1]
                own = (int(goals[i][0]), int(goals[i][1]))
                if (has_known or resample) and (touched[i] or cache.has(own)):
                    nxt = after
                    if has_known:
                        nxt = (int(future[i, known[i], 0]), int(future[i, known[i], 1]))
                        known[i] += 1
                    elif len(components[after]) > 1:
                        while nxt == after:
                            nxt = components[after][py_random_below(rng, len(components[after]))]
                    if (has_known or nxt != after) and cache.has(nxt):
                        goal[i] = nxt
                        dist[i] = reference_distance_tables(free, np.array([nxt]))[0]
                        touched[i], parked = True, False
            done[i] = parked
        pos, act = new_pos, new_act
        total += discount * reward
        discount *= gamma
    return total


def reference_valid_moves(
    free: np.ndarray, positions: np.ndarray, tree: np.ndarray, chosen: list[int], level: int
) -> list[int]:
    """`kernels._valid_moves`: agent tree[level]'s moves onto free cells that no level above claimed the target
    of, and that swap with no agent above."""
    rows, cols = free.shape
    a = int(tree[level])
    here = (int(positions[a][0]), int(positions[a][1]))
    above = {}
    for up in range(level):
        b = int(tree[up])
        start = (int(positions[b][0]), int(positions[b][1]))
        above[start] = (start[0] + int(MOVES[chosen[up]][0]), start[1] + int(MOVES[chosen[up]][1]))
    claimed = set(above.values())
    out = []
    for act in range(5):
        cell = (here[0] + int(MOVES[act][0]), here[1] + int(MOVES[act][1]))
        if not (0 <= cell[0] < rows and 0 <= cell[1] < cols and free[cell]) or cell in claimed:
            continue
        if above.get(cell) == here:
            continue
        out.append(act)
    return out

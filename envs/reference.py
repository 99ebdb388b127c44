"""The slow, obviously correct transition: plain Python over tuples and dicts, the oracle of the core.

It follows the rules of DESIGN.md literally; `envs.core.step_agents` must agree with it on every input.
"""

from __future__ import annotations

import numpy as np

from envs.random import py_random_below
from envs.rules import FINISH, MOVES, PRIORITY, RANDOM_PRIORITY, SOFT

Cell = tuple[int, int]


def _target(free: np.ndarray, cell: Cell, action: int) -> tuple[Cell, bool]:
    """The cell an action aims at and whether it is on the grid and free."""
    r, c = cell[0] + int(MOVES[action][0]), cell[1] + int(MOVES[action][1])
    ok = 0 <= r < free.shape[0] and 0 <= c < free.shape[1] and bool(free[r, c])
    return (r, c), ok


def _sequential_moves(free, pos: list[Cell], active, actions, order) -> list[Cell]:
    """Agents move one by one in `order`, each only into a free cell no agent stands on at that moment."""
    occupied = {pos[i] for i in range(len(pos)) if active[i]}
    pos = list(pos)
    for i in order:
        target, ok = _target(free, pos[i], actions[i])
        if ok and target not in occupied:
            occupied.discard(pos[i])
            occupied.add(target)
            pos[i] = target
    return pos


def _soft_moves(free, pos: list[Cell], active, actions) -> list[Cell]:
    """Classic MAPF moves as POGEMA 1.4 resolves them: swaps and vertex conflicts wait, waits cascade.

    Each cell holds the list of agents that claim it. Pass 1 drops swaps (the lower-index agent of a
    swapping pair yields first), pass 2 walks agents from the highest index down and makes every agent
    whose cell is contested or blocked wait, and a waiting agent pushes back the first claimant of its
    own cell, recursively.
    """
    n = len(pos)
    acts = [int(a) for a in actions]
    claims: dict[Cell, list[int]] = {}
    targets: list[Cell] = []
    for i in range(n):
        target, _ = _target(free, pos[i], acts[i])
        targets.append(target)
        if active[i]:
            claims.setdefault(target, []).append(i)
    for i in range(n):
        if not active[i] or acts[i] == 0:
            continue
        partner = [
            j for j in range(i + 1, n) if active[j] and acts[j] != 0 and pos[j] == targets[i] and targets[j] == pos[i]
        ]
        if partner:
            claims[targets[i]].remove(i)
            claims.setdefault(pos[i], []).append(i)
            acts[i] = 0

    def make_wait(k: int, cell: Cell) -> None:
        acts[k] = 0
        claims[cell].remove(k)
        home = pos[k]
        waiting_for_home = claims.setdefault(home, [])
        had_claimants = len(waiting_for_home) > 0
        waiting_for_home.append(k)
        if had_claimants:
            make_wait(waiting_for_home[0], home)

    for i in reversed(range(n)):
        if not active[i]:
            continue
        target, ok = _target(free, pos[i], acts[i])
        if len(claims.get(target, [])) > 1 or not ok:
            make_wait(i, target)
    return [(_target(free, pos[i], acts[i])[0] if active[i] else pos[i]) for i in range(n)]


def reference_step(free, goals, positions, active, actions, collision: int, on_target: int, rng: list[int]):
    """One joint step; returns new `(positions, active, arrived)` and advances `rng` in place.

    `arrived[i]` is True when agent i stands on its goal after this step having not stood there before.
    """
    n = len(positions)
    pos = [(int(r), int(c)) for r, c in positions]
    act = [bool(a) for a in active]
    if collision == SOFT:
        new_pos = _soft_moves(free, pos, act, actions)
    else:
        order = [i for i in range(n) if act[i]]
        if collision == RANDOM_PRIORITY:
            for k in range(len(order) - 1, 0, -1):
                j = py_random_below(rng, k + 1)
                order[k], order[j] = order[j], order[k]
        elif collision != PRIORITY:
            raise ValueError(f"unknown collision code {collision}")
        new_pos = _sequential_moves(free, pos, act, actions, order)
    goal = [(int(r), int(c)) for r, c in goals]
    arrived = [act[i] and new_pos[i] == goal[i] and pos[i] != goal[i] for i in range(n)]
    new_active = [act[i] and not (on_target == FINISH and new_pos[i] == goal[i]) for i in range(n)]
    return (
        np.array(new_pos, dtype=np.int64).reshape(n, 2),
        np.array(new_active, dtype=bool),
        np.array(arrived, dtype=bool),
    )

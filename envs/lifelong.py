"""Lifelong MAPF's next goals (`on_target="restart"`), drawn exactly as POGEMA 1.4.0's `PogemaLifeLong` does.

An agent on its goal after a move gets its next goal at once, from its own generator:

- *sequences* (POGEMA's `targets_xy` lists, which the benchmark stores): the next cell of the agent's list,
  starting over after the last;
- *listed cells* (a map with restricted goal cells, `$`/`@`/`!`): uniform over the map's possible goals,
  redrawn while the cell drawn equals the agent's cell *shifted by the obs radius*: POGEMA compares its
  bordered position with the unbordered list (`generate_from_possible_targets`), a quirk kept as it is,
  so an agent may draw its own cell and one cell (its own plus (r, r)) is never drawn;
- otherwise: uniform over the agent's 4-connected component, in row-major order, redrawn while it equals
  the agent's cell (`generate_new_target`; a one-cell component has no other cell and keeps its goal,
  where POGEMA loops forever).

Each agent's generator is numpy's `default_rng(seed_i)` (PCG64), the seeds drawn as POGEMA draws them
(`default_rng(seed).integers(2**31 - 1, size=n)`). The draws run compiled: `pcg64_next32` and
`bounded_below` are numpy's PCG64 step and its Lemire bounded integer (what `Generator.choice(k cells, 1)`
uses), over a (n, 6) uint64 state per agent (`pack_generator`); `reference_next_goal` is the plain-numpy twin
the tests compare with. For sequences, column 0 of an agent's row holds its position in its list.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from envs.grid import connected_components

DRAW_COMPONENT, DRAW_LISTED, DRAW_SEQUENCE = 0, 1, 2
GENERATOR_WORDS = 6  # state hi, state lo, inc hi, inc lo, has_uint32, uinteger
_MASK64 = (1 << 64) - 1
_MULT_HI = np.uint64(0x2360ED051FC65DA4)  # PCG64's 128-bit multiplier, as numpy's pcg64.h has it
_MULT_LO = np.uint64(0x4385DF649FCCF645)
_LOW32 = np.uint64(0xFFFFFFFF)


@dataclass(frozen=True, eq=False)
class GoalPool:
    """Where each next goal comes from (static for an episode): groups of candidate cells.

    `cells[offsets[j]:offsets[j + 1]]` is group j: a component's cells (row-major), the listed goal cells
    (one group), or agent j's sequence. `group[r * cols + c]` is the component of cell (r, c) (-1 blocked;
    components only). `shift` is the obs radius of the listed-cells quirk.
    """

    kind: int
    cells: np.ndarray  # (m, 2) int64
    offsets: np.ndarray  # (groups + 1,) int64
    group: np.ndarray  # (rows * cols,) int64, or (0,)
    cols: int  # the map's width (group's row stride)
    shift: int = 0

    @classmethod
    def for_map(cls, free: np.ndarray, possible_goals: np.ndarray | None, obs_radius: int) -> GoalPool:
        """Draws over components, or over `possible_goals` (the map's restricted goal cells) when it has them."""
        if possible_goals is not None:
            cells = np.array(possible_goals, dtype=np.int64).reshape(-1, 2)
            offsets = np.array([0, len(cells)], dtype=np.int64)
            return cls(DRAW_LISTED, cells, offsets, np.zeros(0, np.int64), free.shape[1], obs_radius)
        labels = connected_components(free).ravel()
        order = np.argsort(labels, kind="stable")  # row-major within each label
        order = order[labels[order] >= 0]
        cols = free.shape[1]
        cells = np.stack([order // cols, order % cols], axis=1).astype(np.int64)
        counts = np.bincount(labels[order], minlength=int(labels.max()) + 1 if labels.size else 0)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        return cls(DRAW_COMPONENT, cells, offsets, labels.astype(np.int64), cols)

    @classmethod
    def for_sequences(cls, sequences: tuple[np.ndarray, ...], cols: int) -> GoalPool:
        """Each agent's own list of goals, in order."""
        cells = np.concatenate([np.asarray(s, dtype=np.int64).reshape(-1, 2) for s in sequences])
        offsets = np.concatenate([[0], np.cumsum([len(s) for s in sequences])]).astype(np.int64)
        return cls(DRAW_SEQUENCE, cells, offsets, np.zeros(0, np.int64), cols)


def seed_generators(seed: int, num_agents: int) -> np.ndarray:
    """(n, 6) uint64: agent i's `default_rng(seed_i)`, the seeds drawn from `default_rng(seed)` as POGEMA does."""
    seeds = np.random.default_rng(seed).integers(np.iinfo(np.int32).max, size=num_agents)
    return np.array([pack_generator(np.random.default_rng(s)) for s in seeds], dtype=np.uint64).reshape(-1, 6)


def pack_generator(rng: np.random.Generator) -> np.ndarray:
    """A numpy PCG64 generator's whole state as 6 uint64 words (the form the compiled draws advance)."""
    st = rng.bit_generator.state
    if st["bit_generator"] != "PCG64":
        raise ValueError(f"only PCG64 generators can be packed, got {st['bit_generator']}")
    s, inc = st["state"]["state"], st["state"]["inc"]
    words = [s >> 64, s & _MASK64, inc >> 64, inc & _MASK64, st["has_uint32"], st["uinteger"]]
    return np.array(words, dtype=np.uint64)


def unpack_generator(words: np.ndarray) -> np.random.Generator:
    """The numpy generator of 6 packed words (the inverse of `pack_generator`)."""
    w = [int(x) for x in words]
    bit_generator = np.random.PCG64()
    bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": (w[0] << 64) | w[1], "inc": (w[2] << 64) | w[3]},
        "has_uint32": w[4],
        "uinteger": w[5],
    }
    return np.random.Generator(bit_generator)


@njit(cache=True, inline="always")
def _mul64(a, b):
    """The 128-bit product of two uint64 as (hi, lo)."""
    a_lo, a_hi = a & _LOW32, a >> np.uint64(32)
    b_lo, b_hi = b & _LOW32, b >> np.uint64(32)
    lo_lo = a_lo * b_lo
    mid1 = a_hi * b_lo + (lo_lo >> np.uint64(32))
    mid2 = a_lo * b_hi + (mid1 & _LOW32)
    hi = a_hi * b_hi + (mid1 >> np.uint64(32)) + (mid2 >> np.uint64(32))
    lo = (mid2 << np.uint64(32)) | (lo_lo & _LOW32)
    return hi, lo


@njit(cache=True)
def pcg64_next64(g):
    """Advance packed generator `g` (6 uint64) one PCG64 step and return numpy's 64-bit output (XSL-RR)."""
    hi, lo = _mul64(g[1], _MULT_LO)
    hi = hi + g[0] * _MULT_LO + g[1] * _MULT_HI
    lo2 = lo + g[3]
    carry = np.uint64(1) if lo2 < lo else np.uint64(0)
    g[0] = hi + g[2] + carry
    g[1] = lo2
    rot = g[0] >> np.uint64(58)
    x = g[0] ^ g[1]
    return (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63)))


@njit(cache=True)
def pcg64_next32(g):
    """numpy's `next_uint32` for PCG64: half of a 64-bit output, the other half kept for the next call."""
    if g[4] != 0:
        g[4] = np.uint64(0)
        return g[5]
    x = pcg64_next64(g)
    g[4] = np.uint64(1)
    g[5] = x >> np.uint64(32)
    return x & _LOW32


@njit(cache=True)
def bounded_below(g, k):
    """A uniform integer in [0, k), 1 <= k < 2**32, as numpy's `Generator.integers(0, k)` draws it (Lemire)."""
    if k == 1:
        return np.int64(0)
    bound = np.uint64(k)
    m = pcg64_next32(g) * bound
    leftover = m & _LOW32
    if leftover < bound:
        threshold = ((_LOW32 + np.uint64(1)) - bound) % bound
        while leftover < threshold:
            m = pcg64_next32(g) * bound
            leftover = m & _LOW32
    return np.int64(m >> np.uint64(32))


@njit(cache=True)
def draw_next_goals(kind, cells, offsets, group, cols, shift, positions, goals, generators):
    """Give every agent on its goal its next goal, in place; returns how many were on their goal (arrivals)."""
    count = 0
    for i in range(positions.shape[0]):
        r, c = positions[i, 0], positions[i, 1]
        if r != goals[i, 0] or c != goals[i, 1]:
            continue
        count += 1
        g = generators[i]
        if kind == DRAW_SEQUENCE:
            start, size = offsets[i], offsets[i + 1] - offsets[i]
            index = (np.int64(g[0]) + 1) % size
            g[0] = np.uint64(index)
            goals[i, 0], goals[i, 1] = cells[start + index, 0], cells[start + index, 1]
            continue
        if kind == DRAW_LISTED:
            start, size, avoid_r, avoid_c = offsets[0], offsets[1] - offsets[0], r + shift, c + shift
        else:
            j = group[r * cols + c]
            start, size, avoid_r, avoid_c = offsets[j], offsets[j + 1] - offsets[j], r, c
            if size == 1:
                continue  # POGEMA would redraw forever
        while True:
            k = start + bounded_below(g, size)
            if cells[k, 0] != avoid_r or cells[k, 1] != avoid_c:
                break
        goals[i, 0], goals[i, 1] = cells[k, 0], cells[k, 1]
    return count


def reference_next_goal(
    rng: np.random.Generator, pool: GoalPool, agent: int, position: tuple[int, int], sequence_index: int = 0
) -> tuple[tuple[int, int], int]:
    """Plain-numpy twin of one draw of `draw_next_goals`: (next goal, next sequence index), POGEMA's own calls."""
    if pool.kind == DRAW_SEQUENCE:
        cells = pool.cells[pool.offsets[agent] : pool.offsets[agent + 1]]
        index = (sequence_index + 1) % len(cells)
        return (int(cells[index, 0]), int(cells[index, 1])), index
    if pool.kind == DRAW_LISTED:
        candidates = [tuple(int(x) for x in cell) for cell in pool.cells]
        avoid = (position[0] + pool.shift, position[1] + pool.shift)
    else:
        j = int(pool.group[position[0] * pool.cols + position[1]])
        candidates = [tuple(int(x) for x in cell) for cell in pool.cells[pool.offsets[j] : pool.offsets[j + 1]]]
        avoid = position
        if len(candidates) == 1:
            return position, 0
    goal = tuple(int(x) for x in rng.choice(candidates, 1)[0])
    while goal == avoid:
        goal = tuple(int(x) for x in rng.choice(candidates, 1)[0])
    return (goal[0], goal[1]), 0


def upcoming_goals(pool: GoalPool, goals: np.ndarray, generators: np.ndarray, count: int) -> np.ndarray:
    """(n, count, 2) int64: each agent's next `count` goals after its current one, as its generator will draw
    them (an agent draws its next goal standing on the one it reached). What a planner told the future goals
    knows (the benchmark's `ProvideFutureTargetsWrapper` gives RHCR and MATS-LP these); the state is untouched."""
    n = len(goals)
    out = np.empty((n, count, 2), dtype=np.int64)
    at, gens = np.array(goals, dtype=np.int64), np.array(generators, dtype=np.uint64)
    for k in range(count):
        nxt = at.copy()
        draw_next_goals(pool.kind, pool.cells, pool.offsets, pool.group, pool.cols, pool.shift, at, nxt, gens)
        out[:, k] = nxt
        at = nxt
    return out

"""A tiny counter-based generator (SplitMix64) whose whole state is one uint64 word.

The core keeps it inside the env state, so a snapshot copies the randomness too and compiled code
draws from it without Python. `random_u64`/`random_below` are compiled; the `py_` twins are the
plain-Python oracle used by the reference transition and the tests.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_MASK = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15
_MIX1 = 0xBF58476D1CE4E5B9
_MIX2 = 0x94D049BB133111EB


@njit(cache=True, inline="always")
def random_u64(rng: np.ndarray) -> np.uint64:
    """Advance `rng` (a (1,) uint64 array) and return the next 64-bit output."""
    z = rng[0] + np.uint64(_GOLDEN)
    rng[0] = z
    z = (z ^ (z >> np.uint64(30))) * np.uint64(_MIX1)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(_MIX2)
    return z ^ (z >> np.uint64(31))


@njit(cache=True, inline="always")
def random_below(rng: np.ndarray, k: int) -> int:
    """A uniform integer in [0, k) for 1 <= k < 2**32 (multiply-shift on the top 32 bits)."""
    return int(((random_u64(rng) >> np.uint64(32)) * np.uint64(k)) >> np.uint64(32))


@njit(cache=True, inline="always")
def random_unit(rng: np.ndarray) -> float:
    """A uniform float in [0, 1) with 53 random bits."""
    return float(random_u64(rng) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, inline="always")
def shuffle(values: np.ndarray, count: int, rng: np.ndarray) -> None:
    """Shuffle `values[:count]` in place, uniformly (Fisher-Yates from the last element down)."""
    for k in range(count - 1, 0, -1):
        j = random_below(rng, k + 1)
        tmp = values[k]
        values[k] = values[j]
        values[j] = tmp


def py_random_u64(rng: list[int]) -> int:
    """Plain-Python twin of `random_u64`; `rng` is a one-element list of ints."""
    z = (rng[0] + _GOLDEN) & _MASK
    rng[0] = z
    z = ((z ^ (z >> 30)) * _MIX1) & _MASK
    z = ((z ^ (z >> 27)) * _MIX2) & _MASK
    return z ^ (z >> 31)


def py_random_below(rng: list[int], k: int) -> int:
    """Plain-Python twin of `random_below`."""
    return ((py_random_u64(rng) >> 32) * k) >> 32


def new_rng(seed: int) -> np.ndarray:
    """A generator state from any non-negative integer seed (mixed once, so nearby seeds diverge)."""
    state = [int(seed) & _MASK]
    return np.array([py_random_u64(state)], dtype=np.uint64)

"""A warehouse-like grid of any size, for lifelong MAPF at scale (`benchmarks/lifelong_scale.py`).

Shelf blocks (obstacles, `shelf_rows` x `shelf_cols`) in a regular pattern, separated by aisles of width
`aisle` and kept `margin` cells off the border. Every free cell beside a shelf is a goal-only cell (`$`,
where tasks are: the pick faces), every other free cell a start-only cell (`@`), in POGEMA's encoding of
restricted cells (`envs.grid`), so POGEMA's placement and its lifelong goal draws both apply. The layout
follows the shape of the League of Robot Runners' and the benchmark's warehouse maps (rows of shelves with
task cells on their faces), generated rather than copied.
"""

from __future__ import annotations

import numpy as np

from envs.errors import GridError
from envs.grid import Grid


def warehouse_grid(
    rows: int = 256, cols: int = 256, shelf_rows: int = 2, shelf_cols: int = 8, aisle: int = 3, margin: int = 4
) -> Grid:
    """The warehouse map of that size and pattern, with its goal-only pick faces and start-only aisles."""
    for name, value, low in (
        ("rows", rows, 4), ("cols", cols, 4), ("shelf_rows", shelf_rows, 1), ("shelf_cols", shelf_cols, 1),
        ("aisle", aisle, 1), ("margin", margin, 1),
    ):  # fmt: skip
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= 4096:
            raise GridError(f"warehouse_grid: {name} must be an integer in [{low}, 4096], got {value!r}")
    shelf = np.zeros((rows, cols), dtype=bool)
    for r in range(margin, rows - margin - shelf_rows + 1, shelf_rows + aisle):
        for c in range(margin, cols - margin - shelf_cols + 1, shelf_cols + aisle):
            shelf[r : r + shelf_rows, c : c + shelf_cols] = True
    beside = np.zeros_like(shelf)
    beside[1:] |= shelf[:-1]
    beside[:-1] |= shelf[1:]
    beside[:, 1:] |= shelf[:, :-1]
    beside[:, :-1] |= shelf[:, 1:]
    text = np.where(shelf, "#", np.where(beside, "$", "@"))
    return Grid.from_string("\n".join("".join(line) for line in text), name=f"warehouse-{rows}x{cols}")

"""Random mazes like the POGEMA benchmark's (17-21 cells a side, walls along a lattice), every free cell reachable.

The benchmark's mazes (pogema-toolbox's maze generator, as its `02-mazes` maps show) put walls on a lattice:
posts on the cells of odd row and odd column, and wall segments of two cells joining neighbouring posts, grown
as short random walks that tend to go straight. This generator draws mazes of that kind with its own rule, and
one guarantee theirs lacks: the walls never close a loop (a segment joins two posts only when they are not
already joined by walls, the border counting as one post), so the free cells form one 4-connected component
and every goal is reachable from every start.

    maze_grid(rows=21, cols=19, density=0.3, wall_length=4, go_straight=0.8, seed=7)

- `rows`, `cols`: odd, at least 3 (posts at odd cells: an odd side puts the border on the lattice);
- `density`: walls are grown until round(density x rows x cols) cells are blocked, or no walk can grow any more;
- `wall_length`: the most segments one walk adds after its starting post;
- `go_straight`: the chance that a walk keeps its direction when it can (else a uniform other direction).

Deterministic given `seed` (one `numpy.random.default_rng(seed)`).
"""

from __future__ import annotations

import numbers

import numpy as np

from envs.errors import GridError
from envs.grid import Grid

DIRECTIONS = ((-1, 0), (0, 1), (1, 0), (0, -1))
MAX_SIDE = 1025
STARTS_PER_POST = 8  # walks started per post at most, before the density is given up as out of reach


def _odd_side(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 3 <= int(value) <= MAX_SIDE:
        raise GridError(f"maze_grid: {name} must be an odd integer in [3, {MAX_SIDE}], got {value!r}")
    if int(value) % 2 == 0:
        raise GridError(f"maze_grid: {name} must be odd (walls run between posts on odd cells), got {value}")
    return int(value)


def _fraction(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 <= float(value) <= 1.0:
        raise GridError(f"maze_grid: {name} must be a number in [0, 1], got {value!r}")
    return float(value)


class _Walls:
    """The wall cells and a union-find over posts (index r * cols + c of the post's cell; the border is -1)."""

    def __init__(self, rows: int, cols: int):
        self.rows, self.cols = rows, cols
        self.blocked = np.zeros((rows, cols), dtype=bool)
        self.parent: dict[int, int] = {}
        self.count = 0

    def find(self, node: int) -> int:
        root = node
        while self.parent.get(root, root) != root:
            root = self.parent[root]
        while node != root:  # path compression
            step = self.parent[node]
            self.parent[node] = root
            node = step
        return root

    def block(self, r: int, c: int) -> None:
        if not self.blocked[r, c]:
            self.blocked[r, c] = True
            self.count += 1

    def target(self, r: int, c: int, dr: int, dc: int) -> tuple[int, int, int]:
        """(gap row, gap col, node) of the segment from post (r, c) in direction (dr, dc); node -1: the border."""
        gr, gc = r + dr, c + dc
        nr, nc = r + 2 * dr, c + 2 * dc
        inside = 0 <= nr < self.rows and 0 <= nc < self.cols
        return gr, gc, nr * self.cols + nc if inside else -1

    def can_join(self, post: int, node: int) -> bool:
        return self.find(post) != self.find(node)

    def join(self, post: int, gap: tuple[int, int], node: int) -> None:
        self.parent[self.find(post)] = self.find(node)
        self.block(*gap)
        if node >= 0:
            self.block(*divmod(node, self.cols))


def maze_grid(
    rows: int, cols: int, *, density: float, wall_length: int, go_straight: float, seed: int, name: str = ""
) -> Grid:
    """A `rows` x `cols` maze whose free cells are one 4-connected component (see the module docstring)."""
    rows, cols = _odd_side(rows, "rows"), _odd_side(cols, "cols")
    density, go_straight = _fraction(density, "density"), _fraction(go_straight, "go_straight")
    if isinstance(wall_length, bool) or not isinstance(wall_length, numbers.Integral) or not 0 <= wall_length <= 4096:
        raise GridError(f"maze_grid: wall_length must be an integer in [0, 4096], got {wall_length!r}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise GridError(f"maze_grid: seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    walls = _Walls(rows, cols)
    posts = [(r, c) for r in range(1, rows, 2) for c in range(1, cols, 2)]
    wanted = int(round(density * rows * cols))
    for _ in range(STARTS_PER_POST * len(posts)):
        if walls.count >= wanted:
            break
        r, c = posts[int(rng.integers(len(posts)))]
        walls.block(r, c)
        _walk(walls, r, c, int(wall_length), go_straight, rng)
    label = name or f"maze-{rows}x{cols}-d{density:g}-w{wall_length}-g{go_straight:g}-s{seed}"
    return Grid(~walls.blocked, name=label)


def _walk(walls: _Walls, r: int, c: int, length: int, go_straight: float, rng: np.random.Generator) -> None:
    """Grow a wall from post (r, c): up to `length` segments, each to a post (or the border) not yet joined."""
    last = -1
    for _ in range(length):
        post = r * walls.cols + c
        allowed = []
        for d, (dr, dc) in enumerate(DIRECTIONS):
            gr, gc, node = walls.target(r, c, dr, dc)
            if not walls.blocked[gr, gc] and walls.can_join(post, node):
                allowed.append(d)
        if not allowed:
            return
        if last in allowed and (len(allowed) == 1 or rng.random() < go_straight):
            d = last
        else:
            others = [d for d in allowed if d != last]
            d = others[int(rng.integers(len(others)))]
        dr, dc = DIRECTIONS[d]
        gr, gc, node = walls.target(r, c, dr, dc)
        walls.join(post, (gr, gc), node)
        if node < 0:  # reached the border
            return
        r, c, last = r + 2 * dr, c + 2 * dc, d

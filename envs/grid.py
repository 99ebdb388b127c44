"""Grids: 4-connected maps of free and blocked cells, in POGEMA's text form and MovingAI's `.map` form."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from envs.errors import GridError

FREE_CHAR = "."
BLOCKED_CHAR = "#"
# MovingAI: '.', 'G' and 'S' are passable; '@', 'O', 'T' (trees) and 'W' (water) are not.
_MOVINGAI_FREE = frozenset(".GS")
_MOVINGAI_BLOCKED = frozenset("@OTW")
_TEXT_FREE = frozenset(".")
_TEXT_BLOCKED = frozenset("#@")


def _parse_rows(rows: list[str], free_chars: frozenset, blocked_chars: frozenset, source: str) -> np.ndarray:
    if not rows:
        raise GridError(f"{source}: the map is empty (no rows)")
    width = len(rows[0])
    if width == 0:
        raise GridError(f"{source}: the map is empty (row 0 has no cells)")
    free = np.zeros((len(rows), width), dtype=bool)
    for r, line in enumerate(rows):
        if len(line) != width:
            raise GridError(f"{source}: ragged rows: row {r} has {len(line)} cells, row 0 has {width}")
        for c, ch in enumerate(line):
            if ch in free_chars:
                free[r, c] = True
            elif ch not in blocked_chars:
                allowed = "".join(sorted(free_chars | blocked_chars))
                raise GridError(
                    f"{source}: unknown character {ch!r} at row {r}, column {c}; expected one of {allowed!r}"
                )
    return free


@dataclass(frozen=True, eq=False)
class Grid:
    """A rows x cols map; `free[r, c]` is True where an agent may stand. Immutable once built."""

    free: np.ndarray  # (rows, cols) bool, read-only
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        arr = np.asarray(self.free)
        if arr.ndim != 2 or arr.size == 0:
            raise GridError(f"a grid needs a non-empty 2-D array of cells, got shape {arr.shape}")
        arr = np.array(arr, dtype=bool, copy=True)
        arr.flags.writeable = False
        object.__setattr__(self, "free", arr)

    @classmethod
    def from_string(cls, text: str, name: str = "") -> Grid:
        """Parse POGEMA's text form: `.` free, `#` blocked (`@` also read as blocked), one line per row.

        Blank lines and surrounding whitespace on each line are ignored.
        """
        rows = [line.strip() for line in text.strip().splitlines() if line.strip()]
        return cls(_parse_rows(rows, _TEXT_FREE, _TEXT_BLOCKED, name or "map text"), name=name)

    @classmethod
    def from_movingai(cls, path: str | Path) -> Grid:
        """Load a MovingAI `.map` file (header `type`, `height`, `width`, then `map`)."""
        path = Path(path)
        lines = path.read_text().splitlines()
        header: dict[str, str] = {}
        body_start = None
        for i, line in enumerate(lines):
            key, _, value = line.strip().partition(" ")
            if key.lower() == "map":
                body_start = i + 1
                break
            if key:
                header[key.lower()] = value.strip()
        if body_start is None:
            raise GridError(f"{path}: no 'map' line: not a MovingAI .map file")
        try:
            height, width = int(header["height"]), int(header["width"])
        except (KeyError, ValueError):
            raise GridError(f"{path}: the header needs integer 'height' and 'width' lines, got {header}") from None
        rows = [line.rstrip("\r\n") for line in lines[body_start:] if line.strip()]
        if len(rows) != height:
            raise GridError(f"{path}: header says height {height}, the map has {len(rows)} rows")
        grid = cls(_parse_rows(rows, _MOVINGAI_FREE, _MOVINGAI_BLOCKED, str(path)), name=path.stem)
        if grid.cols != width:
            raise GridError(f"{path}: header says width {width}, the map rows have {grid.cols} cells")
        return grid

    @classmethod
    def from_obstacles(cls, obstacles: np.ndarray, name: str = "") -> Grid:
        """Build from a 0/1 array where 1 marks a blocked cell (POGEMA's `obstacles`)."""
        return cls(np.asarray(obstacles) == 0, name=name)

    def to_string(self) -> str:
        """POGEMA's text form; `Grid.from_string(g.to_string())` equals `g`."""
        return "\n".join("".join(FREE_CHAR if f else BLOCKED_CHAR for f in row) for row in self.free)

    @property
    def shape(self) -> tuple[int, int]:
        rows, cols = self.free.shape
        return rows, cols

    @property
    def rows(self) -> int:
        return self.free.shape[0]

    @property
    def cols(self) -> int:
        return self.free.shape[1]

    @property
    def num_free(self) -> int:
        return int(self.free.sum())

    def in_bounds(self, row: int, col: int) -> bool:
        return 0 <= row < self.rows and 0 <= col < self.cols

    def components(self) -> np.ndarray:
        """Label of each free cell's 4-connected component (0, 1, ...); -1 on blocked cells."""
        return connected_components(self.free)

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Grid)
            and self.free.shape == other.free.shape
            and bool(np.array_equal(self.free, other.free))
        )

    def __hash__(self) -> int:
        return hash((self.free.shape, self.free.tobytes()))

    def __repr__(self) -> str:
        label = f" {self.name!r}" if self.name else ""
        return f"Grid{label}({self.rows}x{self.cols}, {self.num_free} free)"


def connected_components(free: np.ndarray) -> np.ndarray:
    """4-connected component labels of the True cells of `free`, numbered in row-major order of first cell."""
    rows, cols = free.shape
    labels = np.full((rows, cols), -1, dtype=np.int64)
    current = 0
    for r0 in range(rows):
        for c0 in range(cols):
            if not free[r0, c0] or labels[r0, c0] >= 0:
                continue
            labels[r0, c0] = current
            stack = [(r0, c0)]
            while stack:
                r, c = stack.pop()
                for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    nr, nc = r + dr, c + dc
                    if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc] and labels[nr, nc] < 0:
                        labels[nr, nc] = current
                        stack.append((nr, nc))
            current += 1
    return labels

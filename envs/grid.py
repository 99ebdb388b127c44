"""Grids: 4-connected maps of free and blocked cells, in POGEMA's text form and MovingAI's `.map` form.

POGEMA 1.4's text form (`GridConfig.str_map_to_list`) has, besides `.` (free) and `#` (blocked), three
more free cells that restrict where its placement may put agents: `@` a possible start only, `$` a
possible goal only, `!` neither. A map with any of them lists its possible starts (`.` and `@`) and
possible goals (`.` and `$`) row by row; a map with none has no lists, and then any free cell may be
either (`Grid.possible_starts` / `possible_goals` are None).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from envs.errors import GridError

FREE_CHAR = "."  # free: a possible start and a possible goal
BLOCKED_CHAR = "#"
START_ONLY_CHAR = "@"  # free, a possible start only (POGEMA's special cells)
GOAL_ONLY_CHAR = "$"  # free, a possible goal only
NEITHER_CHAR = "!"  # free, neither a possible start nor a possible goal
SPECIAL_CHARS = frozenset(START_ONLY_CHAR + GOAL_ONLY_CHAR + NEITHER_CHAR)
# MovingAI: '.', 'G' and 'S' are passable; '@', 'O', 'T' (trees) and 'W' (water) are not.
_MOVINGAI_FREE = frozenset(".GS")
_MOVINGAI_BLOCKED = frozenset("@OTW")
_TEXT_FREE = frozenset(FREE_CHAR) | SPECIAL_CHARS
_TEXT_BLOCKED = frozenset(BLOCKED_CHAR)


def read_text(path: Path, error: type[Exception]) -> str:
    """The UTF-8 text of `path`, or `error` in one line (missing, unreadable, not UTF-8)."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise error(f"{path}: cannot read it ({exc.strerror or type(exc).__name__})") from None


def _parse_rows(rows: list[str], free_chars: frozenset, blocked_chars: frozenset, source: str) -> np.ndarray:
    """The (rows, cols) free mask of the rows of a map text; `GridError` on ragged rows or an unknown character."""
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
                hint = (
                    " (POGEMA's agent and target letters are not map cells here: give the starts and goals to "
                    "envs.Scenario)"
                    if ch.isascii() and ch.isalpha() and free_chars == _TEXT_FREE
                    else ""
                )
                raise GridError(
                    f"{source}: unknown character {ch!r} at row {r}, column {c}; expected one of {allowed!r}{hint}"
                )
    return free


def _possible_cells(rows: list[str], allowed: str) -> np.ndarray:
    """The (row, col) cells, row by row, whose character is one of `allowed`, as an (n, 2) int64 array."""
    cells = [(r, c) for r, line in enumerate(rows) for c, ch in enumerate(line) if ch in allowed]
    return np.asarray(cells, dtype=np.int64).reshape(-1, 2)


def _checked_cells(cells: object, free: np.ndarray, what: str) -> np.ndarray | None:
    """`cells` as a read-only (n, 2) int64 array of distinct free cells, or None; `GridError` if it is not."""
    if cells is None:
        return None
    try:
        arr = np.array(cells, dtype=np.int64, copy=True)
    except (TypeError, ValueError):
        raise GridError(f"{what} must be a sequence of (row, col) pairs of integers") from None
    if arr.size == 0:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise GridError(f"{what} must be a sequence of (row, col) pairs, got an array of shape {arr.shape}")
    rows, cols = free.shape
    seen: set[tuple[int, int]] = set()
    for r, c in arr.tolist():
        if not (0 <= r < rows and 0 <= c < cols):
            raise GridError(f"{what}: cell ({r}, {c}) is off the {rows}x{cols} grid")
        if not free[r, c]:
            raise GridError(f"{what}: cell ({r}, {c}) is blocked")
        if (r, c) in seen:
            raise GridError(f"{what}: cell ({r}, {c}) is listed twice")
        seen.add((r, c))
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class Grid:
    """A rows x cols map; `free[r, c]` is True where an agent may stand. Immutable once built.

    `possible_starts` / `possible_goals`: where POGEMA's placement may put starts and goals, as
    (n, 2) int64 arrays of distinct free cells in the order POGEMA lists them (row by row from the
    map text), or None (any free cell, the default placement). They come from the special cells of
    the text form (`@`, `$`, `!`); see `envs.generators.pogema` for how placement uses them.
    """

    free: np.ndarray  # (rows, cols) bool, read-only
    name: str = field(default="", compare=False)
    possible_starts: np.ndarray | None = None  # (n, 2) int64, read-only; None: unrestricted
    possible_goals: np.ndarray | None = None  # (m, 2) int64, read-only; None: unrestricted

    def __post_init__(self) -> None:
        try:
            arr = np.asarray(self.free)
        except (TypeError, ValueError):
            raise GridError("a grid needs a 2-D array of cells (True = free)") from None
        if arr.ndim != 2 or arr.size == 0:
            raise GridError(f"a grid needs a non-empty 2-D array of cells, got shape {arr.shape}")
        if arr.dtype.kind not in "biuf" or (arr.dtype.kind != "b" and not np.isin(arr, (0, 1)).all()):
            raise GridError(
                f"a grid's cells must be bool (True = free) or 0/1, got {arr.dtype}; for map text use Grid.from_string"
            )
        arr = np.array(arr, dtype=bool, copy=True)
        arr.flags.writeable = False
        object.__setattr__(self, "free", arr)
        starts = _checked_cells(self.possible_starts, arr, "possible_starts")
        goals = _checked_cells(self.possible_goals, arr, "possible_goals")
        if (starts is None) != (goals is None):
            raise GridError("give both possible_starts and possible_goals, or neither (POGEMA lists both)")
        object.__setattr__(self, "possible_starts", starts)
        object.__setattr__(self, "possible_goals", goals)

    @classmethod
    def from_string(cls, text: str, name: str = "") -> Grid:
        """Parse POGEMA's text form, one line per row: `.` free, `#` blocked, and the special free cells
        `@` (a possible start only), `$` (a possible goal only) and `!` (neither).

        With any special cell the grid lists its possible starts (`.` and `@`) and goals (`.` and `$`)
        row by row, as POGEMA 1.4's `GridConfig.str_map_to_list` does; without one both are None.
        Blank lines and surrounding whitespace on each line are ignored.
        """
        if not isinstance(text, str):
            raise GridError(f"map text must be a str (one line per row), got {type(text).__name__}")
        rows = [line.strip() for line in text.strip().splitlines() if line.strip()]
        free = _parse_rows(rows, _TEXT_FREE, _TEXT_BLOCKED, name or "map text")
        if not any(ch in SPECIAL_CHARS for line in rows for ch in line):
            return cls(free, name=name)
        starts = _possible_cells(rows, FREE_CHAR + START_ONLY_CHAR)
        goals = _possible_cells(rows, FREE_CHAR + GOAL_ONLY_CHAR)
        return cls(free, name=name, possible_starts=starts, possible_goals=goals)

    @classmethod
    def from_movingai(cls, path: str | Path) -> Grid:
        """Load a MovingAI `.map` file (header `type`, `height`, `width`, then `map`)."""
        path = Path(path)
        return cls.from_movingai_text(read_text(path, GridError), name=path.stem, source=str(path))

    @classmethod
    def from_movingai_text(cls, text: str, name: str = "", source: str = "") -> Grid:
        """Parse a MovingAI `.map` file's text; `source` names it in errors (default: `name`)."""
        source = source or name or "MovingAI map text"
        lines = text.splitlines()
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
            raise GridError(f"{source}: no 'map' line: not a MovingAI .map file")
        try:
            height, width = int(header["height"]), int(header["width"])
        except (KeyError, ValueError):
            raise GridError(f"{source}: the header needs integer 'height' and 'width' lines, got {header}") from None
        rows = [line.rstrip("\r\n") for line in lines[body_start:] if line.strip()]
        if len(rows) != height:
            raise GridError(f"{source}: header says height {height}, the map has {len(rows)} rows")
        grid = cls(_parse_rows(rows, _MOVINGAI_FREE, _MOVINGAI_BLOCKED, source), name=name)
        if grid.cols != width:
            raise GridError(f"{source}: header says width {width}, the map rows have {grid.cols} cells")
        return grid

    @classmethod
    def from_obstacles(cls, obstacles: np.ndarray, name: str = "") -> Grid:
        """Build from a 0/1 array where 1 marks a blocked cell (POGEMA's `obstacles`)."""
        return cls(np.asarray(obstacles) == 0, name=name)

    def to_string(self) -> str:
        """POGEMA's text form; `Grid.from_string(g.to_string())` equals `g` for a grid read from text.

        Without possible cells: `.` and `#` only. With them, each free cell is written `.` (a possible
        start and goal), `@` (start only), `$` (goal only) or `!` (neither).
        """
        if self.possible_starts is None or self.possible_goals is None:
            return "\n".join("".join(FREE_CHAR if f else BLOCKED_CHAR for f in row) for row in self.free)
        chars = np.where(self.free, NEITHER_CHAR, BLOCKED_CHAR).astype("<U1")
        is_start = np.zeros(self.shape, dtype=bool)
        is_goal = np.zeros(self.shape, dtype=bool)
        is_start[tuple(self.possible_starts.T)] = True
        is_goal[tuple(self.possible_goals.T)] = True
        chars[is_start & is_goal] = FREE_CHAR
        chars[is_start & ~is_goal] = START_ONLY_CHAR
        chars[~is_start & is_goal] = GOAL_ONLY_CHAR
        return "\n".join("".join(row) for row in chars)

    @property
    def has_possible_cells(self) -> bool:
        """Whether the map restricts starts and goals to lists of cells (POGEMA's `@`, `$`, `!`)."""
        return self.possible_starts is not None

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
            and _same_cells(self.possible_starts, other.possible_starts)
            and _same_cells(self.possible_goals, other.possible_goals)
        )

    def __hash__(self) -> int:
        if self.possible_starts is None or self.possible_goals is None:
            return hash((self.free.shape, self.free.tobytes()))
        return hash(
            (self.free.shape, self.free.tobytes(), self.possible_starts.tobytes(), self.possible_goals.tobytes())
        )

    def __repr__(self) -> str:
        label = f" {self.name!r}" if self.name else ""
        cells = ""
        if self.possible_starts is not None and self.possible_goals is not None:
            cells = f", {len(self.possible_starts)} possible starts, {len(self.possible_goals)} possible goals"
        return f"Grid{label}({self.rows}x{self.cols}, {self.num_free} free{cells})"


def _same_cells(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.shape == b.shape and bool(np.array_equal(a, b))


def connected_components(free: np.ndarray) -> np.ndarray:
    """4-connected component labels of the True cells of `free`, numbered in row-major order of first cell.

    Compiled (`_label_components`); `reference_connected_components` is its plain-Python twin.
    """
    grid = np.ascontiguousarray(free, dtype=bool)
    labels = np.full(grid.shape, -1, dtype=np.int64)
    _label_components(grid, labels, np.empty(grid.size, dtype=np.int64))
    return labels


@njit(cache=True)
def _label_components(free, labels, stack):
    """Fill `labels` (rows, cols) int64, all -1 on entry: scan row-major, flood each new component with the next label."""
    rows, cols = free.shape
    current = 0
    for r0 in range(rows):
        for c0 in range(cols):
            if not free[r0, c0] or labels[r0, c0] >= 0:
                continue
            labels[r0, c0] = current
            stack[0] = r0 * cols + c0
            top = 1
            while top > 0:
                top -= 1
                r, c = stack[top] // cols, stack[top] % cols
                for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    nr, nc = r + dr, c + dc
                    if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc] and labels[nr, nc] < 0:
                        labels[nr, nc] = current
                        stack[top] = nr * cols + nc
                        top += 1
            current += 1


def reference_connected_components(free: np.ndarray) -> np.ndarray:
    """Plain-Python twin of `connected_components` (the oracle of its tests)."""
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

"""Grids: 4-connected maps of free and blocked cells, in POGEMA's text form and MovingAI's `.map` form.

POGEMA 1.4's text form (`GridConfig.str_map_to_list`) has, besides `.` (free) and `#` (blocked), three
more free cells that restrict where its placement may put agents: `@` a possible start only, `$` a
possible goal only, `!` neither. A map with any of them lists its possible starts (`.` and `@`) and
possible goals (`.` and `$`) row by row; a map with none has no lists, and then any free cell may be
either (`Grid.possible_starts` / `possible_goals` are None).
"""

from __future__ import annotations

import os
import stat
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
# The most bytes a map, scenario or benchmark file may hold: 16 MiB, far above the largest real one (MovingAI's
# largest maps are about 1 MB, den520d.map 66 KB, the POGEMA benchmark's largest file read 0.6 MB). A larger file
# is refused before it is read, so that /dev/zero or a huge sparse file cannot exhaust memory.
MAX_FILE_BYTES = 16 * 2**20
MAX_COORDINATE = 2**62  # cells past this are refused before int64 arithmetic could overflow
_HUGE = "must be (row, col) pairs of integers under 2**62 in size (a cell that far is off any grid)"
_FILE_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISLNK, "a symbolic link"),
)


def one_line(text: str) -> str:
    """`text` with its newlines and other unprintable characters escaped, so that a message stays on one line."""
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


def excerpt(text: str, limit: int = 80) -> str:
    """`repr` of `text`, cut to about `limit` characters: a file's line quoted in a one-line message."""
    return repr(text) if len(text) <= limit else f"{text[:limit]!r}..."


def require_str(value: object, what: str, error: type[Exception]) -> str:
    """`value` if it is a str, else `error` saying what `what` must be."""
    if not isinstance(value, str):
        raise error(f"{what} must be a str, got {type(value).__name__}")
    return value


def file_path(path: object, error: type[Exception]) -> Path:
    """`path` (a str or a str `os.PathLike`) as a Path, or `error` in one line."""
    try:
        name = os.fspath(path)  # type: ignore[call-overload]
    except TypeError:
        name = None
    if not isinstance(name, str):
        raise error(f"a file path must be a str or a pathlib.Path, got {type(path).__name__}")
    if "\0" in name:
        raise error(f"{one_line(name)}: a file path cannot hold a NUL character")
    return Path(name)


def _not_regular(info: os.stat_result, label: str, limit: int) -> str | None:
    """Why a file of status `info` is refused (not a regular file, over `limit` bytes), or None."""
    for test, kind in _FILE_KINDS:
        if test(info.st_mode):
            return f"{label}: {kind}, not a regular file; give the path of a file"
    if not stat.S_ISREG(info.st_mode):
        return f"{label}: not a regular file; give the path of a file"
    if info.st_size > limit:
        return too_large(label, limit)
    return None


def too_large(label: str, limit: int = MAX_FILE_BYTES) -> str:
    """The message refusing file `label` for holding more than `limit` bytes."""
    return (
        f"{label}: larger than {limit} bytes (envs.grid.MAX_FILE_BYTES), far more than any real map, scenario or "
        "benchmark file; refused unread"
    )


def read_bytes(path: object, error: type[Exception], limit: int = MAX_FILE_BYTES, follow_links: bool = True) -> bytes:
    """The bytes of the regular file `path`, at most `limit`, or `error` in one line: missing, unreadable, larger,
    or not a regular file. A folder, FIFO or device is refused from its status before it is opened (a FIFO would
    block, /dev/zero never ends); the file is opened non-blocking and the opened file checked again, so that one
    swapped in between is caught too. With `follow_links` False a symbolic link is refused as well."""
    where = file_path(path, error)
    label = one_line(str(where))
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    if not follow_links:
        flags |= getattr(os, "O_NOFOLLOW", 0)
    try:
        reason = _not_regular(os.stat(where) if follow_links else os.lstat(where), label, limit)
        if reason is None:
            with os.fdopen(os.open(where, flags), "rb") as handle:
                reason = _not_regular(os.fstat(handle.fileno()), label, limit)
                data = b"" if reason else handle.read(limit + 1)
    except OSError as exc:
        raise error(f"{label}: cannot read it ({exc.strerror or type(exc).__name__})") from None
    if reason is None and len(data) > limit:
        reason = too_large(label, limit)
    if reason is not None:
        raise error(reason)
    return data


def decode_text(data: bytes, label: str, error: type[Exception]) -> str:
    """`data` as UTF-8 text, or `error` in one line: not UTF-8, or binary (a NUL byte, which no text file holds)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{one_line(label)}: not UTF-8 text (byte {exc.start}); give a text file") from None
    nul = text.find("\0")
    if nul >= 0:
        raise error(f"{one_line(label)}: a binary file (a NUL character at {nul}), not text")
    return text


def read_text(path: object, error: type[Exception], limit: int = MAX_FILE_BYTES) -> str:
    """The UTF-8 text of the regular file `path`, or `error` in one line (see `read_bytes` and `decode_text`)."""
    return decode_text(read_bytes(path, error, limit), str(file_path(path, error)), error)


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


def cell_array(cells: object, what: str, error: type[Exception]) -> np.ndarray:
    """`cells` as a fresh (n, 2) int64 array (never the caller's own), or `error` in one line: (row, col) pairs of
    integers below `MAX_COORDINATE` in size. An integral float is accepted (0.7 is not truncated to 0); bools,
    strings, nan, infinities, huge integers, ragged or nested lists and anything else are refused."""
    try:
        raw = np.array(cells)
        items = None if isinstance(cells, np.ndarray) else np.array(cells, dtype=object)
    except (TypeError, ValueError, OverflowError, RecursionError):
        raise error(f"{what} must be a sequence of (row, col) pairs of integers") from None
    if raw.size == 0:
        raw = raw.reshape(0, 2)
    if raw.ndim != 2 or raw.shape[1] != 2:
        raise error(f"{what} must be a sequence of (row, col) pairs, got an array of shape {raw.shape}")
    if items is not None and any(isinstance(x, (bool, np.bool_)) for x in items.flat):
        raise error(f"{what} must be (row, col) pairs of integers, got a bool")
    if raw.dtype.kind == "O" and all(isinstance(x, int) for x in raw.flat):
        raise error(f"{what} {_HUGE}")  # Python ints past int64
    if raw.dtype.kind not in "iuf":
        raise error(f"{what} must be (row, col) pairs of integers, got {raw.dtype} values")
    if raw.dtype.kind == "f":
        bad = ~(np.isfinite(raw) & (raw == np.round(raw))).all(axis=1)
        if bad.any():
            raise error(f"{what} must be integer cells, got {raw[bad][0].tolist()}")
    if raw.size and ((raw >= MAX_COORDINATE) | (raw <= -MAX_COORDINATE)).any():
        raise error(f"{what} {_HUGE}")
    return raw.astype(np.int64)


def _bool_cells(cells: object, what: str, meaning: str) -> np.ndarray:
    """`cells` as a fresh bool array (any shape), or `GridError`: bools, or numbers that are each 0 or 1."""
    try:
        arr = np.asarray(cells)
    except (TypeError, ValueError, OverflowError, RecursionError):
        raise GridError(f"{what} must be a 2-D array of bools ({meaning}), not a ragged or odd sequence") from None
    if arr.dtype.kind not in "biuf" or (arr.dtype.kind != "b" and not np.isin(arr, (0, 1)).all()):
        raise GridError(f"{what} must be bool ({meaning}) or 0/1, got {arr.dtype}; for map text use Grid.from_string")
    return np.array(arr, dtype=bool, copy=True)


def _checked_cells(cells: object, free: np.ndarray, what: str) -> np.ndarray | None:
    """`cells` as a read-only (n, 2) int64 array of distinct free cells, or None; `GridError` if it is not."""
    if cells is None:
        return None
    arr = cell_array(cells, what, GridError)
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
        require_str(self.name, "a grid's name", GridError)
        arr = _bool_cells(self.free, "a grid's cells", "True = free")
        if arr.ndim != 2 or arr.size == 0:
            raise GridError(f"a grid needs a non-empty 2-D array of cells, got shape {arr.shape}")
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
        require_str(text, "map text", GridError)
        require_str(name, "a grid's name", GridError)
        rows = [line.strip() for line in text.strip().splitlines() if line.strip()]
        free = _parse_rows(rows, _TEXT_FREE, _TEXT_BLOCKED, one_line(name or "map text"))
        if not any(ch in SPECIAL_CHARS for line in rows for ch in line):
            return cls(free, name=name)
        starts = _possible_cells(rows, FREE_CHAR + START_ONLY_CHAR)
        goals = _possible_cells(rows, FREE_CHAR + GOAL_ONLY_CHAR)
        return cls(free, name=name, possible_starts=starts, possible_goals=goals)

    @classmethod
    def from_movingai(cls, path: str | os.PathLike[str]) -> Grid:
        """Load a MovingAI `.map` file (header `type`, `height`, `width`, then `map`).

        Only a regular file of at most `MAX_FILE_BYTES` bytes of UTF-8 text is read (`read_text`); anything
        else (missing, a folder, a FIFO, a device, binary) is a one-line `GridError`.
        """
        text = read_text(path, GridError)
        where = file_path(path, GridError)
        return cls.from_movingai_text(text, name=where.stem, source=str(where))

    @classmethod
    def from_movingai_text(cls, text: str, name: str = "", source: str = "") -> Grid:
        """Parse a MovingAI `.map` file's text; `source` names it in errors (default: `name`)."""
        require_str(text, "MovingAI map text", GridError)
        require_str(name, "a grid's name", GridError)
        source = one_line(require_str(source, "source", GridError) or name or "MovingAI map text")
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
            got = ", ".join(f"{key} {excerpt(header[key], 20)}" for key in ("height", "width") if key in header)
            raise GridError(
                f"{source}: the header needs integer 'height' and 'width' lines, got {got or 'neither'}"
            ) from None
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
        return cls(~_bool_cells(obstacles, "obstacles", "1 = blocked"), name=name)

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

"""Scenarios: a grid with one start and one goal per agent, validated so that nothing malformed reaches a kernel."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from envs.errors import ScenarioError
from envs.grid import Grid, cell_array, excerpt, file_path, one_line, read_text, require_str


@dataclass(frozen=True, eq=False)
class Scenario:
    """`n` agents on `grid`; agent i starts at `starts[i]` and must reach `goals[i]` (both `(row, col)`).

    Two optional fields matter only for lifelong MAPF (`on_target="restart"`, docs/lifelong.md):
    `goal_sequences`, each agent's list of goals in the order it gets them (POGEMA's `targets_xy` sequences,
    which the benchmark stores; `goal_sequences[i][0]` is `goals[i]`; a finished list starts over), and
    `goal_seed`, the seed of the per-agent generators that draw each next goal when there are no sequences
    (POGEMA's `GridConfig.seed`; None: drawn from the env's reset seed).
    """

    grid: Grid
    starts: np.ndarray  # (n, 2) int64, read-only
    goals: np.ndarray  # (n, 2) int64, read-only
    name: str = field(default="", compare=False)
    goal_sequences: tuple[np.ndarray, ...] | None = None  # n read-only (k_i, 2) int64 arrays, k_i >= 1
    goal_seed: int | None = None

    def __post_init__(self) -> None:
        _check_grid(self.grid)
        require_str(self.name, "a scenario's name", ScenarioError)
        starts = cell_array(self.starts, "starts", ScenarioError)
        goals = cell_array(self.goals, "goals", ScenarioError)
        if len(starts) != len(goals):
            raise ScenarioError(f"starts and goals differ in length: {len(starts)} starts, {len(goals)} goals")
        if len(starts) == 0:
            raise ScenarioError("a scenario needs at least one agent")
        if len(starts) > self.grid.num_free:
            raise ScenarioError(f"{len(starts)} agents but the grid has only {self.grid.num_free} free cells")
        for cells, what in ((starts, "start"), (goals, "goal")):
            seen: dict[tuple[int, int], int] = {}
            for i, (r, c) in enumerate(cells.tolist()):
                if not self.grid.in_bounds(r, c):
                    raise ScenarioError(
                        f"agent {i}: {what} ({r}, {c}) is off the {self.grid.rows}x{self.grid.cols} grid"
                    )
                if not self.grid.free[r, c]:
                    raise ScenarioError(f"agent {i}: {what} ({r}, {c}) is on an obstacle")
                if (r, c) in seen:
                    raise ScenarioError(f"agents {seen[(r, c)]} and {i} share the {what} cell ({r}, {c})")
                seen[(r, c)] = i
        labels = self.grid.components()
        for i in range(len(starts)):
            (sr, sc), (gr, gc) = starts[i], goals[i]
            if labels[sr, sc] != labels[gr, gc]:
                raise ScenarioError(f"agent {i}: goal ({gr}, {gc}) is unreachable from start ({sr}, {sc})")
        for arr in (starts, goals):
            arr.flags.writeable = False
        object.__setattr__(self, "starts", starts)
        object.__setattr__(self, "goals", goals)
        object.__setattr__(self, "goal_sequences", self._checked_sequences(labels))
        seed = self.goal_seed
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ScenarioError(f"goal_seed must be None or a non-negative integer, got {seed!r}")
        object.__setattr__(self, "goal_seed", None if seed is None else int(seed))

    def _checked_sequences(self, labels: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """The goal sequences as read-only int64 arrays, or a `ScenarioError` naming the first bad one."""
        given = self.goal_sequences
        if given is None:
            return None
        if isinstance(given, (str, bytes)) or not hasattr(given, "__len__") or len(given) != len(self.starts):
            raise ScenarioError(f"goal_sequences must hold one sequence of cells per agent ({len(self.starts)})")
        checked = []
        for i, sequence in enumerate(given):
            cells = cell_array(sequence, f"agent {i}'s goal sequence", ScenarioError)
            if len(cells) == 0 or not np.array_equal(cells[0], self.goals[i]):
                raise ScenarioError(
                    f"agent {i}'s goal sequence must start with its goal {tuple(self.goals[i].tolist())}"
                )
            inside = (cells[:, 0] >= 0) & (cells[:, 0] < self.grid.rows) & (cells[:, 1] >= 0)
            inside &= cells[:, 1] < self.grid.cols
            ok = inside.copy()
            ok[inside] = labels[cells[inside, 0], cells[inside, 1]] == labels[tuple(self.starts[i])]
            if not ok.all():
                k = int(np.flatnonzero(~ok)[0])
                raise ScenarioError(
                    f"agent {i}'s goal {k} {tuple(cells[k].tolist())} is off the map, blocked or unreachable"
                )
            cells.flags.writeable = False
            checked.append(cells)
        return tuple(checked)

    @property
    def num_agents(self) -> int:
        return len(self.starts)

    def first(self, k: int) -> Scenario:
        """The same scenario with only its first `k` agents (the paper's 4- and 8-agent variants)."""
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= self.num_agents:
            raise ScenarioError(f"first(k) needs 1 <= k <= {self.num_agents}, got {k}")
        sequences = None if self.goal_sequences is None else self.goal_sequences[:k]
        return Scenario(
            self.grid, self.starts[:k], self.goals[:k], self.name, goal_sequences=sequences, goal_seed=self.goal_seed
        )

    @classmethod
    def from_movingai(
        cls, map_path: str | os.PathLike[str], scen_path: str | os.PathLike[str], num_agents: int | None = None
    ) -> Scenario:
        """Load a MovingAI `.map` and `.scen` pair; the first `num_agents` lines of the scenario (all if None).

        A `.scen` line is `bucket map width height start_x start_y goal_x goal_y optimal`, x being the column.
        Both files are read as `Grid.from_movingai` reads a map (regular files, bounded, UTF-8 text).
        """
        grid = Grid.from_movingai(map_path)
        text = read_text(scen_path, ScenarioError)
        where = file_path(scen_path, ScenarioError)
        map_file = file_path(map_path, ScenarioError).name
        return cls.from_movingai_text(grid, map_file, text, num_agents, where.stem, str(where))

    @classmethod
    def from_movingai_text(
        cls,
        grid: Grid,
        map_file: str,
        scen_text: str,
        num_agents: int | None = None,
        name: str = "",
        source: str = "",
    ) -> Scenario:
        """The scenario of a MovingAI `.scen` file's text on `grid`, the map its lines name `map_file`
        (a file name); the first `num_agents` lines (all if None). `source` names the text in errors."""
        _check_grid(grid)
        require_str(map_file, "map_file", ScenarioError)
        require_str(scen_text, "MovingAI scenario text", ScenarioError)
        require_str(name, "a scenario's name", ScenarioError)
        source = one_line(require_str(source, "source", ScenarioError) or name or "MovingAI scenario text")
        if num_agents is not None and (
            isinstance(num_agents, bool) or not isinstance(num_agents, int) or num_agents < 1
        ):
            raise ScenarioError(f"num_agents must be None or an integer >= 1, got {num_agents!r}")
        starts, goals = [], []
        for lineno, line in enumerate(scen_text.splitlines(), start=1):
            parts = line.split()
            if not parts or parts[0].lower() == "version":
                continue
            where = f"{source}:{lineno}"
            if len(parts) < 8:
                raise ScenarioError(f"{where}: expected 9 fields, got {len(parts)}: {excerpt(line)}")
            try:
                width, height, sx, sy, gx, gy = (int(p) for p in parts[2:8])
            except ValueError:
                raise ScenarioError(f"{where}: non-integer size or coordinates: {excerpt(line)}") from None
            if Path(parts[1]).name != map_file:
                raise ScenarioError(f"{where}: the scenario names map {excerpt(parts[1])}, not {map_file!r}")
            if (height, width) != grid.shape:
                raise ScenarioError(
                    f"{where}: scenario is for a {height}x{width} map, {map_file} is {grid.rows}x{grid.cols}"
                )
            for what, x, y in (("start", sx, sy), ("goal", gx, gy)):
                if not grid.in_bounds(y, x):
                    raise ScenarioError(f"{where}: {what} x {x}, y {y} is off the {width}x{height} map")
            starts.append((sy, sx))
            goals.append((gy, gx))
            if num_agents is not None and len(starts) == num_agents:
                break
        if num_agents is not None and len(starts) < num_agents:
            raise ScenarioError(f"{source}: asked for {num_agents} agents, the file has {len(starts)}")
        return cls(grid, np.asarray(starts, dtype=np.int64), np.asarray(goals, dtype=np.int64), name=name)

    def to_dict(self) -> dict:
        """JSON-ready form: the map text and the cells as lists (the lifelong fields only when set)."""
        data: dict = {
            "name": self.name,
            "map": self.grid.to_string(),
            "starts": self.starts.tolist(),
            "goals": self.goals.tolist(),
        }
        if self.goal_sequences is not None:
            data["goal_sequences"] = [sequence.tolist() for sequence in self.goal_sequences]
        if self.goal_seed is not None:
            data["goal_seed"] = self.goal_seed
        return data

    @classmethod
    def from_dict(cls, data: dict) -> Scenario:
        """The scenario of `to_dict`'s form; anything else is a ScenarioError or GridError naming what is wrong."""
        if not isinstance(data, dict):
            raise ScenarioError(f"a scenario dict is a mapping with map, starts, goals; got {type(data).__name__}")
        missing = [key for key in ("map", "starts", "goals") if key not in data]
        if missing:
            raise ScenarioError(f"the scenario dict lacks {', '.join(missing)}")
        name = data.get("name", "")
        if not isinstance(name, str):
            raise ScenarioError(f"the scenario's name must be a str, got {type(name).__name__}")
        return cls(
            Grid.from_string(data["map"]),
            data["starts"],
            data["goals"],
            name=name,
            goal_sequences=data.get("goal_sequences"),
            goal_seed=data.get("goal_seed"),
        )

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Scenario)
            and self.grid == other.grid
            and np.array_equal(self.starts, other.starts)
            and np.array_equal(self.goals, other.goals)
            and self.goal_seed == other.goal_seed
            and _same_sequences(self.goal_sequences, other.goal_sequences)
        )

    def __hash__(self) -> int:
        return hash((self.grid, self.starts.tobytes(), self.goals.tobytes(), self.goal_seed))

    def __repr__(self) -> str:
        label = f" {self.name!r}" if self.name else ""
        return f"Scenario{label}({self.grid.rows}x{self.grid.cols}, {self.num_agents} agents)"


def _same_sequences(a: tuple[np.ndarray, ...] | None, b: tuple[np.ndarray, ...] | None) -> bool:
    if a is None or b is None:
        return a is b
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))


def _check_grid(grid: object) -> None:
    if not isinstance(grid, Grid):
        raise ScenarioError(f"grid must be an envs.Grid, got {type(grid).__name__}")

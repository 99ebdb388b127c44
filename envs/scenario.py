"""Scenarios: a grid with one start and one goal per agent, validated so that nothing malformed reaches a kernel."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from envs.errors import ScenarioError
from envs.grid import Grid, read_text


def _as_cells(cells: Sequence[Sequence[int]] | np.ndarray, what: str) -> np.ndarray:
    """`cells` as a fresh (n, 2) int64 array (never the caller's own), or a ScenarioError: integers only
    (an integral float is accepted, 0.7 is not truncated to 0), within int64."""
    try:
        raw = np.array(cells)
    except (TypeError, ValueError, OverflowError):
        raise ScenarioError(f"{what} must be a sequence of (row, col) pairs of integers") from None
    if raw.size == 0:
        raw = raw.reshape(0, 2)
    if raw.ndim != 2 or raw.shape[1] != 2:
        raise ScenarioError(f"{what} must be a sequence of (row, col) pairs, got an array of shape {raw.shape}")
    if raw.dtype.kind == "f" and raw.size and not (np.isfinite(raw).all() and (raw == np.round(raw)).all()):
        raise ScenarioError(f"{what} must be integer cells, got {raw[~(raw == np.round(raw)).all(axis=1)][0].tolist()}")
    if raw.dtype.kind not in "iuf" or (raw.size and np.abs(raw).max() >= 2**62):
        raise ScenarioError(f"{what} must be (row, col) pairs of integers, got {raw.dtype} values")
    return raw.astype(np.int64)


@dataclass(frozen=True, eq=False)
class Scenario:
    """`n` agents on `grid`; agent i starts at `starts[i]` and must reach `goals[i]` (both `(row, col)`)."""

    grid: Grid
    starts: np.ndarray  # (n, 2) int64, read-only
    goals: np.ndarray  # (n, 2) int64, read-only
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.grid, Grid):
            raise ScenarioError(f"grid must be an envs.Grid, got {type(self.grid).__name__}")
        starts = _as_cells(self.starts, "starts")
        goals = _as_cells(self.goals, "goals")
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

    @property
    def num_agents(self) -> int:
        return len(self.starts)

    def first(self, k: int) -> Scenario:
        """The same scenario with only its first `k` agents (the paper's 4- and 8-agent variants)."""
        if not 1 <= k <= self.num_agents:
            raise ScenarioError(f"first(k) needs 1 <= k <= {self.num_agents}, got {k}")
        return Scenario(self.grid, self.starts[:k], self.goals[:k], name=self.name)

    @classmethod
    def from_movingai(cls, map_path: str | Path, scen_path: str | Path, num_agents: int | None = None) -> Scenario:
        """Load a MovingAI `.map` and `.scen` pair; the first `num_agents` lines of the scenario (all if None).

        A `.scen` line is `bucket map width height start_x start_y goal_x goal_y optimal`, x being the column.
        """
        grid = Grid.from_movingai(map_path)
        scen_path = Path(scen_path)
        text = read_text(scen_path, ScenarioError)
        return cls.from_movingai_text(grid, Path(map_path).name, text, num_agents, scen_path.stem, str(scen_path))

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
        source = source or name or "MovingAI scenario text"
        if num_agents is not None and (
            isinstance(num_agents, bool) or not isinstance(num_agents, int) or num_agents < 1
        ):
            raise ScenarioError(f"num_agents must be None or an integer >= 1, got {num_agents!r}")
        starts, goals = [], []
        for lineno, line in enumerate(scen_text.splitlines(), start=1):
            parts = line.split()
            if not parts or parts[0].lower() == "version":
                continue
            if len(parts) < 8:
                raise ScenarioError(f"{source}:{lineno}: expected 9 fields, got {len(parts)}: {line!r}")
            try:
                width, height, sx, sy, gx, gy = (int(p) for p in parts[2:8])
            except ValueError:
                raise ScenarioError(f"{source}:{lineno}: non-integer size or coordinates: {line!r}") from None
            if Path(parts[1]).name != map_file:
                raise ScenarioError(f"{source}:{lineno}: the scenario names map {parts[1]!r}, not {map_file!r}")
            if (height, width) != grid.shape:
                raise ScenarioError(
                    f"{source}:{lineno}: scenario is for a {height}x{width} map, {map_file} is {grid.rows}x{grid.cols}"
                )
            starts.append((sy, sx))
            goals.append((gy, gx))
            if num_agents is not None and len(starts) == num_agents:
                break
        if num_agents is not None and len(starts) < num_agents:
            raise ScenarioError(f"{source}: asked for {num_agents} agents, the file has {len(starts)}")
        return cls(grid, np.asarray(starts, dtype=np.int64), np.asarray(goals, dtype=np.int64), name=name)

    def to_dict(self) -> dict:
        """JSON-ready form: the map text and the cells as lists."""
        return {
            "name": self.name,
            "map": self.grid.to_string(),
            "starts": self.starts.tolist(),
            "goals": self.goals.tolist(),
        }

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
        return cls(Grid.from_string(data["map"]), data["starts"], data["goals"], name=name)

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Scenario)
            and self.grid == other.grid
            and np.array_equal(self.starts, other.starts)
            and np.array_equal(self.goals, other.goals)
        )

    def __hash__(self) -> int:
        return hash((self.grid, self.starts.tobytes(), self.goals.tobytes()))

    def __repr__(self) -> str:
        label = f" {self.name!r}" if self.name else ""
        return f"Scenario{label}({self.grid.rows}x{self.grid.cols}, {self.num_agents} agents)"

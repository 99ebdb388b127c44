"""A user's own MovingAI files as a suite: what `mapf-hybrid eval --map-file FILE.map [--scen FILE.scen ...]` plays.

- With scenario files: one map index per file, in the order given; the k-agent instance of map m is the first
  k lines of its file (MovingAI's convention, as in the movingai-* suites). Every line must name the map file
  and its size (`Scenario.from_movingai_text` checks both), so a scenario of another map is refused.
- Without: map index m is POGEMA's placement of k agents on the map with seed m (`placement_seed`), as the
  pogema-* suites place each agent count; the seed does not depend on `--seed`, so every run on the map plays
  the same instances.
- Rules (`user_settings`): classic MAPF as in the movingai-* suites (soft collisions, agents stay on their
  goals) and an episode limit of three times the map's longest shortest path, rounded up to a multiple of 64
  (`movingai_benchmark.step_limit`). It is computed from the map alone (`longest_path`), so every `--scen`,
  `--agents` and `--maps` on one map gets the same rules and their episodes resume together.
- The suite's name (`UserFiles.label`) is `file:<map stem>@<12 hex digits>`, a SHA-256 of the files' contents
  and the kind of placement: the episodes of one set of files resume and compare together, and a changed file
  makes another suite.
- An eval folder keeps the files' text in `FOLDER_FILE` (`remember_in_folder`), so that `view --from DIR`
  replays its episodes without the user's files (`load_from_folder`), and a rerun with changed files into the
  same folder is refused in one line.

Every file is read with `envs.grid.read_text` (a regular file, bounded, UTF-8 text); anything wrong is one line
(`GridError`, `ScenarioError` or `SuiteError`).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numba import njit

from envs.errors import GridError, ScenarioError
from envs.generators.pogema import pogema_scenario
from envs.grid import MAX_FILE_BYTES, Grid, file_path, one_line, read_text
from envs.grid_tables import UNREACHABLE
from envs.scenario import Scenario
from envs.settings import MAX_EPISODE_STEPS, EnvSettings
from envs.suites.movingai_benchmark import OBS_RADIUS, step_limit
from envs.suites.suite import FIRST_AGENTS, POGEMA_PLACEMENT, Suite, SuiteError, parse_json

PREFIX = "file:"  # every user-file suite's name starts with it; no built-in suite's does
FOLDER_FILE = "user-files.json"  # in an eval folder: the files its user-file episodes were played on
FORMAT_VERSION = 1
MAX_SCEN_FILES = 1000  # one map index each, and eval's seed formula has maps < 1000
MAX_FOLDER_FILE_BYTES = 4 * MAX_FILE_BYTES  # the map and scenario texts together, as FOLDER_FILE keeps them
MAX_DEFAULT_STEPS = MAX_EPISODE_STEPS  # the episode limit of a map whose longest path asks for more
SCEN_KIND, POGEMA_KIND = "scen", "pogema"


def is_user_suite(name: object) -> bool:
    """Whether `name` is the name of a user-file suite (`file:...`)."""
    return isinstance(name, str) and name.startswith(PREFIX)


def placement_seed(map_index: int) -> int:
    """POGEMA's placement seed of map index `map_index` of a user map without scenario files: the index itself."""
    return map_index


@dataclass(frozen=True)
class UserFiles:
    """The text of a user's map file and scenario files (none: POGEMA places the agents), as read.

    `map_source` and each scenario's source are the paths as given (they name the files in messages); the suite
    depends only on the texts and the map file's name, which every scenario line must name."""

    map_source: str
    map_text: str
    scens: tuple[tuple[str, str], ...] = ()  # (source, text) of each scenario file, in the order given

    @property
    def map_file(self) -> str:
        return Path(self.map_source).name

    @property
    def kind(self) -> str:
        return SCEN_KIND if self.scens else POGEMA_KIND

    @functools.cached_property
    def label(self) -> str:
        """`file:<map stem>@<12 hex>`: the stem names the map in tables, the digest makes a changed file another suite."""
        digest = hashlib.sha256()
        for part in (self.kind, self.map_file, self.map_text, *(text for _, text in self.scens)):
            data = part.encode()
            digest.update(len(data).to_bytes(8, "big") + data)  # length-prefixed: no two lists hash alike
        return f"{PREFIX}{one_line(Path(self.map_source).stem)}@{digest.hexdigest()[:12]}"

    @functools.cached_property
    def grid(self) -> Grid:
        return Grid.from_movingai_text(self.map_text, name=Path(self.map_source).stem, source=self.map_source)

    def scenario(self, index: int, num_agents: int | None) -> Scenario:
        """The first `num_agents` lines (all: None) of scenario file `index`; a ScenarioError if it has fewer."""
        source, text = self.scens[index]
        try:
            return Scenario.from_movingai_text(self.grid, self.map_file, text, num_agents, Path(source).stem, source)
        except ScenarioError as exc:  # the scenario's own checks (an agent on an obstacle, ...): name the file
            where = one_line(source)
            raise (exc if str(exc).startswith(where) else ScenarioError(f"{where}: {exc}")) from None


def read_user_files(map_path: object, scen_paths: Sequence[object] = ()) -> UserFiles:
    """The map file and scenario files at these paths, read and the map parsed; one line if any is missing, not a
    regular file, too large, not text, or (the map) not a MovingAI map."""
    if len(scen_paths) > MAX_SCEN_FILES:
        raise SuiteError(f"{len(scen_paths)} scenario files, at most {MAX_SCEN_FILES} (one map index each)")
    files = UserFiles(
        str(file_path(map_path, GridError)),
        read_text(map_path, GridError),
        tuple((str(file_path(path, ScenarioError)), read_text(path, ScenarioError)) for path in scen_paths),
    )
    files.grid  # noqa: B018 - parsed now: a bad map is refused before anything else
    return files


def scen_agent_counts(files: UserFiles) -> tuple[int, ...]:
    """How many agents (lines) each scenario file holds, every line checked."""
    return tuple(files.scenario(i, None).num_agents for i in range(len(files.scens)))


# --- the suite ----------------------------------------------------------------------------------


def user_suite(files: UserFiles, agents: int, maps: int) -> Suite:
    """The suite of `files` for agent counts up to `agents`: one map index per scenario file, or (none) `maps`
    POGEMA placements, map m with seed `placement_seed(m)`. A scenario file with fewer than `agents` lines, or
    a map with too few free cells for them, is a one-line ScenarioError."""
    grid, stem = files.grid, Path(files.map_source).stem
    if files.scens:
        scenarios = tuple(files.scenario(i, agents) for i in range(len(files.scens)))
        seeds, placement = tuple(range(len(scenarios))), FIRST_AGENTS
    else:
        seeds, placement = tuple(placement_seed(m) for m in range(maps)), POGEMA_PLACEMENT
        try:
            scenarios = tuple(
                pogema_scenario(grid=grid, num_agents=agents, seed=s, name=f"{stem} placement {s}") for s in seeds
            )
        except ScenarioError as exc:  # too many agents for the map: say which map
            raise ScenarioError(f"{one_line(files.map_source)}: {exc}") from None
    info = MappingProxyType(
        {
            "description": f"{files.map_source} ({grid.rows}x{grid.cols}, {grid.num_free} free cells), "
            + (f"{len(files.scens)} scenario file(s)" if files.scens else "POGEMA's placement, seed = map index"),
            "kind": files.kind,
        }
    )
    return Suite(
        files.label,
        scenarios,
        seeds,
        info,
        settings=user_settings(grid),
        placement=placement,
        map_names=(stem,) * len(scenarios),
    )


def user_settings(grid: Grid) -> EnvSettings:
    """Classic MAPF (soft collisions, agents stay on their goals) with a step limit from the map alone."""
    steps = min(step_limit(longest_path(grid)), MAX_DEFAULT_STEPS)
    return EnvSettings(collision="soft", on_target="nothing", max_episode_steps=steps, obs_radius=OBS_RADIUS)


def longest_path(grid: Grid) -> int:
    """The map's longest shortest path between two cells of one component, by a double BFS sweep per component
    (from its first cell to the farthest, then from there): exact on trees and corridors, at least half the
    true one on any map, and two BFS passes over the whole map however many components it has."""
    labels = grid.components()
    count = int(labels.max()) + 1
    if count == 0:
        return 0
    first = _first_cells(labels, count)
    farthest = _first_cells(labels, count, _multi_source_bfs(grid.free, first))
    reach = _multi_source_bfs(grid.free, farthest)
    return int(reach[labels >= 0].max())


def _first_cells(labels: np.ndarray, count: int, dist: np.ndarray | None = None) -> np.ndarray:
    """(count, 2): per component, its first cell in row-major order, or (with `dist`) its first farthest one."""
    flat = labels.ravel()
    cells = np.flatnonzero(flat >= 0)
    key = np.zeros(len(cells), dtype=np.int64) if dist is None else -dist.ravel()[cells]
    order = np.lexsort((cells, key, flat[cells]))  # by component, then farthest first, then row-major
    ordered = cells[order]
    starts = np.searchsorted(flat[ordered], np.arange(count))
    return np.stack(np.divmod(ordered[starts], labels.shape[1]), axis=1).astype(np.int64)


def _multi_source_bfs(free: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """(rows, cols) int64: each cell's BFS distance to the nearest source, UNREACHABLE where none reaches."""
    return _bfs(np.ascontiguousarray(free, dtype=np.bool_), np.ascontiguousarray(sources, dtype=np.int64))


@njit(cache=True)
def _bfs(free, sources):
    rows, cols = free.shape
    out = np.full((rows, cols), UNREACHABLE, dtype=np.int64)
    queue = np.empty(rows * cols, dtype=np.int64)
    tail = 0
    for i in range(sources.shape[0]):
        r, c = sources[i, 0], sources[i, 1]
        if out[r, c] == UNREACHABLE:
            out[r, c] = 0
            queue[tail] = r * cols + c
            tail += 1
    head = 0
    while head < tail:
        cell = queue[head]
        head += 1
        r, c = cell // cols, cell % cols
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            nr, nc = r + dr, c + dc
            if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc] and out[nr, nc] == UNREACHABLE:
                out[nr, nc] = out[r, c] + 1
                queue[tail] = nr * cols + nc
                tail += 1
    return out


# --- the eval folder's copy ---------------------------------------------------------------------


def folder_file(folder: str | Path) -> Path:
    return Path(folder) / FOLDER_FILE


def remember_in_folder(folder: str | Path, files: UserFiles, agents: int, maps: int) -> None:
    """Keep `files` in `folder`'s FOLDER_FILE with the largest agent count and number of maps played there (the
    larger of these and those already kept). Files other than those kept there are refused in one line: the
    folder's episodes are of those, and a changed map or scenario would mix two suites."""
    path = folder_file(folder)
    kept = read_folder_file(path) if os.path.lexists(path) else None
    if kept is not None:
        old, old_agents, old_maps = kept
        if old.label != files.label:
            raise SuiteError(
                f"{one_line(str(folder))} holds the episodes of suite {old.label} ({one_line(old.map_source)}"
                + (f" and {len(old.scens)} scenario file(s)" if old.scens else "")
                + f"), these files make {files.label}: a map or scenario file changed, or these are others; "
                "use another --out (or the files of that run)"
            )
        agents, maps = max(agents, old_agents), max(maps, old_maps)
        if (agents, maps) == (old_agents, old_maps):
            return
    text = json.dumps(
        {
            "format": FORMAT_VERSION,
            "suite": files.label,
            "written_by": "mapf-hybrid eval --map-file: the files these episodes were played on",
            "agents": agents,
            "maps": maps,
            "map": {"file": files.map_source, "text": files.map_text},
            "scens": [{"file": source, "text": text} for source, text in files.scens],
        },
        indent=1,
    )
    if len(text.encode()) > MAX_FOLDER_FILE_BYTES:
        raise SuiteError(f"the map and scenario files together are larger than {MAX_FOLDER_FILE_BYTES} bytes")
    _write_whole(path, text)


def _write_whole(path: Path, text: str) -> None:
    """Write `text` to `path` through a temporary file and a rename: the file is whole, old or new."""
    partial = path.with_name(path.name + ".partial")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial.write_text(text, encoding="utf-8")
        partial.replace(path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            partial.unlink()
        raise SuiteError(f"{one_line(str(path))}: cannot write it ({exc.strerror or type(exc).__name__})") from None


def read_folder_file(path: str | Path) -> tuple[UserFiles, int, int]:
    """The files, largest agent count and number of maps a FOLDER_FILE keeps; one line if it is not one."""
    where = one_line(str(path))
    data = parse_json(read_text(path, SuiteError, MAX_FOLDER_FILE_BYTES), where)
    try:
        files = _files_of(data)
        agents, maps = data["agents"], data["maps"]
        if not (type(agents) is int and type(maps) is int and 1 <= agents <= 2**31 and 1 <= maps <= MAX_SCEN_FILES):
            raise TypeError(f"agents must be an integer >= 1 and maps one in 1..{MAX_SCEN_FILES}")
    except (KeyError, TypeError, ValueError) as exc:
        raise SuiteError(
            f"{where}: not a {FOLDER_FILE} of mapf-hybrid eval ({one_line(str(exc))}); rerun eval --map-file "
            "with the same files to rewrite it"
        ) from None
    if data.get("suite") != files.label:
        raise SuiteError(f"{where}: its files make suite {files.label}, not the {data.get('suite')!r} it names")
    return files, agents, maps


def _files_of(data: Any) -> UserFiles:
    """The UserFiles of a parsed FOLDER_FILE (KeyError, TypeError or ValueError when a field is wrong)."""
    if not isinstance(data, Mapping) or data.get("format") != FORMAT_VERSION:
        raise ValueError(f"format must be {FORMAT_VERSION}")
    parts = [data["map"], *data["scens"]]
    if not all(isinstance(p, Mapping) and isinstance(p["file"], str) and isinstance(p["text"], str) for p in parts):
        raise TypeError("each file must be an object of a file name and a text")
    return UserFiles(parts[0]["file"], parts[0]["text"], tuple((p["file"], p["text"]) for p in parts[1:]))


def load_from_folder(name: str, folder: str | Path) -> Suite:
    """User-file suite `name` as the eval folder `folder` keeps it (what `view --from DIR` replays)."""
    path = folder_file(folder)
    if not os.path.lexists(path):
        raise SuiteError(
            f"suite {name!r} is a user's own map: {one_line(str(path))} (written by eval --map-file) is missing; "
            "rerun eval --map-file with the same files and --out to write it"
        )
    files, agents, maps = read_folder_file(path)
    if files.label != name:
        raise SuiteError(f"{one_line(str(path))} keeps the files of suite {files.label}, not of {name!r}")
    return user_suite(files, agents, maps)

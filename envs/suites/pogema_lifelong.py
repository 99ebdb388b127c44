"""The POGEMA benchmark's lifelong-MAPF (LMAPF) sets as suites, with their stored goal sequences and recorded results.

The benchmark (Cognitive-AI-Systems/pogema-benchmark, commit c5dd4fd, Apache-2.0) evaluates lifelong MAPF
(POGEMA's `on_target="restart"`: an agent on its goal gets a new one at once; soft collisions; 256 steps,
mazes 128; score: `avg_throughput`, arrivals per step) on five sets: `raw_data_LMAPF/<set>/<set>.yaml` holds
each set's maps, seeds and agent counts, `algorithms/experiments/<set>/<set>-lmapf.yaml` every instance's
starts (`agents_xy`) and full goal sequences (`targets_xy`) at the set's largest agent count. Smaller counts
are the first k agents (POGEMA's placement and per-agent goal generators are prefix-stable: verified).

Here each set is a `Suite` of one entry per (map, seed): `suite[m]` is the instance at the largest count, an
`envs.Scenario` with `goal_sequences` (POGEMA's `targets_xy`, `goal_sequences[i][0] == goals[i]`) and
`goal_seed` (the instance's seed), `suite.instance(m, k)` its first k agents, `suite.settings` the benchmark's
rules. `python -m envs.suites import-pogema-lifelong --repo DIR` (`envs.suites.pogema_lifelong_import`) writes
one gzip-compressed JSON file per set into `envs/data/pogema-lifelong/`, and the recorded per-instance
throughput of ten algorithms that `recorded_lifelong_results(suite, algorithm)` reads.

`pogema_goal_sequences` regenerates the sequences by POGEMA 1.4.0's rule (`PogemaLifeLong.
get_lifelong_targets_xy`) in plain numpy; the tests check the stored ones against it. `small_component_instances`
names the instances with an agent in a component of 10 cells or fewer, where an agent scores almost one goal per
step whatever the planner does: report them apart as well as together. See docs/suites.md.
"""

from __future__ import annotations

import functools
import gzip
import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from envs.errors import EnvsError
from envs.generators.pogema import pogema_cell_orders
from envs.grid import MAX_FILE_BYTES, Grid, decode_text, one_line, read_bytes
from envs.grid_tables import distance_tables
from envs.scenario import Scenario
from envs.settings import EnvSettings
from envs.suites.pogema_benchmark import entry_name
from envs.suites.suite import FIRST_AGENTS, Suite, SuiteError, file_stamp, malformed_file, parse_json

DATA_DIR = Path(__file__).resolve().parent.parent / "data" / "pogema-lifelong"
RESULTS_FILE = "recorded-results.json.gz"
FORMAT_VERSION = 1
IMPORT_COMMAND = "python -m envs.suites import-pogema-lifelong --repo DIR"
MAX_JSON_BYTES = 64 * 2**20  # a set's decompressed JSON: the largest (movingai) is a few MB
# The algorithms whose per-instance results the benchmark recorded (raw_data_LMAPF/<set>/<ALG>.json).
RECORDED_ALGORITHMS: tuple[str, ...] = (
    "RHCR",
    "Follower",
    "MATS-LP",
    "QPLEX",
    "QMIX",
    "MAMBA",
    "IQL",
    "VDN",
    "ASwitcher",
    "LSwitcher",
)
SMALL_COMPONENT_CELLS = 10  # an agent in a component this small scores almost one goal per step
OBS_RADIUS = 5  # POGEMA's default view, which the benchmark keeps (and which the warehouse's goal quirk uses)
WAREHOUSE = "pogema-lifelong-warehouse"
GOAL_RULES = ("1.4.0", "1.3.0")  # POGEMA's goal rules: 1.3.0 did not redraw a component goal equal to the cell


@dataclass(frozen=True)
class LifelongSet:
    """One lifelong set of the benchmark: where its files are."""

    suite: str  # our suite name, e.g. "pogema-lifelong-random"
    folder: str  # the benchmark's folder, e.g. "01-random"
    description: str
    results_maps: str = ""  # the maps file the recorded results were made on, where it is not `maps_path`

    @property
    def config_path(self) -> str:
        return f"raw_data_LMAPF/{self.folder}/{self.folder}.yaml"

    @property
    def maps_path(self) -> str:
        """The maps file of raw_data_LMAPF/ (the one the published scenarios were made on)."""
        return f"raw_data_LMAPF/{self.folder}/maps.yaml"

    @property
    def instances_path(self) -> str:
        return f"algorithms/experiments/{self.folder}/{self.folder}-lmapf.yaml"

    def results_path(self, algorithm: str) -> str:
        return f"raw_data_LMAPF/{self.folder}/{algorithm}.json"


SETS: Mapping[str, LifelongSet] = MappingProxyType(
    {
        s.suite: s
        for s in (
            LifelongSet("pogema-lifelong-random", "01-random", "128 random maps of 17 to 21 cells a side, seed 0"),
            LifelongSet("pogema-lifelong-mazes", "02-mazes", "128 mazes of 17 to 21 cells a side, seed 0, 128 steps"),
            LifelongSet(
                WAREHOUSE,
                "03-warehouse",
                "the 33x46 warehouse wfi_warehouse, seeds 0..127; starts on the side blocks ('@'), goals beside the "
                "shelves ('$'), the corridors neither ('!'): the encoding the recorded results were made on",
                results_maps="algorithms/experiments/03-warehouse/maps.yaml",
            ),
            LifelongSet("pogema-lifelong-movingai", "04-movingai", "128 64x64 crops of 8 MovingAI city maps, seed 0"),
            LifelongSet(
                "pogema-lifelong-puzzles",
                "05-puzzles",
                "16 5x5 puzzles, seeds 0..9 (seed-major: all maps of seed 0 first)",
            ),
        )
    }
)
SUITE_NAMES: tuple[str, ...] = tuple(SETS)


def set_path(name: str, data_dir: str | Path | None = None) -> Path:
    """Where the file of lifelong suite `name` lives (in `data_dir`, default `envs/data/pogema-lifelong/`)."""
    _check_name(name)
    return Path(data_dir if data_dir is not None else DATA_DIR) / f"{name}.json.gz"


def _check_name(name: str) -> None:
    if name not in SETS:
        raise SuiteError(f"unknown POGEMA lifelong suite {name!r}; known: {', '.join(SUITE_NAMES)}")


# --- compact files: gzip-compressed JSON, read within bounds --------------------------------------


def read_gzip_json(path: Path, what: str) -> dict[str, Any]:
    """The JSON object of the gzip file `path`, or one SuiteError line: missing, too large (compressed or not),
    not gzip, truncated, trailing data, not UTF-8 JSON, or not of this format."""
    label = one_line(str(path))
    if not path.exists() and not path.is_symlink():
        raise SuiteError(f"{label}: {what} missing; rebuild it with `{IMPORT_COMMAND}`")
    data = read_bytes(path, SuiteError, MAX_FILE_BYTES)
    inflater = zlib.decompressobj(wbits=31)  # gzip framing only
    try:
        text = inflater.decompress(data, MAX_JSON_BYTES + 1)
    except zlib.error as exc:
        raise SuiteError(
            f"{label}: not a gzip file ({one_line(str(exc))}); rebuild it with `{IMPORT_COMMAND}`"
        ) from None
    if len(text) > MAX_JSON_BYTES:
        raise SuiteError(f"{label}: decompresses to more than {MAX_JSON_BYTES} bytes; refused")
    if not inflater.eof or inflater.unused_data:
        problem = "truncated" if not inflater.eof else "followed by other data"
        raise SuiteError(f"{label}: a {problem} gzip file; rebuild it with `{IMPORT_COMMAND}`")
    document = parse_json(decode_text(text, label, SuiteError), label)
    if not isinstance(document, dict) or document.get("format") != FORMAT_VERSION:
        raise SuiteError(f"{label}: expected a {what} (a JSON object) of format {FORMAT_VERSION}")
    return document


def gzip_text(text: str) -> bytes:
    """`text` as the bytes of a reproducible gzip file (no time stamp, no file name)."""
    return gzip.compress(text.encode(), compresslevel=9, mtime=0)


# --- loading ------------------------------------------------------------------------------------


def load_lifelong_suite(name: str, data_dir: str | Path | None = None) -> Suite:
    """The suite of lifelong set `name`, read from its file (cached per file and modification time)."""
    path = set_path(name, data_dir).resolve()
    return _load_cached(str(path), name, file_stamp(path))


def _cells(flat: Any, cols: int) -> np.ndarray:
    """Flat cell indices `r * cols + c` (how the files store cells) as an (n, 2) array of (row, col)."""
    index = np.asarray(flat, dtype=np.int64).reshape(-1)
    return np.stack([index // cols, index % cols], axis=1)


def _map_grid(name: str, rows: Sequence[str], path: str) -> Grid:
    """The grid of map `name` of file `path` (named by its map name); a bad map is a SuiteError naming the file."""
    try:
        return Grid.from_string("\n".join(rows), name=name)
    except EnvsError as exc:
        raise SuiteError(f"{path}: map {name!r}: {one_line(str(exc))}; rebuild it with `{IMPORT_COMMAND}`") from None


def _entry_scenario(grid: Grid, entry: Mapping[str, Any], name: str, seed: int, path: str) -> Scenario:
    """The scenario of one entry of file `path`; a bad cell (off the map, on a wall, unreachable) is a SuiteError."""
    sequences = tuple(_cells(sequence, grid.cols) for sequence in entry["goals"])
    try:
        goals = np.array([s[0] for s in sequences], dtype=np.int64).reshape(-1, 2)
        return Scenario(grid, _cells(entry["starts"], grid.cols), goals, name, goal_sequences=sequences, goal_seed=seed)
    except EnvsError as exc:
        raise SuiteError(f"{path}: entry {name}: {one_line(str(exc))}; rebuild it with `{IMPORT_COMMAND}`") from None


PUBLISHED = "published"  # the warehouse file's key for the benchmark's own scenarios (see `load_published_warehouse`)


@functools.lru_cache(maxsize=8)
def _load_cached(path: str, name: str, stamp: int, published: bool = False) -> Suite:
    with malformed_file(path, IMPORT_COMMAND):
        data = read_gzip_json(Path(path), "lifelong suite file")
        if data.get("suite") != name:
            raise SuiteError(f"{path}: expected suite {name!r}, got {data.get('suite')!r}")
        part = data[PUBLISHED] if published else data
        label = f"{name} (published)" if published else name
        grids = {m: _map_grid(m, rows, path) for m, rows in part["maps"].items()}
        scenarios, seeds, names = [], [], []
        for index, entry in enumerate(part["entries"]):
            map_name, seed = entry["map"], int(entry["seed"])
            if map_name not in grids:
                raise SuiteError(f"{path}: entry {index} names map {map_name!r}, which the file does not hold")
            scenarios.append(
                _entry_scenario(grids[map_name], entry, entry_name(label, index, map_name, seed), seed, path)
            )
            seeds.append(seed)
            names.append(map_name)
        counts = tuple(int(k) for k in data["agent_counts"])
        if any(sc.num_agents != max(counts) for sc in scenarios):
            raise SuiteError(f"{path}: every entry must hold the set's largest agent count {max(counts)}")
        info = MappingProxyType({k: v for k, v in data.items() if k not in ("maps", "entries", PUBLISHED)})
        return Suite(
            label,
            tuple(scenarios),
            tuple(seeds),
            info,
            settings=EnvSettings(**data["settings"]),
            agent_counts=counts,
            placement=FIRST_AGENTS,
            map_names=tuple(names),
        )


def load_published_warehouse(data_dir: str | Path | None = None) -> Suite:
    """The warehouse scenarios the benchmark published (`03-warehouse-lmapf.yaml`), on the map text of
    `raw_data_LMAPF/03-warehouse/maps.yaml` they were made on. Not the instances behind the recorded results
    (which are impossible on them, docs/suites.md): `pogema-lifelong-warehouse` holds those. Kept for the checks."""
    path = set_path(WAREHOUSE, data_dir).resolve()
    return _load_cached(str(path), WAREHOUSE, file_stamp(path), published=True)


# --- small components -----------------------------------------------------------------------------


def small_component_agents(scenario: Scenario, max_cells: int = SMALL_COMPONENT_CELLS) -> np.ndarray:
    """The agents of `scenario` whose start lies in a 4-connected component of at most `max_cells` free cells."""
    labels = scenario.grid.components()
    sizes = np.bincount(labels[labels >= 0])
    own = labels[scenario.starts[:, 0], scenario.starts[:, 1]]
    return np.flatnonzero(sizes[own] <= max_cells)


def small_component_instances(suite: Suite, num_agents: int, max_cells: int = SMALL_COMPONENT_CELLS) -> tuple[int, ...]:
    """The entries of `suite` whose `num_agents`-agent instance has an agent in a component of at most `max_cells`
    cells: such an agent shuttles between a few cells and scores almost one goal per step under any planner, so
    report these instances apart as well as together."""
    return tuple(
        m for m, scenario in enumerate(suite) if (small_component_agents(scenario, max_cells) < num_agents).any()
    )


def arrival_upper_bound(scenario: Scenario, max_episode_steps: int) -> np.ndarray:
    """Each agent's most arrivals within `max_episode_steps` steps alone on the map: shortest paths from its start
    through its goal sequence (restarted after the last, as POGEMA does), the other agents ignored. No planner can
    pass `bound[:k].sum() / max_episode_steps` on the k-agent instance: a check of recorded results."""
    if scenario.goal_sequences is None:
        raise ValueError(f"scenario {scenario.name!r} has no goal sequences")
    cells = np.unique(np.concatenate([scenario.starts, *scenario.goal_sequences]), axis=0)
    row = {(int(r), int(c)): i for i, (r, c) in enumerate(cells)}
    tables = distance_tables(scenario.grid.free, cells)
    bound = np.zeros(scenario.num_agents, dtype=np.int64)
    for i, sequence in enumerate(scenario.goal_sequences):
        here, elapsed, k = row[tuple(scenario.starts[i].tolist())], 0, 0
        while True:
            r, c = sequence[k % len(sequence)]
            elapsed += int(tables[here, r, c])
            if elapsed > max_episode_steps:
                break
            bound[i] += 1
            here, k = row[(int(r), int(c))], k + 1
    return bound


# --- POGEMA 1.4.0's goal sequences, in plain numpy (the reference the stored ones are checked against) -------


def pogema_goal_sequences(
    grid: Grid,
    starts: np.ndarray,
    goals: np.ndarray,
    seed: int,
    max_episode_steps: int,
    obs_radius: int = OBS_RADIUS,
    rule: str = "1.4.0",
) -> list[np.ndarray]:
    """Each agent's goal sequence as POGEMA's `PogemaLifeLong.get_lifelong_targets_xy(ignore_borders=True)` makes
    it: agent i draws with `default_rng(seed_i)` (the seeds from `default_rng(seed).integers(2**31 - 1, size=n)`),
    starting from `goals[i]`, until the summed Manhattan distance start -> goal -> goal ... reaches
    `max_episode_steps`. Each draw is `rng.choice(cells, 1)` over the agent's 4-connected component in row-major
    order, redrawn while it equals the current goal (`rule="1.3.0"`: never redrawn); on a map with restricted goal
    cells over POGEMA's shuffled list of them (`possible_cell_orders`), redrawn while it equals the current goal
    shifted by `obs_radius` (POGEMA compares its bordered position with unbordered cells: kept as it is)."""
    if rule not in GOAL_RULES:
        raise ValueError(f"rule must be one of {GOAL_RULES}, got {rule!r}")
    starts, goals = np.asarray(starts, dtype=np.int64), np.asarray(goals, dtype=np.int64)
    seeds = np.random.default_rng(seed).integers(np.iinfo(np.int32).max, size=len(starts))
    listed = None if grid.possible_goals is None else possible_cell_orders(grid, seed)[1]
    labels = grid.components()
    components: dict[int, np.ndarray] = {}
    sequences = []
    for i in range(len(starts)):
        rng = np.random.default_rng(seeds[i])
        current = (int(goals[i, 0]), int(goals[i, 1]))
        sequence, total = [current], abs(int(starts[i, 0]) - current[0]) + abs(int(starts[i, 1]) - current[1])
        while total < max_episode_steps:
            avoid: tuple[int, int] | None
            if listed is not None:
                cells, avoid = listed, (current[0] + obs_radius, current[1] + obs_radius)
            else:
                label = int(labels[current])
                if label not in components:
                    components[label] = np.argwhere(labels == label)
                cells, avoid = components[label], (current if rule == "1.4.0" else None)
                if len(cells) == 1:
                    raise ValueError(f"agent {i}: its component is one cell; POGEMA would draw its goals forever")
            goal = _draw(rng, cells)
            while goal == avoid:
                goal = _draw(rng, cells)
            total += abs(goal[0] - current[0]) + abs(goal[1] - current[1])
            sequence.append(goal)
            current = goal
        sequences.append(np.array(sequence, dtype=np.int64))
    return sequences


def _draw(rng: np.random.Generator, cells: np.ndarray) -> tuple[int, int]:
    """One `rng.choice(cells, 1)`, POGEMA's call, as a (row, col) tuple."""
    row, col = rng.choice(cells, 1)[0]
    return int(row), int(col)


def possible_cell_orders(grid: Grid, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The map's restricted start and goal cells in the order POGEMA 1.4.0's placement leaves them with `seed`
    (`envs.generators.pogema_cell_orders`): agent i starts on the i-th start and first aims at the i-th goal,
    and every later goal is drawn from that shuffled goal list."""
    if grid.possible_starts is None or grid.possible_goals is None:
        raise ValueError(f"map {grid.name!r} has no restricted start and goal cells")
    return pogema_cell_orders(grid.possible_starts, grid.possible_goals, seed)


# --- recorded results -----------------------------------------------------------------------------


@dataclass(frozen=True)
class LifelongResult:
    """One instance's result as the benchmark recorded it: `avg_throughput` (arrivals per step over the episode)
    and `runtime` (the benchmark's seconds for the episode). `index` is the entry of our suite
    (`suite.instance(index, num_agents)` is the instance)."""

    algorithm: str
    suite: str
    index: int
    map_name: str
    seed: int
    num_agents: int
    avg_throughput: float
    runtime: float


RESULT_COLUMNS = ("num_agents", "avg_throughput", "runtime")


def recorded_lifelong_results(
    suite: str, algorithm: str, data_dir: str | Path | None = None
) -> Mapping[tuple[int, int], LifelongResult]:
    """The benchmark's recorded results of `algorithm` (one of `RECORDED_ALGORITHMS`) on lifelong suite `suite`,
    keyed (entry index, agent count). MATS-LP covers only part of the warehouse (seeds 0..49) and of MovingAI
    (sub-maps 00..07 of each city); every other algorithm covers every instance."""
    _check_name(suite)
    if algorithm not in RECORDED_ALGORITHMS:
        raise SuiteError(f"no recorded lifelong results for {algorithm!r}; recorded: {', '.join(RECORDED_ALGORITHMS)}")
    path = (Path(data_dir) if data_dir is not None else DATA_DIR) / RESULTS_FILE
    loaded = load_lifelong_suite(suite, data_dir)
    return _results_cached(str(path.resolve()), file_stamp(path), suite, algorithm, loaded)


@functools.lru_cache(maxsize=2)
def _results_document(path: str, stamp: int) -> dict[str, Any]:
    """The recorded-results file's document, read once per file and modification time."""
    data = read_gzip_json(Path(path), "recorded-results file")
    if tuple(data.get("columns", ())) != RESULT_COLUMNS:
        raise SuiteError(f"{path}: expected columns {RESULT_COLUMNS}, got {data.get('columns')}")
    return data


@functools.lru_cache(maxsize=64)
def _results_cached(
    path: str, stamp: int, suite: str, algorithm: str, loaded: Suite
) -> Mapping[tuple[int, int], LifelongResult]:
    with malformed_file(path, IMPORT_COMMAND):
        data = _results_document(path, stamp)
        index_of = {(m, s): i for i, (m, s) in enumerate(zip(loaded.map_names, loaded.seeds))}
        out: dict[tuple[int, int], LifelongResult] = {}
        for key, rows in data["results"][suite][algorithm].items():
            map_name, _, seed_text = key.rpartition("@")
            index = index_of.get((map_name, int(seed_text)))
            if index is None:
                raise SuiteError(f"{path}: {suite} {algorithm} result {key!r} matches no entry of the suite")
            for k, throughput, runtime in rows:
                if int(k) not in loaded.agent_counts:
                    raise SuiteError(f"{path}: {suite} {algorithm} result {key!r} has agent count {k}, not the set's")
                out[(index, int(k))] = LifelongResult(
                    algorithm, suite, index, map_name, int(seed_text), int(k), float(throughput), float(runtime)
                )
        return MappingProxyType(out)


# --- the summary of the recorded results ------------------------------------------------------------


SUMMARY_NAMED = ("RHCR", "Follower", "MATS-LP")


@dataclass(frozen=True)
class SummaryRow:
    """Mean recorded throughput per algorithm on one set at one agent count, and how many instances each covers."""

    suite: str
    num_agents: int
    means: Mapping[str, float]
    covered: Mapping[str, int]
    instances: int
    small: int  # instances with an agent in a component of at most SMALL_COMPONENT_CELLS cells

    def best_other(self) -> tuple[str, float]:
        """The algorithm, other than RHCR, Follower and MATS-LP, with the highest mean here."""
        others = {a: v for a, v in self.means.items() if a not in SUMMARY_NAMED}
        best = max(others, key=lambda a: (others[a], a))
        return best, others[best]


def recorded_summary(data_dir: str | Path | None = None) -> list[SummaryRow]:
    """One row per (set, agent count): every recorded algorithm's mean throughput over the instances it covers."""
    rows = []
    for name in SUITE_NAMES:
        suite = load_lifelong_suite(name, data_dir)
        results = {a: recorded_lifelong_results(name, a, data_dir) for a in RECORDED_ALGORITHMS}
        for k in suite.agent_counts:
            values = {a: [r.avg_throughput for (_, n), r in res.items() if n == k] for a, res in results.items()}
            rows.append(
                SummaryRow(
                    name,
                    k,
                    {a: float(np.mean(v)) if v else math.nan for a, v in values.items()},
                    {a: len(v) for a, v in values.items()},
                    len(suite),
                    len(small_component_instances(suite, k)),
                )
            )
    return rows


def format_summary(rows: Sequence[SummaryRow]) -> str:
    """The summary as a markdown table (MATS-LP's partial coverage marked with its instance count)."""
    lines = [
        "| set | agents | instances | small-component | RHCR | Follower | MATS-LP | best other |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for row in rows:
        named = []
        for a in SUMMARY_NAMED:
            mark = "" if row.covered[a] == row.instances else f" ({row.covered[a]})"
            named.append(f"{row.means[a]:.3f}{mark}")
        other, value = row.best_other()
        set_name = row.suite.removeprefix("pogema-lifelong-")
        lines.append(
            f"| {set_name} | {row.num_agents} | {row.instances} | {row.small} | {' | '.join(named)} | "
            f"{other} {value:.3f} |"
        )
    return "\n".join(lines)

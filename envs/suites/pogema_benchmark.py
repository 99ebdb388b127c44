"""The POGEMA benchmark's classic-MAPF sets as suites, and its recorded LaCAM, SCRIMP and DCC results.

The benchmark (Cognitive-AI-Systems/pogema-benchmark, commit c5dd4fd, Apache-2.0) evaluates classic
MAPF (soft collisions, agents stay on their goals, 128 or 256 steps) on five sets of maps in
`raw_data_MAPF/`: each set's config names its maps, agent counts and seeds, and every instance is
POGEMA 1.4's `GridConfig(map=..., num_agents=k, seed=s)`: its own placement for that agent count.

Here each set is a `Suite` of one entry per (map, seed): `suite[m]` is the instance with the set's
largest agent count, `suite.instance(m, k)` the k-agent one (`envs.pogema_scenario` with the entry's
seed; it equals `suite[m].first(k)`, since POGEMA's placement of k agents is the first k of a larger
run), `suite.settings` the benchmark's rules and `suite.agent_counts` its counts. The map texts are
copied into `envs/data/pogema-benchmark/` (with the benchmark's NOTICE and licence) by
`python -m envs.suites import-pogema-benchmark --repo DIR`, which also writes the recorded results
that `recorded_results(suite, algorithm)` reads. See docs/suites.md.
"""

from __future__ import annotations

import functools
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from envs.generators.pogema import pogema_scenario
from envs.grid import Grid, excerpt, one_line
from envs.settings import EnvSettings
from envs.suites.suite import (
    POGEMA_PLACEMENT,
    RepositoryFiles,
    Suite,
    SuiteError,
    file_stamp,
    malformed_file,
    parse_json,
    read_json_object,
    write_or_check,
)

REPOSITORY = "Cognitive-AI-Systems/pogema-benchmark"
COMMIT = "c5dd4fd55499de9fefec4d2033f4c027aece86fd"  # 2025-06-23, "Merge pull request #4"
LICENSE = "Apache-2.0"
DATA_DIR = Path(__file__).resolve().parent.parent / "data" / "pogema-benchmark"
RESULTS_FILE = "recorded-results.json"
FORMAT_VERSION = 1
RECORDED_ALGORITHMS: tuple[str, ...] = ("LaCAM", "SCRIMP", "DCC")
OBS_RADIUS = 5  # POGEMA's default view, which the benchmark keeps


@dataclass(frozen=True)
class BenchmarkSet:
    """One classic-MAPF set of the benchmark: where its files are and how its entries are ordered."""

    suite: str  # our suite name, e.g. "pogema-random"
    folder: str  # the benchmark's folder under raw_data_MAPF/, e.g. "01-random"
    maps_path: str  # the maps file the suite's map texts come from (in the benchmark repository)
    description: str

    @property
    def config_path(self) -> str:
        return f"raw_data_MAPF/{self.folder}/{self.folder}.yaml"

    def results_path(self, algorithm: str) -> str:
        return f"raw_data_MAPF/{self.folder}/{algorithm}.json"


# The warehouse's map text comes from algorithms/experiments/ ('!' neither, '@' start, '$' goal): the
# recorded LaCAM and SCRIMP results were made on that encoding, not on raw_data_MAPF's (see docs/suites.md).
WAREHOUSE_MAPS = "algorithms/experiments/03-warehouse/maps.yaml"
WAREHOUSE_OTHER_MAPS = "raw_data_MAPF/03-warehouse/maps.yaml"

SETS: Mapping[str, BenchmarkSet] = MappingProxyType(
    {
        s.suite: s
        for s in (
            BenchmarkSet(
                "pogema-random",
                "01-random",
                "raw_data_MAPF/01-random/maps.yaml",
                "128 random maps of 17 to 21 rows and columns, 8 to 64 agents, seed 0",
            ),
            BenchmarkSet(
                "pogema-mazes",
                "02-mazes",
                "raw_data_MAPF/02-mazes/maps.yaml",
                "128 mazes of 17 to 21 rows and columns, 8 to 64 agents, seed 0",
            ),
            BenchmarkSet(
                "pogema-warehouse",
                "03-warehouse",
                WAREHOUSE_MAPS,
                "the 33x46 warehouse wfi_warehouse, seeds 0..127, 32 to 192 agents; starts on the side "
                "cells, goals beside the shelves",
            ),
            BenchmarkSet(
                "pogema-movingai",
                "04-movingai",
                "raw_data_MAPF/04-movingai/maps.yaml",
                "128 64x64 crops of 8 MovingAI city maps, 64 to 256 agents, seed 0, 256 steps",
            ),
            BenchmarkSet(
                "pogema-puzzles",
                "05-puzzles",
                "raw_data_MAPF/05-puzzles/maps.yaml",
                "16 5x5 puzzles, seeds 0..9 (seed-major: all 16 maps of seed 0 first), 2 to 4 agents",
            ),
        )
    }
)
SUITE_NAMES: tuple[str, ...] = tuple(SETS)


def set_path(name: str, data_dir: str | Path | None = None) -> Path:
    """Where the file of benchmark suite `name` lives (in `data_dir`, default `envs/data/pogema-benchmark/`)."""
    _check_name(name)
    return Path(data_dir if data_dir is not None else DATA_DIR) / f"{name}.json"


def _check_name(name: str) -> None:
    if not isinstance(name, str):
        raise SuiteError(f"a POGEMA benchmark suite is named by a suite's name, got a {type(name).__name__}")
    if name not in SETS:
        raise SuiteError(f"unknown POGEMA benchmark suite {name!r}; known: {', '.join(SUITE_NAMES)}")


def entry_name(suite: str, index: int, map_name: str, seed: int) -> str:
    """A benchmark entry's scenario name, e.g. `pogema-random/005 validation-random-seed-005 (seed 0)`."""
    return f"{suite}/{index:03d} {map_name} (seed {seed})"


# --- loading ------------------------------------------------------------------------------------


def load_benchmark_suite(name: str, data_dir: str | Path | None = None) -> Suite:
    """The suite of benchmark set `name`, read from its file (cached per file and modification time)."""
    path = set_path(name, data_dir).resolve()
    return _load_cached(str(path), name, file_stamp(path))


def _read_json(path: Path, what: str) -> dict[str, Any]:
    data = read_json_object(path, what, "python -m envs.suites import-pogema-benchmark --repo DIR")
    if data.get("format") != FORMAT_VERSION:
        raise SuiteError(f"{path}: expected a {what} of format {FORMAT_VERSION}")
    return data


@functools.lru_cache(maxsize=8)
def _load_cached(path: str, name: str, stamp: int) -> Suite:
    with malformed_file(path, "python -m envs.suites import-pogema-benchmark --repo DIR"):
        data = _read_json(Path(path), "benchmark suite file")
        if data.get("suite") != name:
            raise SuiteError(f"{path}: expected suite {name!r}, got {data.get('suite')!r}")
        grids = {map_name: Grid.from_string("\n".join(rows), name=map_name) for map_name, rows in data["maps"].items()}
        counts = tuple(int(k) for k in data["agent_counts"])
        largest = max(counts)
        scenarios, seeds, names = [], [], []
        for index, (map_name, seed) in enumerate(data["entries"]):
            if map_name not in grids:
                raise SuiteError(f"{path}: entry {index} names map {map_name!r}, which the file does not hold")
            label = entry_name(name, index, map_name, int(seed))
            scenarios.append(pogema_scenario(grid=grids[map_name], num_agents=largest, seed=int(seed), name=label))
            seeds.append(int(seed))
            names.append(map_name)
        info = MappingProxyType({k: v for k, v in data.items() if k not in ("maps", "entries", "other_encoding")})
        return Suite(
            name,
            tuple(scenarios),
            tuple(seeds),
            info,
            settings=EnvSettings(**data["settings"]),
            agent_counts=counts,
            placement=POGEMA_PLACEMENT,
            map_names=tuple(names),
        )


@dataclass(frozen=True)
class RecordedResult:
    """One instance's metrics as the benchmark recorded them (POGEMA's classic-MAPF metrics).

    `index` is the entry of our suite (`suite.instance(index, num_agents)` is the instance);
    `ep_length` is POGEMA's episode length (steps played), not our EL.
    """

    algorithm: str
    suite: str
    index: int
    map_name: str
    seed: int
    num_agents: int
    CSR: float
    ISR: float
    SoC: int
    makespan: int
    ep_length: int

    def metrics(self) -> dict[str, float]:
        return {
            "CSR": self.CSR,
            "ISR": self.ISR,
            "SoC": self.SoC,
            "makespan": self.makespan,
            "ep_length": self.ep_length,
        }


RESULT_COLUMNS = ("num_agents", "CSR", "ISR", "SoC", "makespan", "ep_length")


def recorded_results(
    suite: str, algorithm: str, data_dir: str | Path | None = None
) -> Mapping[tuple[int, int], RecordedResult]:
    """The benchmark's recorded results of `algorithm` (LaCAM, SCRIMP or DCC) on `suite`, keyed (entry index, agents)."""
    _check_name(suite)
    if algorithm not in RECORDED_ALGORITHMS:
        raise SuiteError(f"no recorded results for {algorithm!r}; recorded: {', '.join(RECORDED_ALGORITHMS)}")
    path = (Path(data_dir) if data_dir is not None else DATA_DIR) / RESULTS_FILE
    return _results_cached(str(path.resolve()), file_stamp(path), suite, algorithm, str(set_path(suite, data_dir)))


@functools.lru_cache(maxsize=16)
def _results_cached(
    path: str, stamp: int, suite: str, algorithm: str, suite_file: str
) -> Mapping[tuple[int, int], RecordedResult]:
    data = _read_json(Path(path), "recorded-results file")
    if tuple(data.get("columns", ())) != RESULT_COLUMNS:
        raise SuiteError(f"{path}: expected columns {RESULT_COLUMNS}, got {data.get('columns')}")
    entries = _read_json(Path(suite_file), "benchmark suite file")["entries"]
    index_of = {(map_name, int(seed)): i for i, (map_name, seed) in enumerate(entries)}
    out: dict[tuple[int, int], RecordedResult] = {}
    for key, rows in data["results"][suite][algorithm].items():
        map_name, _, seed_text = key.rpartition("@")
        index = index_of.get((map_name, int(seed_text)))
        if index is None:
            raise SuiteError(f"{path}: {suite} {algorithm} result {key!r} matches no entry of the suite")
        for k, csr, isr, soc, makespan, ep_length in rows:
            out[(index, int(k))] = RecordedResult(
                algorithm=algorithm,
                suite=suite,
                index=index,
                map_name=map_name,
                seed=int(seed_text),
                num_agents=int(k),
                CSR=float(csr),
                ISR=float(isr),
                SoC=int(soc),
                makespan=int(makespan),
                ep_length=int(ep_length),
            )
    return MappingProxyType(out)


# --- importing from the benchmark repository ----------------------------------------------------


class BenchmarkSource(RepositoryFiles):
    """Files of the benchmark repository at `COMMIT`: a checkout folder, or a git directory read with `git show`."""

    def __init__(self, repo: str | Path, commit: str = COMMIT):
        super().__init__(repo, commit, "raw_data_MAPF")


def parse_maps_yaml(text: str, source: str) -> dict[str, list[str]]:
    """The benchmark's maps.yaml: `name: |-` followed by the map's rows, indented (the only form it uses)."""
    maps: dict[str, list[str]] = {}
    current: list[str] | None = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        head = re.fullmatch(r'"?([^"\s:]+)"?:\s*\|-\s*', line)
        if head:
            current = maps.setdefault(head.group(1), [])
        elif line.startswith("  ") and current is not None:
            current.append(line.strip())
        elif line.strip():
            raise SuiteError(f"{source}:{lineno}: not a map header or an indented map row: {excerpt(line)}")
    return maps


def _config_value(text: str, key: str, source: str) -> Any:
    """The value of `key` in the config's `environment:` section: a scalar, or its `grid_search` list."""
    match = re.search(rf"^  {key}:[ \t]*(.*)$", text, flags=re.M)
    if match is None:
        raise SuiteError(f"{source}: no environment key {key!r}")
    scalar = match.group(1).split("#")[0].strip()
    if scalar:
        return _scalar(scalar)
    listed = re.compile(r"\s*grid_search:\s*\[(.*?)\]", flags=re.S).match(text, match.end())
    if listed is None:
        raise SuiteError(f"{source}: {key!r} is neither a scalar nor a grid_search list")
    return [_scalar(item) for item in listed.group(1).split(",") if item.strip()]


def _scalar(text: str) -> Any:
    text = text.strip().strip("'\"")
    return int(text) if re.fullmatch(r"-?\d+", text) else text


def _as_list(value: Any) -> list[Any]:
    return value if isinstance(value, list) else [value]


def _integers(value: Any, key: str, where: str) -> list[int]:
    """The config's `key` (one integer or a list of them) as a list of ints, or a SuiteError naming it."""
    values = _as_list(value)
    if not values or not all(isinstance(v, int) for v in values):
        raise SuiteError(
            f"{where}: {key} must be an integer or a grid_search list of integers, got {excerpt(str(value))}"
        )
    return values


def _checked_settings(settings: dict[str, Any], where: str) -> dict[str, Any]:
    """`settings` if they make valid `EnvSettings` (the rules the suite will be played under), else a SuiteError."""
    try:
        EnvSettings(**settings)
    except (TypeError, ValueError) as exc:
        raise SuiteError(f"{where}: {one_line(str(exc))}") from None
    return settings


def _checked_maps(maps: Mapping[str, list[str]], names: Sequence[str], source: str) -> dict[str, list[str]]:
    """The rows of each map of `names`, checked to be a map (`Grid.from_string`), or a SuiteError or GridError."""
    missing = [m for m in names if m not in maps]
    if missing:
        raise SuiteError(f"{source}: no map {excerpt(missing[0])}")
    for m in names:
        Grid.from_string("\n".join(maps[m]), name=f"{source} map {m}")
    return {m: maps[m] for m in names}


def build_set_document(source: BenchmarkSource, name: str) -> dict[str, Any]:
    """The file content of benchmark suite `name`, read from the benchmark repository."""
    spec = SETS[name]
    config = source.read(spec.config_path)
    where = f"{spec.config_path}@{source.commit[:7]}"
    collision = _config_value(config, "collision_system", where)
    on_target = _config_value(config, "on_target", where)
    steps = _config_value(config, "max_episode_steps", where)
    counts = _integers(_config_value(config, "num_agents", where), "num_agents", where)
    seeds = _integers(_config_value(config, "seed", where), "seed", where)
    map_names = [str(m) for m in _as_list(_config_value(config, "map_name", where))]
    maps = _checked_maps(parse_maps_yaml(source.read(spec.maps_path), spec.maps_path), map_names, spec.maps_path)
    settings = {"collision": collision, "on_target": on_target, "max_episode_steps": steps, "obs_radius": OBS_RADIUS}
    document: dict[str, Any] = {
        "suite": name,
        "format": FORMAT_VERSION,
        "description": spec.description,
        "source": {
            "repository": REPOSITORY,
            "commit": source.commit,
            "license": LICENSE,
            "config": spec.config_path,
            "maps": spec.maps_path,
        },
        "command": "python -m envs.suites import-pogema-benchmark --repo DIR",
        "settings": _checked_settings(settings, where),
        "agent_counts": counts,
        "seeds": seeds,
        "placement": "POGEMA 1.4.0 GridConfig(map=MAP, num_agents=k, seed=SEED) for each agent count k",
        "entries": [[m, s] for s in seeds for m in map_names],
        "maps": maps,
    }
    if name == "pogema-warehouse":
        other = parse_maps_yaml(source.read(WAREHOUSE_OTHER_MAPS), WAREHOUSE_OTHER_MAPS)
        other = _checked_maps(other, ["wfi_warehouse"], WAREHOUSE_OTHER_MAPS)
        document["other_encoding"] = {
            "source": WAREHOUSE_OTHER_MAPS,
            "note": "the same warehouse with '.' (start or goal), '@' (start) and '$' (goal): it gives other "
            "instances, on which the recorded results are impossible (docs/suites.md); not used",
            "map": other["wfi_warehouse"],
        }
    return document


def build_results_document(source: BenchmarkSource) -> dict[str, Any]:
    """The recorded results (`RECORDED_ALGORITHMS`) of every set, keyed `map_name@seed`, one row per agent count."""
    results: dict[str, dict[str, dict[str, list[list[Any]]]]] = {}
    for name, spec in SETS.items():
        config = source.read(spec.config_path)
        defaults = {key: _config_value(config, key, spec.config_path) for key in ("map_name", "seed")}
        results[name] = {}
        for algorithm in RECORDED_ALGORITHMS:
            rows: dict[str, list[list[Any]]] = {}
            path = spec.results_path(algorithm)
            records = parse_json(source.read(path), path)
            if not isinstance(records, list):
                raise SuiteError(f"{path}: expected a JSON list of result records, got {type(records).__name__}")
            for number, record in enumerate(records):
                key, row = _result_row(record, algorithm, defaults, f"{path}: record {number}")
                rows.setdefault(key, []).append(row)
            for key in rows:
                rows[key].sort(key=lambda row: row[0])
            results[name][algorithm] = dict(sorted(rows.items()))
    return {
        "format": FORMAT_VERSION,
        "description": "per-instance metrics the benchmark recorded (raw_data_MAPF/<set>/<algorithm>.json); "
        "rows [num_agents, CSR, ISR, SoC, makespan, ep_length] under 'map_name@seed' (seed: the record's "
        "env_grid_search seed, else the config's)",
        "source": {"repository": REPOSITORY, "commit": source.commit, "license": LICENSE},
        "command": "python -m envs.suites import-pogema-benchmark --repo DIR",
        "columns": list(RESULT_COLUMNS),
        "results": results,
    }


def _result_row(record: Any, algorithm: str, defaults: Mapping[str, Any], where: str) -> tuple[str, list[Any]]:
    """A result record's key `map_name@seed` and its row [num_agents, CSR, ISR, SoC, makespan, ep_length] (the map
    and seed default to the config's), or a SuiteError saying which record is malformed."""
    try:
        grid_search, metrics = record["env_grid_search"], record["metrics"]
        found = record.get("algorithm")
        map_name = grid_search.get("map_name", defaults["map_name"])
        seed, num_agents = grid_search.get("seed", defaults["seed"]), grid_search["num_agents"]
        row = [num_agents, *(metrics[c] for c in RESULT_COLUMNS[1:])]
    except (KeyError, TypeError, AttributeError) as exc:
        raise SuiteError(
            f"{where}: not a benchmark result record ({type(exc).__name__}: {one_line(str(exc))})"
        ) from None
    if found != algorithm:
        raise SuiteError(f"{where}: a record of {excerpt(str(found))}, not {algorithm}")
    if not isinstance(map_name, str) or "@" in map_name or not all(_is_int(v) for v in (seed, num_agents)):
        raise SuiteError(f"{where}: map_name must be a name, seed and num_agents integers")
    if not all(_is_int(v) or (isinstance(v, float) and math.isfinite(v)) for v in row):
        raise SuiteError(f"{where}: the metrics {', '.join(RESULT_COLUMNS[1:])} must be finite numbers")
    return f"{map_name}@{seed}", row


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def dumps_set(document: Mapping[str, Any]) -> str:
    """A benchmark suite document as the exact text of its file: metadata indented, one map row per line."""
    meta = {k: v for k, v in document.items() if k not in ("entries", "maps", "other_encoding")}
    parts = [_dumps_meta(meta)]
    entries = ",\n".join(f"    {json.dumps(e)}" for e in document["entries"])
    parts.append(f',\n  "entries": [\n{entries}\n  ]')
    parts.append(',\n  "maps": {\n' + ",\n".join(_dumps_map(k, rows) for k, rows in document["maps"].items()) + "\n  }")
    if "other_encoding" in document:
        other = dict(document["other_encoding"])
        rows = other.pop("map")
        head = ", ".join(f"{json.dumps(k)}: {json.dumps(v)}" for k, v in other.items())
        parts.append(f',\n  "other_encoding": {{{head},\n' + _dumps_map("map", rows) + "}")
    return "".join(parts) + "\n}\n"


def _dumps_meta(meta: Mapping[str, Any]) -> str:
    """The opening `{` and the metadata keys, one per line (a dict indented, a list on one line), no closing brace."""
    lines = []
    for key, value in meta.items():
        text = json.dumps(value, indent=2).replace("\n", "\n  ") if isinstance(value, dict) else json.dumps(value)
        lines.append(f"  {json.dumps(key)}: {text}")
    return "{\n" + ",\n".join(lines)


def _dumps_map(key: str, rows: Sequence[str]) -> str:
    body = ",\n".join(f"      {json.dumps(row)}" for row in rows)
    return f"    {json.dumps(key)}: [\n{body}\n    ]"


def dumps_results(document: Mapping[str, Any]) -> str:
    """The recorded-results document as file text: one line per (suite, algorithm, map@seed)."""
    meta = {k: v for k, v in document.items() if k != "results"}
    suites = []
    for suite, by_algorithm in document["results"].items():
        algos = []
        for algorithm, rows in by_algorithm.items():
            body = ",\n".join(
                f"        {json.dumps(k)}: {json.dumps(v, separators=(',', ':'))}" for k, v in rows.items()
            )
            algos.append(f"      {json.dumps(algorithm)}: {{\n{body}\n      }}")
        suites.append(f"    {json.dumps(suite)}: {{\n" + ",\n".join(algos) + "\n    }")
    return _dumps_meta(meta) + ',\n  "results": {\n' + ",\n".join(suites) + "\n  }\n}\n"


def import_benchmark(repo: str | Path, out_dir: str | Path | None = None, check: bool = False) -> int:
    """Write (or with `check`, compare) the suite files and the recorded results; 1 if a checked file differs."""
    source = BenchmarkSource(repo)
    out = Path(out_dir) if out_dir is not None else DATA_DIR
    texts = {set_path(name, out): dumps_set(build_set_document(source, name)) for name in SETS}
    texts[out / RESULTS_FILE] = dumps_results(build_results_document(source))
    return write_or_check(texts, check, "the benchmark")

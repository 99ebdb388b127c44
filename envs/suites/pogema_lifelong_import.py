"""`python -m envs.suites import-pogema-lifelong --repo DIR`: the POGEMA benchmark's lifelong sets into our files.

Reads, at the benchmark's commit, each set's config (`raw_data_LMAPF/<set>/<set>.yaml`: rules, agent counts,
maps, seeds), maps (`raw_data_LMAPF/<set>/maps.yaml`), instances (`algorithms/experiments/<set>/<set>-lmapf.yaml`:
`agents_xy` and `targets_xy` per map and seed) and recorded results (`raw_data_LMAPF/<set>/<ALG>.json`), checks
that they agree (every (map, seed) of the config has one instance at the largest agent count, its starts free and
its goals reachable), and writes `envs/data/pogema-lifelong/<suite>.json.gz` per set, `recorded-results.json.gz`,
the benchmark's LICENSE and our NOTICE. Cells are stored as flat indices `row * cols + col` of the unbordered map.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from envs.errors import EnvsError
from envs.grid import Grid, excerpt, one_line
from envs.scenario import Scenario
from envs.suites.pogema_benchmark import (
    COMMIT,
    LICENSE,
    REPOSITORY,
    _as_list,
    _checked_maps,
    _checked_settings,
    _config_value,
    _integers,
    _is_int,
    parse_maps_yaml,
)
from envs.suites.pogema_lifelong import (
    DATA_DIR,
    FORMAT_VERSION,
    IMPORT_COMMAND,
    MAX_JSON_BYTES,
    OBS_RADIUS,
    PUBLISHED,
    RECORDED_ALGORITHMS,
    RESULT_COLUMNS,
    RESULTS_FILE,
    SETS,
    LifelongSet,
    gzip_text,
    pogema_goal_sequences,
    possible_cell_orders,
    read_gzip_json,
    set_path,
)
from envs.suites.suite import RepositoryFiles, SuiteError, _is_regular_file, parse_json, write_or_check

NOTICE = f"""POGEMA Benchmark data (lifelong MAPF)

The files in this folder hold data from the POGEMA Benchmark
(github.com/{REPOSITORY}), commit {COMMIT}
(2025-06-23), which is licensed under the Apache License, Version 2.0. LICENSE in this folder is that
repository's licence file, copied unchanged.

What was taken, and how it was changed:

- pogema-lifelong-<set>.json.gz (random, mazes, warehouse, movingai, puzzles): the map texts of
  raw_data_LMAPF/<NN-set>/maps.yaml, unchanged row for row; the agent counts, seeds, map names and env
  settings of raw_data_LMAPF/<NN-set>/<NN-set>.yaml; the agents_xy and targets_xy of every scenario of
  algorithms/experiments/<NN-set>/<NN-set>-lmapf.yaml, each cell (row, col) written as row * cols + col;
  converted from YAML to JSON and gzip-compressed. For the warehouse these published scenarios (made on
  raw_data_LMAPF/03-warehouse/maps.yaml) are kept under "published"; the suite's own entries are made here
  on the map text of algorithms/experiments/03-warehouse/maps.yaml, on which the recorded results were
  made, by POGEMA 1.4.0's placement and goal rule (reimplemented, checked against POGEMA).
- recorded-results.json.gz: the avg_throughput and runtime of every record of
  raw_data_LMAPF/<NN-set>/<ALG>.json for the ten algorithms {", ".join(RECORDED_ALGORITHMS)},
  regrouped by map and seed; the other metrics are left out.

The files are written by `{IMPORT_COMMAND}` (envs/suites/pogema_lifelong_import.py), which a test reruns
against the repository when a copy is at hand. See docs/suites.md, "The POGEMA benchmark's lifelong sets".
"""


class LifelongSource(RepositoryFiles):
    """Files of the benchmark repository at `COMMIT`: a checkout folder, or a git directory read with `git show`."""

    def __init__(self, repo: str | Path, commit: str = COMMIT):
        super().__init__(repo, commit, "raw_data_LMAPF")


# --- the instances file: a YAML dump whose scenarios hold flow lists of integers -------------------


def parse_scenarios(text: str, source: str) -> dict[str, dict[str, Any]]:
    """The `scenarios:` section of a `<set>-lmapf.yaml`: per scenario key, its `map_name`, `seed`, `agents_xy` and
    `targets_xy` (flow lists of integers, which may wrap over lines). Anything else there is a SuiteError."""
    lines = text.splitlines()
    try:
        first = lines.index("scenarios:") + 1
    except ValueError:
        raise SuiteError(f"{source}: no top-level 'scenarios:' section") from None
    scenarios: dict[str, dict[str, list[str]]] = {}
    fields: dict[str, list[str]] | None = None
    value: list[str] | None = None
    for lineno, line in enumerate(lines[first:], start=first + 1):
        if line and not line.startswith(" "):
            break  # the next top-level key
        key = re.fullmatch(r"  (\S+):\s*", line)
        field = re.fullmatch(r"    ([a-z_]+):(.*)", line)
        if key:
            fields = scenarios.setdefault(key.group(1), {})
        elif field and fields is not None:
            value = fields.setdefault(field.group(1), [])
            value.append(field.group(2))
        elif line.startswith("      ") and value is not None:
            value.append(line)
        elif line.strip():
            raise SuiteError(f"{source}:{lineno}: not a scenario key, field or continuation: {excerpt(line)}")
    return {key: _scenario_fields(key, raw, source) for key, raw in scenarios.items()}


def _scenario_fields(key: str, raw: Mapping[str, list[str]], source: str) -> dict[str, Any]:
    where = f"{source}: scenario {excerpt(key)}"
    missing = [f for f in ("map_name", "seed", "agents_xy", "targets_xy") if f not in raw]
    if missing:
        raise SuiteError(f"{where}: no field {missing[0]!r}")
    text = {f: " ".join(part.strip() for part in parts) for f, parts in raw.items()}
    seed = text["seed"].strip()
    if not re.fullmatch(r"\d+", seed):
        raise SuiteError(f"{where}: seed must be a non-negative integer, got {excerpt(seed)}")
    return {
        "map_name": text["map_name"].strip().strip("'\""),
        "seed": int(seed),
        "agents_xy": _cell_list(text["agents_xy"], 2, f"{where} agents_xy"),
        "targets_xy": _cell_list(text["targets_xy"], 3, f"{where} targets_xy"),
    }


def _cell_list(text: str, depth: int, where: str) -> Any:
    """A flow list of integers nested `depth` deep (2: cells; 3: lists of cells), or a SuiteError."""
    value = parse_json(text, where)

    def ok(item: Any, level: int) -> bool:
        if level == 0:
            return isinstance(item, list) and len(item) == 2 and all(_is_int(v) and v >= 0 for v in item)
        return isinstance(item, list) and len(item) > 0 and all(ok(v, level - 1) for v in item)

    if not ok(value, depth - 1):
        raise SuiteError(f"{where}: expected lists of [row, col] pairs of non-negative integers {depth} deep")
    return value


# --- building the files ---------------------------------------------------------------------------


def _flat(cells: list[list[int]], grid: Grid) -> list[int]:
    return [r * grid.cols + c for r, c in cells]


def build_set_document(source: LifelongSource, name: str) -> dict[str, Any]:
    """The file content of lifelong suite `name`, read from the benchmark repository and checked. For the
    warehouse, whose published scenarios are not those of the recorded results, the entries are made on the
    results' map text and the published scenarios kept under `published`."""
    spec = SETS[name]
    config = source.read(spec.config_path)
    where = f"{spec.config_path}@{source.commit[:7]}"
    settings = {
        "collision": _config_value(config, "collision_system", where),
        "on_target": _config_value(config, "on_target", where),
        "max_episode_steps": _config_value(config, "max_episode_steps", where),
        "obs_radius": OBS_RADIUS,
    }
    _checked_settings(settings, where)
    counts = _integers(_config_value(config, "num_agents", where), "num_agents", where)
    seeds = _integers(_config_value(config, "seed", where), "seed", where)
    map_names = [str(m) for m in _as_list(_config_value(config, "map_name", where))]
    maps = _checked_maps(parse_maps_yaml(source.read(spec.maps_path), spec.maps_path), map_names, spec.maps_path)
    grids = {m: Grid.from_string("\n".join(rows), name=m) for m, rows in maps.items()}
    instances = source.read(spec.instances_path)
    _check_same_environment(config, instances, spec)
    scenarios = parse_scenarios(instances, spec.instances_path)
    by_instance = {(s["map_name"], s["seed"]): (key, s) for key, s in scenarios.items()}
    wanted = [(m, s) for s in seeds for m in map_names]
    if len(by_instance) != len(scenarios) or set(by_instance) != set(wanted):
        raise SuiteError(
            f"{spec.instances_path}: its {len(scenarios)} scenarios are not one per (map, seed) of {spec.config_path} "
            f"({len(wanted)})"
        )
    entries = [_entry(spec, *by_instance[m_s], grids[m_s[0]], max(counts)) for m_s in wanted]
    document = {
        "suite": name,
        "format": FORMAT_VERSION,
        "description": spec.description,
        "source": {
            "repository": REPOSITORY,
            "commit": source.commit,
            "license": LICENSE,
            "config": spec.config_path,
            "maps": spec.maps_path,
            "instances": spec.instances_path,
        },
        "command": IMPORT_COMMAND,
        "settings": _checked_settings(settings, where),
        "agent_counts": counts,
        "seeds": seeds,
        "cells": "row * cols + col of the unbordered map; goals: each agent's targets_xy sequence",
        "goal_rule": "POGEMA 1.4.0 get_lifelong_targets_xy (envs.suites.pogema_lifelong.pogema_goal_sequences)",
        "maps": maps,
        "entries": entries,
    }
    if spec.results_maps:
        document.update(_results_encoding(source, spec, map_names, wanted, max(counts), settings["max_episode_steps"]))
        document[PUBLISHED] = {
            "note": f"the scenarios of {spec.instances_path}, made on {spec.maps_path}; the recorded results are "
            "impossible on them (docs/suites.md), so the suite does not play them",
            "maps": maps,
            "entries": entries,
        }
    return document


def _results_encoding(
    source: LifelongSource, spec: LifelongSet, names: list[str], wanted: list[tuple[str, int]], agents: int, steps: int
) -> dict[str, Any]:
    """The maps and entries on the map text the recorded results were made on (`spec.results_maps`): POGEMA
    1.4.0's placement of `agents` agents with each seed, and its goal sequences (`pogema_goal_sequences`)."""
    maps = _checked_maps(parse_maps_yaml(source.read(spec.results_maps), spec.results_maps), names, spec.results_maps)
    grids = {m: Grid.from_string("\n".join(rows), name=m) for m, rows in maps.items()}
    entries = []
    for map_name, seed in wanted:
        grid = grids[map_name]
        if grid.possible_starts is None or len(grid.possible_starts) < agents:
            raise SuiteError(f"{spec.results_maps}: map {map_name} lists fewer than {agents} possible starts")
        starts, goals = (cells[:agents] for cells in possible_cell_orders(grid, seed))
        sequences = [s.tolist() for s in pogema_goal_sequences(grid, starts, goals, seed, steps)]
        scenario = {"map_name": map_name, "seed": seed, "agents_xy": starts.tolist(), "targets_xy": sequences}
        entries.append(_entry(spec, f"pogema-1.4.0 seed {seed}", scenario, grid, agents))
    return {
        "maps": maps,
        "entries": entries,
        "goal_rule": "generated here: POGEMA 1.4.0's placement (generate_from_possible_positions) and "
        "get_lifelong_targets_xy on this map text (pogema_goal_sequences), checked against POGEMA 1.4.0",
        "source": {
            "repository": REPOSITORY,
            "commit": source.commit,
            "license": LICENSE,
            "config": spec.config_path,
            "maps": spec.results_maps,
            "published_instances": spec.instances_path,
            "published_maps": spec.maps_path,
        },
    }


def _check_same_environment(config: str, instances: str, spec: LifelongSet) -> None:
    """A SuiteError unless the instances file's environment has the config's rules and agent counts."""
    for key in ("collision_system", "on_target", "max_episode_steps", "num_agents"):
        ours = _config_value(config, key, spec.config_path)
        theirs = _config_value(instances, key, spec.instances_path)
        if ours != theirs:
            raise SuiteError(
                f"{spec.instances_path}: {key} is {excerpt(str(theirs))}, {spec.config_path} says {excerpt(str(ours))}"
            )


def _entry(spec: LifelongSet, key: str, scenario: Mapping[str, Any], grid: Grid, agents: int) -> dict[str, Any]:
    """One instance's file entry, after checking it is a valid lifelong scenario of `agents` agents on `grid`."""
    starts, sequences = scenario["agents_xy"], scenario["targets_xy"]
    where = f"{spec.instances_path}: scenario {key}"
    if len(starts) != agents or len(sequences) != agents:
        raise SuiteError(
            f"{where}: {len(starts)} starts and {len(sequences)} goal sequences, expected {agents} (the largest count)"
        )
    try:
        Scenario(grid, np.array(starts), np.array([s[0] for s in sequences]), name=key, goal_sequences=sequences)
    except EnvsError as exc:  # a start on a wall, two agents on one cell, an unreachable goal, ...
        raise SuiteError(f"{where}: {one_line(str(exc))}") from None
    return {
        "scenario": key,
        "map": scenario["map_name"],
        "seed": scenario["seed"],
        "starts": _flat(starts, grid),
        "goals": [_flat(sequence, grid) for sequence in sequences],
    }


def build_results_document(source: LifelongSource) -> dict[str, Any]:
    """The recorded throughput and runtime of every algorithm on every set, keyed `map_name@seed`, one row per count."""
    results: dict[str, dict[str, dict[str, list[list[Any]]]]] = {}
    for name, spec in SETS.items():
        config = source.read(spec.config_path)
        defaults = {key: _config_value(config, key, spec.config_path) for key in ("map_name", "seed")}
        results[name] = {}
        for algorithm in RECORDED_ALGORITHMS:
            path = spec.results_path(algorithm)
            records = parse_json(source.read(path), path)
            if not isinstance(records, list):
                raise SuiteError(f"{path}: expected a JSON list of result records, got {type(records).__name__}")
            rows: dict[str, list[list[Any]]] = {}
            for number, record in enumerate(records):
                key, row = _result_row(record, algorithm, defaults, f"{path}: record {number}")
                if any(r[0] == row[0] for r in rows.get(key, [])):
                    raise SuiteError(f"{path}: record {number}: a second record of {key} at {row[0]} agents")
                rows.setdefault(key, []).append(row)
            for key in rows:
                rows[key].sort(key=lambda r: r[0])
            results[name][algorithm] = dict(sorted(rows.items()))
    return {
        "format": FORMAT_VERSION,
        "description": "per-instance lifelong metrics the benchmark recorded (raw_data_LMAPF/<set>/<ALG>.json); rows "
        "[num_agents, avg_throughput, runtime] under 'map_name@seed' (each the record's env_grid_search value, else "
        "the config's)",
        "source": {"repository": REPOSITORY, "commit": source.commit, "license": LICENSE},
        "command": IMPORT_COMMAND,
        "columns": list(RESULT_COLUMNS),
        "results": results,
    }


def _result_row(record: Any, algorithm: str, defaults: Mapping[str, Any], where: str) -> tuple[str, list[Any]]:
    """A record's key `map_name@seed` and row [num_agents, avg_throughput, runtime], or a one-line SuiteError."""
    try:
        grid_search, metrics, found = record["env_grid_search"], record["metrics"], record.get("algorithm")
        map_name = grid_search.get("map_name", defaults["map_name"])
        seed, num_agents = grid_search.get("seed", defaults["seed"]), grid_search["num_agents"]
        row = [num_agents, metrics["avg_throughput"], metrics["runtime"]]
    except (KeyError, TypeError, AttributeError) as exc:
        raise SuiteError(
            f"{where}: not a benchmark result record ({type(exc).__name__}: {one_line(str(exc))})"
        ) from None
    if found != algorithm:
        raise SuiteError(f"{where}: a record of {excerpt(str(found))}, not {algorithm}")
    if not isinstance(map_name, str) or "@" in map_name or not all(_is_int(v) for v in (seed, num_agents)):
        raise SuiteError(f"{where}: map_name must be a name, seed and num_agents integers")
    if not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0 and v < float("inf") for v in row[1:]
    ):
        raise SuiteError(f"{where}: avg_throughput and runtime must be finite non-negative numbers")
    return f"{map_name}@{seed}", row


# --- writing ------------------------------------------------------------------------------------


def dumps_compact(document: Mapping[str, Any]) -> str:
    """A document as compact, deterministic JSON text (what is gzip-compressed into its file)."""
    return json.dumps(document, separators=(",", ":"), ensure_ascii=True) + "\n"


def write_or_check_gzip(texts: Mapping[Path, str], check: bool, source: str) -> int:
    """Write each text gzip-compressed to its path, or with `check` compare it with the decompressed file there
    (compressed bytes may differ between zlib builds; the content may not); 1 if a checked file differs."""
    status = 0
    for path, text in texts.items():
        if not check:
            _write_bytes(path, gzip_text(text))
            continue
        try:
            same = _is_regular_file(path) and dumps_compact(read_gzip_json(path, "file")) == text
        except SuiteError:
            same = False
        print(f"{path}: {'matches' if same else 'DIFFERS from'} {source}")
        status = status or (0 if same else 1)
    return status


def _write_bytes(path: Path, data: bytes) -> None:
    _is_regular_file(path)  # refuses a folder, FIFO or device in the way
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    except OSError as exc:
        raise SuiteError(f"{one_line(str(path))}: cannot write it ({exc.strerror or type(exc).__name__})") from None
    print(f"wrote {path} ({len(data)} bytes)")


def import_lifelong(repo: str | Path, out_dir: str | Path | None = None, check: bool = False) -> int:
    """Write (or with `check`, compare) the lifelong suite files, the recorded results, LICENSE and NOTICE."""
    source = LifelongSource(repo)
    out = Path(out_dir) if out_dir is not None else DATA_DIR
    documents = {set_path(name, out): dumps_compact(build_set_document(source, name)) for name in SETS}
    documents[out / RESULTS_FILE] = dumps_compact(build_results_document(source))
    too_big = [p for p, text in documents.items() if len(text) > MAX_JSON_BYTES]
    if too_big:
        raise SuiteError(f"{too_big[0]}: more than {MAX_JSON_BYTES} bytes of JSON, more than the loader reads")
    texts = {out / "LICENSE": source.read("LICENSE"), out / "NOTICE": NOTICE}
    status = write_or_check_gzip(documents, check, "the benchmark")
    return write_or_check(texts, check, "the benchmark") or status

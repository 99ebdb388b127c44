"""MovingAI's MAPF benchmark (Stern et al., SoCS 2019) as suites: its maps and its 25 "random" scenarios each.

Classical MAPF papers report on these maps: the k-agent instance of a scenario is its first k lines, agents
stay on their goals (classic MAPF: soft collisions, `on_target="nothing"`). Each suite `movingai-<map>` holds
the 25 scenarios `<map>-random-1` .. `-25` in that order, cut to the suite's largest agent count, with the
agent counts we evaluate at and a step limit (MovingAI has none; ours is three times the longest shortest
path among the suite's agents, rounded up to a multiple of 64, so that a limit never decides a solvable
instance LaCAM solves).

movingai.com cannot be reached from here: the files are read from a mirror of the benchmark inside a public
repository (`MIRROR`, at `COMMIT`), and each was compared byte for byte with the other mirrors we found
(docs/suites.md). `python -m envs.suites import-movingai --repo DIR [--check]` rebuilds the suite files in
`envs/data/movingai/` from that repository, recording every source file's SHA-256.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from envs.generators.cooperative import shortest_path_lengths
from envs.grid import Grid
from envs.scenario import Scenario
from envs.settings import EnvSettings
from envs.suites.suite import (
    FIRST_AGENTS,
    RepositoryFiles,
    Suite,
    SuiteError,
    file_stamp,
    malformed_file,
    read_json_object,
    write_or_check,
)

MIRROR = "Chengxixu1204/MAPF-Chengxi"  # a fork of MAPF-LNS2 that carries the benchmark's maps and scenarios
COMMIT = "6fb10c1811edc21508a378fcafd9720632534e8a"  # 2023-09-18
MAP_DIR = "instances/mapf-map"
SCEN_DIR = "instances/scen-random"
BENCHMARK = "MovingAI MAPF benchmark, https://movingai.com/benchmarks/mapf.html (Stern et al., SoCS 2019)"
DATA_DIR = Path(__file__).resolve().parent.parent / "data" / "movingai"
FORMAT_VERSION = 1
SCENARIOS_PER_MAP = 25
OBS_RADIUS = 5  # POGEMA's default view, as the POGEMA benchmark's suites keep


@dataclass(frozen=True)
class MovingAIMap:
    """One benchmark map and the agent counts its suite is evaluated at."""

    map_name: str
    agent_counts: tuple[int, ...]

    @property
    def suite(self) -> str:
        return f"movingai-{self.map_name}"


# Three counts per map, from a crowd LaCAM solves easily to one that is hard within the step limit; chosen
# from each map's free cells (|V|) before anything was played.
MAPS: Mapping[str, MovingAIMap] = MappingProxyType(
    {
        m.suite: m
        for m in (
            MovingAIMap("random-32-32-10", (50, 100, 200)),
            MovingAIMap("random-32-32-20", (50, 100, 150)),
            MovingAIMap("room-32-32-4", (25, 50, 100)),
            MovingAIMap("maze-32-32-2", (10, 20, 40)),
            MovingAIMap("warehouse-10-20-10-2-1", (50, 100, 200)),
            MovingAIMap("den520d", (50, 100, 200)),
        )
    }
)
SUITE_NAMES: tuple[str, ...] = tuple(MAPS)


def set_path(name: str, data_dir: str | Path | None = None) -> Path:
    """Where the file of MovingAI suite `name` lives (in `data_dir`, default `envs/data/movingai/`)."""
    if name not in MAPS:
        raise SuiteError(f"unknown MovingAI suite {name!r}; known: {', '.join(SUITE_NAMES)}")
    return Path(data_dir if data_dir is not None else DATA_DIR) / f"{name}.json"


def step_limit(longest_path: int) -> int:
    """The suite's episode length: three times its longest shortest path, rounded up to a multiple of 64."""
    return 64 * max(1, math.ceil(3 * longest_path / 64))


# --- loading ------------------------------------------------------------------------------------


def load_movingai_suite(name: str, data_dir: str | Path | None = None) -> Suite:
    """The suite of MovingAI map set `name`, read from its file (cached per file and modification time)."""
    path = set_path(name, data_dir).resolve()
    return _load_cached(str(path), name, file_stamp(path))


@functools.lru_cache(maxsize=8)
def _load_cached(path: str, name: str, stamp: int) -> Suite:
    with malformed_file(path, "python -m envs.suites import-movingai --repo DIR"):
        data = read_json_object(Path(path), "MovingAI suite file", "python -m envs.suites import-movingai --repo DIR")
        if data.get("suite") != name or data.get("format") != FORMAT_VERSION:
            raise SuiteError(
                f"{path}: expected suite {name!r} format {FORMAT_VERSION}, "
                f"got suite {data.get('suite')!r} format {data.get('format')!r}"
            )
        map_name = data["map_name"]
        grid = Grid.from_string("\n".join(data["map"]), name=map_name)
        scenarios = tuple(
            Scenario(grid, entry["starts"], entry["goals"], name=f"{name}/{entry['scen']}") for entry in data["entries"]
        )
        info = MappingProxyType({k: v for k, v in data.items() if k not in ("map", "entries")})
        return Suite(
            name,
            scenarios,
            tuple(range(1, len(scenarios) + 1)),  # the scenario numbers, random-1 .. random-25
            info,
            settings=EnvSettings(**data["settings"]),
            agent_counts=tuple(int(k) for k in data["agent_counts"]),
            placement=FIRST_AGENTS,
            map_names=(map_name,) * len(scenarios),
        )


# --- importing from the mirror ------------------------------------------------------------------


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def build_document(source: RepositoryFiles, name: str) -> dict[str, Any]:
    """The file content of MovingAI suite `name`, read from the mirror."""
    spec = MAPS[name]
    map_path = f"{MAP_DIR}/{spec.map_name}.map"
    map_text = source.read(map_path)
    grid = Grid.from_movingai_text(map_text, name=spec.map_name, source=map_path)
    largest = max(spec.agent_counts)
    entries, sources, longest = [], {map_path: _sha256(map_text)}, 0
    for number in range(1, SCENARIOS_PER_MAP + 1):
        scen = f"{spec.map_name}-random-{number}"
        scen_path = f"{SCEN_DIR}/{scen}.scen"
        text = source.read(scen_path)
        scenario = Scenario.from_movingai_text(grid, f"{spec.map_name}.map", text, largest, scen, scen_path)
        sources[scen_path] = _sha256(text)
        longest = max(longest, int(np.max(shortest_path_lengths(scenario))))
        entries.append({"scen": scen, "starts": scenario.starts.tolist(), "goals": scenario.goals.tolist()})
    return {
        "suite": name,
        "format": FORMAT_VERSION,
        "description": f"MovingAI map {spec.map_name} ({grid.rows}x{grid.cols}, {grid.num_free} free cells), "
        f"its {SCENARIOS_PER_MAP} random scenarios, the first "
        f"{', '.join(str(k) for k in spec.agent_counts)} agents",
        "benchmark": BENCHMARK,
        "source": {"repository": MIRROR, "commit": COMMIT, "sha256": sources},
        "command": "python -m envs.suites import-movingai --repo DIR",
        "map_name": spec.map_name,
        "settings": {
            "collision": "soft",
            "on_target": "nothing",
            "max_episode_steps": step_limit(longest),
            "obs_radius": OBS_RADIUS,
        },
        "agent_counts": list(spec.agent_counts),
        "longest_shortest_path": longest,
        "placement": "the first k lines of the scenario file for k agents (MovingAI's convention)",
        "map": grid.to_string().split("\n"),
        "entries": entries,
    }


def dumps_document(document: Mapping[str, Any]) -> str:
    """A MovingAI suite document as the exact text of its file: metadata indented, a map row or entry per line."""
    meta = {k: v for k, v in document.items() if k not in ("map", "entries")}
    head = json.dumps(meta, indent=2)[:-2]  # drop the closing "\n}"
    rows = ",\n".join(f"    {json.dumps(row)}" for row in document["map"])
    entries = ",\n".join(f"    {json.dumps(entry, separators=(',', ':'))}" for entry in document["entries"])
    return f'{head},\n  "map": [\n{rows}\n  ],\n  "entries": [\n{entries}\n  ]\n}}\n'


def import_movingai(repo: str | Path, out_dir: str | Path | None = None, check: bool = False) -> int:
    """Write (or with `check`, compare) every MovingAI suite file; 1 if a checked file differs."""
    out = Path(out_dir) if out_dir is not None else DATA_DIR
    source = RepositoryFiles(repo, COMMIT, MAP_DIR)
    texts = {set_path(name, out): dumps_document(build_document(source, name)) for name in MAPS}
    return write_or_check(texts, check, f"{MIRROR}@{COMMIT[:7]}")

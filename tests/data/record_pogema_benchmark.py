"""Record the POGEMA benchmark's classic-MAPF instances as real POGEMA 1.4.0 builds them, as test data.

What: for every suite file in ``envs/data/pogema-benchmark/`` (the benchmark's map texts, entries
``[map_name, seed]``, agent counts and rules), builds each instance the way the benchmark does --
``pogema_v0(GridConfig(map=TEXT, num_agents=k, seed=SEED, on_target=..., collision_system=...,
max_episode_steps=..., obs_radius=5, observation_type="MAPF"))`` then ``reset(seed=SEED)`` -- and
writes to ``pogema_benchmark_instances.json`` next to this file:

- ``hashes``: for every (entry, agent count) of every set, the first 16 hex digits of the SHA-256 of
  ``json.dumps({"starts": S, "goals": G}, separators=(",", ":"))``, S and G the ``[row, col]`` lists
  POGEMA gives (borders removed), in agent order;
- ``samples``: the full starts and goals of every 13th entry (0, 13, 26, ...) at the set's smallest
  and largest agent counts;
- ``other_encoding``: the same for the warehouse's other map text (``other_encoding`` in its file),
  which the suite does not use: hashes of every (seed, count).

``POGEMA_BENCHMARK.md`` documents the format. Nothing from the project is imported (POGEMA pins
gymnasium 0.28.1 and numpy <= 1.26.4, so it cannot share the project's venv); the project's files are
only read as JSON. Run from the repository root, with a scratch venv that holds POGEMA::

    python3 -m venv /tmp/pogema-venv && /tmp/pogema-venv/bin/pip install pogema==1.4.0
    /tmp/pogema-venv/bin/python tests/data/record_pogema_benchmark.py
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pogema
from pogema import GridConfig, pogema_v0

ROOT = Path(__file__).resolve().parents[2]
DATA_DIR = ROOT / "envs" / "data" / "pogema-benchmark"
SUITES = ("pogema-random", "pogema-mazes", "pogema-warehouse", "pogema-movingai", "pogema-puzzles")
OUT_PATH = Path(__file__).resolve().with_name("pogema_benchmark_instances.json")
SAMPLE_STRIDE = 13  # sampled entries: 0, 13, 26, ... (13 is prime to the 16 puzzles, so samples vary map and seed)

Cells = list[list[int]]


def instance_hash(starts: Cells, goals: Cells) -> str:
    """The first 16 hex digits of the SHA-256 of the instance's canonical JSON."""
    text = json.dumps({"starts": starts, "goals": goals}, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def pogema_instance(map_text: str, num_agents: int, seed: int, settings: dict[str, Any]) -> tuple[Cells, Cells]:
    """Starts and goals ([row, col], unpadded) of the benchmark's instance, from POGEMA's own env."""
    config = GridConfig(
        map=map_text,
        num_agents=num_agents,
        seed=seed,
        on_target=settings["on_target"],
        collision_system=settings["collision"],
        max_episode_steps=settings["max_episode_steps"],
        obs_radius=settings["obs_radius"],
        observation_type="MAPF",
    )
    env = pogema_v0(grid_config=config)
    env.reset(seed=seed)
    grid = env.unwrapped.grid
    starts = [[int(r), int(c)] for r, c in grid.get_agents_xy(ignore_borders=True)]
    goals = [[int(r), int(c)] for r, c in grid.get_targets_xy(ignore_borders=True)]
    assert len(starts) == len(goals) == num_agents
    return starts, goals


def record_set(name: str) -> dict[str, Any]:
    """Hashes of every instance of suite `name`, full cells of the sampled ones."""
    data = json.loads((DATA_DIR / f"{name}.json").read_text())
    settings, counts = data["settings"], data["agent_counts"]
    texts = {map_name: "\n".join(rows) for map_name, rows in data["maps"].items()}
    hashes: list[list[str]] = []
    samples: list[dict[str, Any]] = []
    for index, (map_name, seed) in enumerate(data["entries"]):
        row = []
        for k in counts:
            starts, goals = pogema_instance(texts[map_name], k, seed, settings)
            row.append(instance_hash(starts, goals))
            if index % SAMPLE_STRIDE == 0 and k in (min(counts), max(counts)):
                samples.append(
                    dict(index=index, map_name=map_name, seed=seed, num_agents=k, starts=starts, goals=goals)
                )
        hashes.append(row)
    out: dict[str, Any] = dict(agent_counts=counts, entries=data["entries"], hashes=hashes, samples=samples)
    if "other_encoding" in data:
        other = "\n".join(data["other_encoding"]["map"])
        out["other_encoding"] = dict(
            source=data["other_encoding"]["source"],
            hashes=[
                [instance_hash(*pogema_instance(other, k, seed, settings)) for k in counts]
                for _, seed in data["entries"]
            ],
        )
    return out


def main() -> None:
    info = dict(pogema=pogema.__version__, gymnasium=gymnasium.__version__, numpy=np.__version__)
    sets = {}
    for name in SUITES:
        sets[name] = record_set(name)
        print(f"{name}: {sum(len(r) for r in sets[name]['hashes'])} instances, {len(sets[name]['samples'])} samples")
    text = json.dumps(dict(info=info, hash="sha256(json starts/goals)[:16]", sets=sets), separators=(",", ":"))
    OUT_PATH.write_text(text + "\n")
    print(f"wrote {OUT_PATH} ({OUT_PATH.stat().st_size} bytes)")


if __name__ == "__main__":
    main()

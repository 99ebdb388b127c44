"""Record real POGEMA 1.4.0 ``observation_type="POMAPF"`` observations as test data.

What: runs 18 short POGEMA episodes -- on_target ``finish``, ``nothing`` and ``restart`` (lifelong), collision
systems ``priority`` and ``soft``, obs_radius 2 to 5, generated maps crowded enough for collisions and two
small given maps with agents on the border and in the corners -- and writes every POMAPF observation POGEMA
returns (reset and each step) with the joint action then taken and the agents' ``is_active`` flags to
``pogema_pomapf_observations.json`` next to this file. ``POGEMA_POMAPF.md`` documents the format.

Actions: each agent steps along a BFS shortest path (on the unpadded map) toward its *current* goal, which it
reads from its own observation (cell = start + ``xy``, goal = start + ``target_xy``); with probability 0.2
the move is replaced by a uniform random action. Both draws come from ``numpy.random.default_rng(seed)``.

Why: the project's POMAPF observation can be checked against POGEMA itself without POGEMA installed (it pins
gymnasium 0.28.1 and numpy <= 1.26.4, so it has its own venv). Nothing from the project is imported here; a
second run writes a byte-identical file.

Run from the repository root::

    python3 -m venv /tmp/pogema-venv && /tmp/pogema-venv/bin/pip install pogema==1.4.0
    /tmp/pogema-venv/bin/python tests/data/record_pogema_pomapf.py
"""

from __future__ import annotations

import json
import warnings
from collections import deque
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pogema
from pogema import GridConfig, pogema_v0

warnings.filterwarnings("ignore")  # POGEMA warns when a goal sequence starts over
OUT_PATH = Path(__file__).resolve().with_name("pogema_pomapf_observations.json")
MAX_RECORDED_STEPS = 40
RANDOM_ACTION_PROB = 0.2
KEYS = ("obstacles", "agents", "xy", "target_xy")
MOVES = GridConfig().MOVES

FIELDS = ("size", "density", "num_agents", "seed", "max_episode_steps", "obs_radius", "collision_system", "on_target")
ROWS: list[tuple[Any, ...]] = [
    (6, 0.2, 6, 8100, 32, 2, "priority", "finish"),
    (8, 0.2, 10, 8101, 40, 3, "soft", "finish"),
    (7, 0.1, 12, 8102, 40, 5, "soft", "finish"),
    (10, 0.3, 8, 8103, 40, 4, "priority", "finish"),
    (6, 0.2, 6, 8104, 40, 3, "priority", "nothing"),
    (9, 0.2, 12, 8105, 40, 5, "soft", "nothing"),
    (8, 0.1, 10, 8106, 30, 2, "soft", "nothing"),
    (11, 0.25, 9, 8107, 36, 4, "priority", "nothing"),
    (6, 0.2, 6, 8108, 30, 2, "soft", "restart"),
    (8, 0.2, 10, 8109, 40, 3, "priority", "restart"),
    (9, 0.1, 14, 8110, 40, 5, "soft", "restart"),
    (12, 0.3, 10, 8111, 40, 4, "priority", "restart"),
    (7, 0.2, 16, 8112, 40, 3, "soft", "restart"),
    (10, 0.2, 20, 8113, 40, 2, "soft", "finish"),
]
# Given maps: agents on the border and in the corners (obs radius larger than the map in one case).
CORNERS = "......\n.#..#.\n......\n.#..#."
GIVEN: list[dict[str, Any]] = [
    dict(
        map=CORNERS,
        agents_xy=[[0, 0], [0, 5], [3, 0], [3, 5], [2, 2]],
        targets_xy=[[3, 5], [3, 0], [0, 5], [0, 0], [0, 2]],
        num_agents=5,
        seed=8200,
        max_episode_steps=30,
        obs_radius=5,
        collision_system="soft",
        on_target="finish",
    ),
    dict(
        map=CORNERS,
        agents_xy=[[0, 0], [0, 5], [3, 0], [3, 5]],
        targets_xy=[[[3, 5], [0, 0]], [[3, 0], [0, 5], [2, 3]], [[0, 5], [3, 0]], [[0, 0], [2, 2]]],
        num_agents=4,
        seed=8201,
        max_episode_steps=30,
        obs_radius=4,
        collision_system="priority",
        on_target="restart",
    ),
    dict(
        map=CORNERS,
        agents_xy=[[0, 1], [1, 5], [3, 3], [2, 0]],
        targets_xy=[[3, 2], [2, 0], [0, 0], [0, 5]],
        num_agents=4,
        seed=8202,
        max_episode_steps=30,
        obs_radius=2,
        collision_system="soft",
        on_target="nothing",
    ),
    dict(
        map=CORNERS,
        agents_xy=[[0, 0], [0, 5], [3, 0], [3, 5], [1, 2], [2, 4]],
        num_agents=6,
        seed=8203,
        max_episode_steps=30,
        obs_radius=3,
        collision_system="soft",
        on_target="restart",
        targets_xy=[
            [[3, 5], [0, 0]],
            [[3, 0], [0, 5]],
            [[0, 5], [3, 0]],
            [[0, 0], [3, 5]],
            [[2, 3], [1, 2]],
            [[1, 3], [2, 4]],
        ],
    ),
]
EPISODES: list[dict[str, Any]] = [dict(zip(FIELDS, row)) for row in ROWS] + GIVEN

Cell = tuple[int, int]


def distances_to(goal: Cell, obstacles: np.ndarray) -> np.ndarray:
    """BFS distance (4-connected) from every cell to `goal` on the unpadded map; -1 = unreachable."""
    rows, cols = obstacles.shape
    dist = np.full((rows, cols), -1, dtype=np.int64)
    dist[goal] = 0
    queue: deque[Cell] = deque([goal])
    while queue:
        r, c = queue.popleft()
        for dr, dc in MOVES[1:]:
            nr, nc = r + dr, c + dc
            if 0 <= nr < rows and 0 <= nc < cols and not obstacles[nr, nc] and dist[nr, nc] < 0:
                dist[nr, nc] = dist[r, c] + 1
                queue.append((nr, nc))
    return dist


def greedy_action(pos: Cell, dist: np.ndarray) -> int:
    """The first move (in POGEMA's MOVES order) that lowers the BFS distance; 0 (wait) if none."""
    rows, cols = dist.shape
    best_action, best = 0, dist[pos]
    for action, (dr, dc) in enumerate(MOVES):
        nr, nc = pos[0] + dr, pos[1] + dc
        if 0 <= nr < rows and 0 <= nc < cols and 0 <= dist[nr, nc] < best:
            best_action, best = action, dist[nr, nc]
    return best_action


def pack(window: np.ndarray) -> str:
    """A 0/1 window as hex of its row-major bits (numpy.packbits), after checking it holds only 0.0 and 1.0."""
    assert np.isin(window, (0.0, 1.0)).all(), "a window holds a value other than 0 and 1"
    return np.packbits(window.reshape(-1).astype(np.uint8)).tobytes().hex()


def describe(value: Any) -> str:
    """A type/dtype/shape string, e.g. ``ndarray float32 (5, 5)`` or ``tuple[int, int]``."""
    if isinstance(value, np.ndarray):
        return f"ndarray {value.dtype} {value.shape}"
    return f"{type(value).__name__}[{', '.join(type(v).__name__ for v in value)}]"


def encode(obs: list[dict[str, Any]], seen: dict[str, set[str]]) -> list[list[Any]]:
    """Per agent [obstacles hex, agents hex, xy, target_xy]; each key's type added to `seen`."""
    out = []
    for view in obs:
        assert tuple(view) == KEYS, f"POMAPF keys {tuple(view)}"
        for key, value in view.items():
            seen.setdefault(key, set()).add(describe(value))
        out.append([pack(view["obstacles"]), pack(view["agents"]), list(view["xy"]), list(view["target_xy"])])
    return out


def choose(obs, starts, obstacles, tables, rng) -> list[int]:
    """Greedy move toward each agent's current goal (read from its own view), random with RANDOM_ACTION_PROB."""
    actions = []
    for view, (sr, sc) in zip(obs, starts):
        cell = (sr + view["xy"][0], sc + view["xy"][1])
        goal = (sr + view["target_xy"][0], sc + view["target_xy"][1])
        if goal not in tables:
            tables[goal] = distances_to(goal, obstacles)
        action = greedy_action(cell, tables[goal])
        if rng.random() < RANDOM_ACTION_PROB:
            action = int(rng.integers(len(MOVES)))
        actions.append(action)
    return actions


def record_episode(fields: dict[str, Any]) -> dict[str, Any]:
    """Run one episode and return its JSON-ready record."""
    config = GridConfig(**fields, observation_type="POMAPF")
    env = pogema_v0(grid_config=config)
    obs, infos = env.reset()
    grid = env.unwrapped.grid
    obstacles = grid.get_obstacles(ignore_borders=True).astype(np.int64)
    starts = [tuple(int(v) for v in s) for s in grid.get_agents_xy(ignore_borders=True)]
    goals = [list(map(int, g)) for g in grid.get_targets_xy(ignore_borders=True)]
    rng, tables = np.random.default_rng(config.seed), {}
    seen: dict[str, set[str]] = {}
    steps = [dict(obs=encode(obs, seen), active="".join("1" if i["is_active"] else "0" for i in infos), action=None)]
    ended = "max_recorded_steps"
    for _ in range(MAX_RECORDED_STEPS):
        actions = choose(obs, starts, obstacles, tables, rng)
        steps[-1]["action"] = "".join(map(str, actions))
        obs, _, terminated, truncated, infos = env.step(actions)
        flags = "".join("1" if i["is_active"] else "0" for i in infos)
        steps.append(dict(obs=encode(obs, seen), active=flags, action=None))
        if all(terminated) or all(truncated):
            ended = "all_terminated" if all(terminated) else "all_truncated"
            break
    return dict(
        grid_config=dict(fields, observation_type="POMAPF"),
        obstacles=["".join(map(str, row)) for row in obstacles.tolist()],
        starts=[list(s) for s in starts],
        goals=goals,
        observation_types={k: sorted(v) for k, v in seen.items()},
        ended=ended,
        steps=steps,
    )


def environment_info() -> dict[str, Any]:
    """Versions, action order and POGEMA's declared POMAPF observation space (obs_radius 5)."""
    env = pogema_v0(grid_config=GridConfig(num_agents=2, seed=0, observation_type="POMAPF"))
    return dict(
        pogema=pogema.__version__,
        gymnasium=gymnasium.__version__,
        numpy=np.__version__,
        moves=MOVES,
        observation_space=str(env.observation_space),
        observation_space_keys=sorted(env.observation_space.spaces),
    )


def main() -> None:
    episodes = [record_episode(fields) for fields in EPISODES]
    data = dict(info=environment_info(), episodes=episodes)
    OUT_PATH.write_text(json.dumps(data, separators=(",", ":"), default=int) + "\n")
    records = sum(len(e["steps"]) for e in episodes)
    print(f"wrote {OUT_PATH} ({OUT_PATH.stat().st_size} bytes, {len(episodes)} episodes, {records} records)")
    for e in episodes:
        gc = e["grid_config"]
        print(gc["seed"], gc["on_target"], gc["collision_system"], gc["obs_radius"], len(e["steps"]), e["ended"])


if __name__ == "__main__":
    main()

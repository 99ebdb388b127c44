"""Record real POGEMA 1.4.0 ``observation_type="MAPF"`` observations as test data.

What: runs 8 short POGEMA episodes (collision systems ``priority``/``soft``, on_target
``finish``/``nothing``, obs_radius 5 and one with 3) with mostly greedy (BFS) actions plus about 20%
seeded random ones, and writes every observation POGEMA returns -- reset and each step -- with the
infos, rewards, terminated/truncated flags and the joint action taken, to
``pogema_mapf_observations.json`` next to this file. ``POGEMA_OBSERVATIONS.md`` documents the format
and the semantics found in it.

Why: the project's own POGEMA-style MAPF observations can then be checked against POGEMA itself,
without POGEMA installed (it pins gymnasium 0.28.1 and numpy <= 1.26.4, so it cannot share the
project's venv). Nothing from the project is imported here.

Run from the repository root, with a scratch venv that holds POGEMA::

    python3 -m venv /tmp/pogema-venv && /tmp/pogema-venv/bin/pip install pogema==1.4.0
    /tmp/pogema-venv/bin/python tests/data/record_pogema_observations.py
"""

from __future__ import annotations

import json
from collections import deque
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pogema
from pogema import GridConfig, pogema_v0

OUT_PATH = Path(__file__).resolve().with_name("pogema_mapf_observations.json")
MAX_RECORDED_STEPS = 40
RANDOM_ACTION_PROB = 0.2

# One row per episode: GridConfig fields (observation_type="MAPF" is added to each).
EPISODE_FIELDS = (
    "size",
    "density",
    "num_agents",
    "seed",
    "max_episode_steps",
    "obs_radius",
    "collision_system",
    "on_target",
)
EPISODE_ROWS: list[tuple[Any, ...]] = [
    (8, 0.1, 2, 7000, 32, 5, "priority", "finish"),
    (10, 0.2, 4, 7001, 48, 5, "soft", "finish"),
    (12, 0.3, 6, 7002, 40, 5, "priority", "nothing"),
    (16, 0.2, 12, 7003, 64, 5, "soft", "nothing"),
    (9, 0.3, 3, 7004, 32, 3, "priority", "finish"),
    (14, 0.1, 8, 7005, 56, 5, "soft", "finish"),
    (11, 0.25, 5, 7006, 36, 5, "soft", "nothing"),
    (13, 0.15, 10, 7007, 64, 5, "priority", "finish"),
]
EPISODES: list[dict[str, Any]] = [dict(zip(EPISODE_FIELDS, row)) for row in EPISODE_ROWS]

Cell = tuple[int, int]


def to_json(value: Any) -> Any:
    """Convert POGEMA values to JSON; 0/1-valued arrays become int lists (exact for 0.0/1.0)."""
    if isinstance(value, np.ndarray):
        if np.isin(value, (0, 1)).all():
            return value.astype(np.int64).tolist()
        return value.tolist()
    if isinstance(value, (tuple, list)):
        return [to_json(v) for v in value]
    if isinstance(value, dict):
        return {str(k): to_json(v) for k, v in value.items()}
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def describe(value: Any) -> str:
    """A type/dtype/shape string, e.g. ``ndarray float32 (11, 11)`` or ``tuple[int, int]``."""
    if isinstance(value, np.ndarray):
        return f"ndarray {value.dtype} {value.shape}"
    if isinstance(value, (tuple, list)):
        inner = ", ".join(type(v).__name__ for v in value)
        return f"{type(value).__name__}[{inner}]"
    return type(value).__name__


def distances_to(goal: Cell, obstacles: np.ndarray) -> np.ndarray:
    """BFS distance (4-connected) from every cell to goal on the unpadded map; -1 = unreachable."""
    rows, cols = obstacles.shape
    dist = np.full((rows, cols), -1, dtype=np.int64)
    dist[goal] = 0
    queue: deque[Cell] = deque([goal])
    while queue:
        r, c = queue.popleft()
        for dr, dc in GridConfig().MOVES[1:]:
            nr, nc = r + dr, c + dc
            if 0 <= nr < rows and 0 <= nc < cols and not obstacles[nr, nc] and dist[nr, nc] < 0:
                dist[nr, nc] = dist[r, c] + 1
                queue.append((nr, nc))
    return dist


def greedy_action(pos: Cell, dist: np.ndarray) -> int:
    """The first move (in POGEMA's MOVES order) that lowers the BFS distance; 0 (wait) if none."""
    rows, cols = dist.shape
    best_action, best = 0, dist[pos]
    for action, (dr, dc) in enumerate(GridConfig().MOVES):
        nr, nc = pos[0] + dr, pos[1] + dc
        if 0 <= nr < rows and 0 <= nc < cols and 0 <= dist[nr, nc] < best:
            best_action, best = action, dist[nr, nc]
    return best_action


def choose_actions(
    obs: list[dict[str, Any]], dists: list[np.ndarray], radius: int, rng: np.random.Generator
) -> list[int]:
    """Greedy move per agent (from its global_xy), replaced by a random one with RANDOM_ACTION_PROB."""
    actions = []
    for agent_obs, dist in zip(obs, dists):
        row, col = agent_obs["global_xy"]
        action = greedy_action((row - radius, col - radius), dist)
        if rng.random() < RANDOM_ACTION_PROB:
            action = int(rng.integers(len(GridConfig().MOVES)))
        actions.append(action)
    return actions


def check_global_obstacles(obs: list[dict[str, Any]], reference: np.ndarray) -> bool:
    """Assert every agent's global_obstacles equals reference; return whether they are one object."""
    for agent_obs in obs:
        assert np.array_equal(agent_obs["global_obstacles"], reference), "global_obstacles differ"
    return all(agent_obs["global_obstacles"] is obs[0]["global_obstacles"] for agent_obs in obs)


def encode_obs(obs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every key of every agent's observation, except global_obstacles (stored once per episode)."""
    return [{k: to_json(v) for k, v in agent_obs.items() if k != "global_obstacles"} for agent_obs in obs]


def collect_types(obs: list[dict[str, Any]], seen: dict[str, set[str]]) -> None:
    """Add each key's type description, over all agents, to seen."""
    for agent_obs in obs:
        for key, value in agent_obs.items():
            seen.setdefault(key, set()).add(describe(value))


def record_episode(kwargs: dict[str, Any]) -> dict[str, Any]:
    """Run one episode and return its JSON-ready record."""
    config = GridConfig(**kwargs, observation_type="MAPF")
    env = pogema_v0(grid_config=config)
    radius = config.obs_radius
    obs, infos = env.reset()
    grid = env.unwrapped.grid
    obstacles = grid.get_obstacles(ignore_borders=True).astype(np.int64)
    starts = [list(s) for s in grid.get_agents_xy(ignore_borders=True)]
    goals = [tuple(g) for g in grid.get_targets_xy(ignore_borders=True)]
    dists = [distances_to(goal, obstacles) for goal in goals]
    rng = np.random.default_rng(config.seed)

    global_obstacles = obs[0]["global_obstacles"]
    shared_within_step = [check_global_obstacles(obs, global_obstacles)]
    new_object_each_step = True
    seen_types: dict[str, set[str]] = {}
    collect_types(obs, seen_types)
    steps: list[dict[str, Any]] = [
        dict(t=0, obs=encode_obs(obs), infos=to_json(infos), rewards=None, terminated=None, truncated=None, action=None)
    ]
    ended = "max_recorded_steps"
    for t in range(1, MAX_RECORDED_STEPS + 1):
        actions = choose_actions(obs, dists, radius, rng)
        steps[-1]["action"] = list(actions)
        previous_global = obs[0]["global_obstacles"]
        obs, rewards, terminated, truncated, infos = env.step(actions)
        shared_within_step.append(check_global_obstacles(obs, global_obstacles))
        new_object_each_step &= obs[0]["global_obstacles"] is not previous_global
        collect_types(obs, seen_types)
        steps.append(
            dict(
                t=t,
                obs=encode_obs(obs),
                infos=to_json(infos),
                rewards=to_json(rewards),
                terminated=to_json(terminated),
                truncated=to_json(truncated),
                action=None,
            )
        )
        if all(terminated) or all(truncated):
            ended = "all_terminated" if all(terminated) else "all_truncated"
            break

    return dict(
        grid_config=dict(kwargs, observation_type="MAPF"),
        obstacles=obstacles.tolist(),
        starts=starts,
        goals=[list(g) for g in goals],
        global_obstacles=to_json(global_obstacles),
        observation_types={k: sorted(v) for k, v in seen_types.items()},
        global_obstacles_same_object_for_all_agents=all(shared_within_step),
        global_obstacles_new_object_each_step=new_object_each_step,
        policy=dict(rng="numpy.random.default_rng(seed)", random_action_prob=RANDOM_ACTION_PROB),
        ended=ended,
        steps=steps,
    )


def environment_info() -> dict[str, Any]:
    """Versions, action order and POGEMA's declared MAPF observation space."""
    env = pogema_v0(grid_config=GridConfig(num_agents=2, seed=0, observation_type="MAPF"))
    return dict(
        pogema=pogema.__version__,
        gymnasium=gymnasium.__version__,
        numpy=np.__version__,
        moves=GridConfig().MOVES,
        observation_space=str(env.observation_space),
        observation_space_keys=sorted(env.observation_space.spaces),
    )


def main() -> None:
    episodes = [record_episode(kwargs) for kwargs in EPISODES]
    data = dict(info=environment_info(), episodes=episodes)
    OUT_PATH.write_text(json.dumps(data, separators=(",", ":")) + "\n")
    n_steps = sum(len(e["steps"]) for e in episodes)
    print(f"wrote {OUT_PATH} ({OUT_PATH.stat().st_size} bytes, {len(episodes)} episodes, {n_steps} records)")


if __name__ == "__main__":
    main()

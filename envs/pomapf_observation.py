"""POGEMA's "POMAPF" observation: what one agent sees of the world, as `MAPFEnv` and `MAPFParallelEnv` give it.

POGEMA 1.4's keys and contents (checked against recorded POGEMA observations, tests/data/POGEMA_POMAPF.md),
per agent i; the same four keys as the "MAPF" observation's first four, without its global map and cells:

- `obstacles`: (2r+1, 2r+1) float32, the window of POGEMA's padded map centred on the agent (1 = blocked;
  off the map: 1 on the ring of cells right around it, 0 beyond);
- `agents`: (2r+1, 2r+1) float32, 1 where an agent still on the grid stands inside the window (the agent
  itself included while on the grid);
- `xy`: (2,) int64, the agent's cell minus its start cell (row, col);
- `target_xy`: (2,) int64, its current goal minus its start cell (in lifelong MAPF it changes at each arrival).

Nothing else: no step, no team flags, no map. An agent that decides from it needs the static map and its own
start cell, which it is given once (`MAPFEnv.scenario`: `grid.free`, `starts[i]`), so its cell on the map is
start + xy and its goal start + target_xy (policies/decentralized.py).

`MAPFEnv(..., observation_type="POMAPF")` gives the joint form: the four keys stacked over agents ((n, ...)
arrays); `MAPFParallelEnv` gives each agent its own slice (`pomapf_view`), POGEMA's list is `pomapf_list`.
POGEMA gives `xy` and `target_xy` as tuples of ints; here they are int64 arrays (equal values), so the
observation lies in its declared space.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from envs.mapf_observation import mapf_windows, padded_obstacles

POMAPF_KEYS = ("obstacles", "agents", "xy", "target_xy")


def pomapf_agent_space(rows: int, cols: int, radius: int) -> spaces.Dict:
    """The `spaces.Dict` of one agent's POMAPF view on a rows x cols map (`MAPFParallelEnv`)."""
    size, far = 2 * radius + 1, max(rows, cols)
    return spaces.Dict(
        {
            "obstacles": spaces.Box(0.0, 1.0, (size, size), np.float32),
            "agents": spaces.Box(0.0, 1.0, (size, size), np.float32),
            "xy": spaces.Box(-far, far, (2,), np.int64),
            "target_xy": spaces.Box(-far, far, (2,), np.int64),
        }
    )


def pomapf_joint_space(num_agents: int, rows: int, cols: int, radius: int) -> spaces.Dict:
    """The `spaces.Dict` of the joint form (`MAPFEnv(..., observation_type="POMAPF")`): each key stacked over agents."""
    out: dict[str, spaces.Space] = {}
    for key, space in pomapf_agent_space(rows, cols, radius).spaces.items():
        assert isinstance(space, spaces.Box)
        shape = (num_agents, *space.shape)
        out[key] = spaces.Box(space.low.flat[0], space.high.flat[0], shape, space.dtype)
    return spaces.Dict(out)


class POMAPFObserver:
    """Builds the joint POMAPF form for one env: the padded map made once, the windows per step (compiled)."""

    def __init__(self, free: np.ndarray, starts: Any, radius: int):
        self.radius = int(radius)
        self._padded = padded_obstacles(np.asarray(free, dtype=np.bool_), self.radius)
        self._starts = np.array(starts, dtype=np.int64).reshape(-1, 2)

    def joint(self, positions: np.ndarray, active: np.ndarray, goals: np.ndarray) -> dict[str, np.ndarray]:
        """The joint observation of a state: positions (n, 2), active (n,), each agent's current goal (n, 2)."""
        n, size = len(positions), 2 * self.radius + 1
        obstacles = np.empty((n, size, size), dtype=np.float32)
        agents = np.empty((n, size, size), dtype=np.float32)
        mapf_windows(self._padded, positions, active, self.radius, obstacles, agents)
        return {
            "obstacles": obstacles,
            "agents": agents,
            "xy": positions - self._starts,
            "target_xy": np.asarray(goals, dtype=np.int64) - self._starts,
        }


def pomapf_view(joint: Mapping[str, Any], i: int) -> dict[str, Any]:
    """Agent i's POMAPF observation (POGEMA's per-agent dict) from the joint form."""
    return {key: joint[key][i] for key in POMAPF_KEYS}


def pomapf_list(joint: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The joint form as the list POGEMA returns (one dict per agent)."""
    return [pomapf_view(joint, i) for i in range(len(joint["xy"]))]


def reference_pomapf(
    free: np.ndarray, starts: Any, positions: Any, active: Any, goals: Any, radius: int
) -> list[dict[str, Any]]:
    """Plain-Python twin of `POMAPFObserver.joint`, agent by agent and cell by cell, from POGEMA's rules: a cell
    off the map is blocked when it touches the map (the ring) and free beyond; `agents` marks active agents."""
    rows, cols = free.shape
    size = 2 * radius + 1
    standing = {(int(r), int(c)) for (r, c), on in zip(np.asarray(positions).tolist(), active) if on}
    out = []
    for (r, c), (sr, sc), (gr, gc) in zip(np.asarray(positions).tolist(), np.asarray(starts).tolist(), goals):
        obstacles = np.zeros((size, size), dtype=np.float32)
        agents = np.zeros((size, size), dtype=np.float32)
        for dr in range(size):
            for dc in range(size):
                x, y = r + dr - radius, c + dc - radius
                on_map = 0 <= x < rows and 0 <= y < cols
                ring = not on_map and -1 <= x <= rows and -1 <= y <= cols
                obstacles[dr, dc] = 1.0 if ring or (on_map and not free[x, y]) else 0.0
                agents[dr, dc] = 1.0 if (x, y) in standing else 0.0
        xy = np.array([r - sr, c - sc], dtype=np.int64)
        out.append(
            {
                "obstacles": obstacles,
                "agents": agents,
                "xy": xy,
                "target_xy": np.array([gr - sr, gc - sc], dtype=np.int64),
            }
        )
    return out

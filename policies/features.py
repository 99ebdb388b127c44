"""Per-agent network inputs for a whole joint state at once (numpy only, no torch).

`agent_features(world, state, radius)` gives, for the n agents of a state:

- `obs` (n, 3, 2r+1, 2r+1) float32: the env's own local view (`envs.observation.local_observations`):
  channel 0 obstacles or off-grid, channel 1 active agents, channel 2 the goal (clipped to the border).
- `extra` (n, NUM_EXTRA) float32, one row per agent, columns in the order of `EXTRA_NAMES`:

  ===  ===============  =====================================================================
  col  name             value
  ===  ===============  =====================================================================
  0    goal_distance    BFS distance d to the goal as d / (d + 2r + 1), in [0, 1); 1 if unreachable
  1    goal_drow        goal row minus agent row, clipped to [-r, r], divided by max(r, 1)
  2    goal_dcol        goal column minus agent column, clipped and scaled the same way
  3-7  closer_<action>  1 if that action (wait, up, down, left, right) is legal and lowers the BFS
                        distance to the goal (wait never does)
  8    on_goal          1 if the agent stands on its goal
  9    active           1 if the agent is still on the grid (0 after finishing with on_target=finish)
  10-  pibt_<action>    1 for the action one PIBT step proposes for the agent in this joint state
  14                    (`policies.pibt.pibt_proposals`: farthest agents first, fixed tie seed), so the
                        net sees a conflict-free plan of all agents and learns where to depart from it
  ===  ===============  =====================================================================

- `legal` (n, 5) bool: the action's target cell is on the grid and free (wait is always legal).
  Other agents do not make a move illegal; the collision rule settles those.

The layout is versioned by `FEATURES_VERSION`; a checkpoint records it and is refused when it differs.
Change the version whenever a column is added, removed, reordered or rescaled.
"""

from __future__ import annotations

import numpy as np

from envs.grid_tables import UNREACHABLE, goal_distances, legal_actions
from envs.observation import local_observations
from envs.rules import MOVES
from envs.state import EnvState, World
from policies.pibt import pibt_proposals

FEATURES_VERSION = 2  # 2: the pibt_<action> columns
MAX_RADIUS = 32  # the largest observation radius a net may have (here, torch-free, for the training flags)
MAX_LAYER = 4096  # the widest layer a net may ask for (policies.network.NetConfig)
OBS_CHANNELS = 3
EXTRA_NAMES = (
    "goal_distance",
    "goal_drow",
    "goal_dcol",
    "closer_wait",
    "closer_up",
    "closer_down",
    "closer_left",
    "closer_right",
    "on_goal",
    "active",
    "pibt_wait",
    "pibt_up",
    "pibt_down",
    "pibt_left",
    "pibt_right",
)
NUM_EXTRA = len(EXTRA_NAMES)


def agent_features(
    world: World, state: EnvState, radius: int, dist: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(obs (n, 3, 2r+1, 2r+1) float32, extra (n, NUM_EXTRA) float32, legal (n, 5) bool) for every agent.

    `dist` is the (n, rows, cols) BFS table of `envs.grid_tables.goal_distances`; computed (and cached
    there) when not given.
    """
    positions = np.asarray(state.positions, dtype=np.int64)[None]
    return batch_features(world, positions, np.asarray(state.active, dtype=bool)[None], radius, dist)


def batch_features(
    world: World, positions: np.ndarray, active: np.ndarray, radius: int, dist: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`agent_features` of B joint states at once: positions (B, n, 2), active (B, n) -> rows (B * n, ...),
    state b's agents in rows b * n .. b * n + n - 1 (the search's leaf batches)."""
    radius = int(radius)
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    free, goals = world.free, world.goals
    positions = np.ascontiguousarray(positions, dtype=np.int64)
    active = np.ascontiguousarray(active, dtype=bool)
    states, n = positions.shape[0], positions.shape[1]
    if dist is None:
        dist = goal_distances(free, goals)
    size = 2 * radius + 1
    obs = np.empty((states, n, OBS_CHANNELS, size, size), dtype=np.float32)
    for b in range(states):
        local_observations(free, goals, positions[b], active[b], radius, obs[b])

    rows, cols = free.shape
    flat = positions.reshape(-1, 2)
    agents = np.tile(np.arange(n), states)
    legal = legal_actions(free, flat)
    targets = flat[:, None, :] + MOVES[None, :, :]  # (B * n, 5, 2)
    r = np.clip(targets[..., 0], 0, rows - 1)
    c = np.clip(targets[..., 1], 0, cols - 1)
    here = dist[agents, flat[:, 0], flat[:, 1]]  # (B * n,)
    after = dist[agents[:, None], r, c]  # (B * n, 5)
    closer = legal & (after < here[:, None])

    goal = goals[agents]
    extra = np.empty((states * n, NUM_EXTRA), dtype=np.float32)
    reachable = here < UNREACHABLE
    d = here.astype(np.float64)
    extra[:, 0] = np.where(reachable, d / (d + size), 1.0)
    extra[:, 1:3] = np.clip(goal - flat, -radius, radius) / max(radius, 1)
    extra[:, 3:8] = closer
    extra[:, 8] = np.all(flat == goal, axis=1)
    extra[:, 9] = active.reshape(-1)
    extra[:, 10:15] = 0.0
    proposal = pibt_proposals(free, dist, positions, active).reshape(-1)
    extra[np.arange(states * n), 10 + proposal] = 1.0
    return obs.reshape(states * n, OBS_CHANNELS, size, size), extra, legal

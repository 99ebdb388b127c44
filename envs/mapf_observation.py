"""POGEMA's "MAPF" observation, as `MAPFEnv` and `MAPFParallelEnv` give it, and reading it back (or
POGEMA's own) into the scene a planner needs.

POGEMA 1.4's keys and contents (checked against recorded POGEMA observations, tests/data/
POGEMA_OBSERVATIONS.md), per agent i, in POGEMA's padded frame: the map surrounded by `obs_radius`
rows and columns, the first of them a ring of obstacles and the rest free, so every window lies inside:

- `obstacles`, `agents`: (2r+1, 2r+1) float32, the window of the padded map around the agent (1 =
  blocked), and of the agents still on the grid (1 where one stands, the agent itself included);
- `xy`, `target_xy`: (2,) int64, the agent's cell and its goal relative to its start;
- `global_obstacles`: (rows+2r, cols+2r) float64, the padded map, one array shared by all;
- `global_xy`, `global_target_xy`: (2,) int64, the agent's cell and its goal as (row, col) in the
  padded frame (subtract r for the map's own coordinates).

Added for planners, since POGEMA's observation has neither: `active` ((n,) bool, which agents are
still on the grid, the whole team's) and `step` ((1,) int64, joint steps played so far).

`MAPFEnv` gives the *joint* form: one dict whose per-agent keys are stacked over agents ((n, ...)
arrays), with `global_obstacles` once, so a step costs one set of arrays, not n copies (the arrays that
never change in an env are made once and copied each step: Gymnasium's checker wants fresh objects).
`MAPFParallelEnv` gives each agent its own slice (`agent_view`), as POGEMA's list does.
`SceneReader.read` takes either form, or POGEMA's list as it comes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from numba import njit

from envs.errors import EnvsError
from envs.observation import occupancy
from envs.state import first_off_map

OBSERVATION_TYPES = ("default", "MAPF")
POGEMA_KEYS = ("obstacles", "agents", "xy", "target_xy", "global_obstacles", "global_xy", "global_target_xy")
EXTRA_KEYS = ("active", "step")
PER_AGENT_KEYS = (
    "obstacles",
    "agents",
    "xy",
    "target_xy",
    "global_xy",
    "global_target_xy",
)  # stacked in the joint form


class ObservationError(EnvsError, ValueError):
    """An observation an agent cannot read: wrong type or shape, another map, radius or team size."""


def check_observation_type(name: object) -> str:
    """`name` if it is one of `OBSERVATION_TYPES`, else an `ObservationError` listing them."""
    if name not in OBSERVATION_TYPES:
        raise ObservationError(f"unknown observation_type {name!r}; expected one of {list(OBSERVATION_TYPES)}")
    return str(name)


def padded_obstacles(free: np.ndarray, radius: int) -> np.ndarray:
    """POGEMA's `global_obstacles`: (rows+2r, cols+2r) float64, the map (1 = blocked) inside a ring of
    obstacles, the rest of the border free (POGEMA's `empty_outside`)."""
    rows, cols = free.shape
    out = np.zeros((rows + 2 * radius, cols + 2 * radius), dtype=np.float64)
    if radius > 0:
        out[radius - 1 : radius + rows + 1, radius - 1 : radius + cols + 1] = 1.0
    out[radius : radius + rows, radius : radius + cols] = ~free
    return out


@njit(cache=True)
def mapf_windows(padded, positions, active, radius, obstacles, agents):
    """Fill `obstacles` and `agents` (n, 2r+1, 2r+1) float32: each agent's window of the padded map and
    of the active agents' cells (positions in the map's own coordinates); linear in the agents."""
    size = 2 * radius + 1
    occupied = occupancy(positions, active, padded.shape[0] - 2 * radius, padded.shape[1] - 2 * radius, radius)
    for i in range(positions.shape[0]):
        r0, c0 = positions[i, 0], positions[i, 1]  # the window's corner in the padded frame
        for dr in range(size):
            for dc in range(size):
                obstacles[i, dr, dc] = padded[r0 + dr, c0 + dc]
                agents[i, dr, dc] = 1.0 if occupied[r0 + dr, c0 + dc] else 0.0


def reference_mapf_windows(
    padded: np.ndarray, positions: np.ndarray, active: np.ndarray, radius: int
) -> tuple[np.ndarray, np.ndarray]:
    """Plain-numpy twin of `mapf_windows`: slices of the padded map and of a padded occupancy grid."""
    size = 2 * radius + 1
    occupied = np.zeros(padded.shape, dtype=np.float32)
    for (r, c), on in zip(positions.tolist(), active.tolist()):
        if on:
            occupied[r + radius, c + radius] = 1.0
    obstacles = np.stack([padded[r : r + size, c : c + size] for r, c in positions.tolist()]).astype(np.float32)
    agents = np.stack([occupied[r : r + size, c : c + size] for r, c in positions.tolist()])
    return obstacles, agents


def _dict_space(shapes: Mapping[str, spaces.Space]) -> spaces.Dict:
    return spaces.Dict(dict(shapes))


def joint_space(num_agents: int, rows: int, cols: int, radius: int, max_episode_steps: int) -> spaces.Dict:
    """The `spaces.Dict` of the joint form (`MAPFEnv(..., observation_type="MAPF")`)."""
    n, size, far = num_agents, 2 * radius + 1, max(rows, cols) + 2 * radius
    return _dict_space(
        {
            "obstacles": spaces.Box(0.0, 1.0, (n, size, size), np.float32),
            "agents": spaces.Box(0.0, 1.0, (n, size, size), np.float32),
            "xy": spaces.Box(-far, far, (n, 2), np.int64),
            "target_xy": spaces.Box(-far, far, (n, 2), np.int64),
            "global_obstacles": spaces.Box(0.0, 1.0, (rows + 2 * radius, cols + 2 * radius), np.float64),
            "global_xy": spaces.Box(0, far, (n, 2), np.int64),
            "global_target_xy": spaces.Box(0, far, (n, 2), np.int64),
            "active": spaces.Box(0, 1, (n,), np.bool_),
            "step": spaces.Box(0, max_episode_steps, (1,), np.int64),
        }
    )


def agent_space(num_agents: int, rows: int, cols: int, radius: int, max_episode_steps: int) -> spaces.Dict:
    """The `spaces.Dict` of one agent's view (`MAPFParallelEnv(..., observation_type="MAPF")`)."""
    joint = joint_space(num_agents, rows, cols, radius, max_episode_steps)
    out: dict[str, spaces.Space] = {}
    for key, space in joint.spaces.items():
        assert isinstance(space, spaces.Box)
        if key in PER_AGENT_KEYS:
            space = spaces.Box(space.low[0], space.high[0], space.shape[1:], space.dtype)
        out[key] = space
    return _dict_space(out)


class MAPFObserver:
    """Builds the joint form for one env: its static arrays made once, the moving ones per step."""

    def __init__(self, free: np.ndarray, goals: np.ndarray, starts: np.ndarray, radius: int):
        self.radius = int(radius)
        self._free, self._goals = free, np.asarray(goals, dtype=np.int64)
        self._starts = np.array(starts, dtype=np.int64)
        self._global_obstacles = padded_obstacles(free, self.radius)
        self._target_xy = np.asarray(goals, dtype=np.int64) - self._starts
        self._global_target_xy = np.asarray(goals, dtype=np.int64) + self.radius

    def joint(self, positions: np.ndarray, active: np.ndarray, step: int) -> MAPFObservation:
        """The joint observation of a state."""
        n, size = len(positions), 2 * self.radius + 1
        obstacles = np.empty((n, size, size), dtype=np.float32)
        agents = np.empty((n, size, size), dtype=np.float32)
        mapf_windows(self._global_obstacles, positions, active, self.radius, obstacles, agents)
        observation = {
            "obstacles": obstacles,
            "agents": agents,
            "xy": positions - self._starts,
            "target_xy": self._target_xy.copy(),
            "global_obstacles": self._global_obstacles.copy(),
            "global_xy": positions + self.radius,
            "global_target_xy": self._global_target_xy.copy(),
            "active": active.copy(),
            "step": np.array([step], dtype=np.int64),
        }
        scene = Scene(self._free, self._goals, positions.copy(), active.copy(), int(step))
        return issue(observation, scene, self.radius)


def agent_view(joint: Mapping[str, Any], i: int) -> dict[str, Any]:
    """Agent i's observation (POGEMA's per-agent dict plus the team's `active` and `step`) from the joint form."""
    return {key: (value[i] if key in PER_AGENT_KEYS else value) for key, value in joint.items()}


def pogema_list(joint: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The joint form as the list POGEMA returns (one dict per agent)."""
    return [agent_view(joint, i) for i in range(len(joint["global_xy"]))]


# --- reading an observation back -------------------------------------------------------------------


class Scene(NamedTuple):
    """What an observation says about the world: map, goals, positions, who is active, and the step.

    `step` is None when the observation does not carry it (POGEMA's own list). (A NamedTuple: made
    at every decision, so it must be cheap.)
    """

    free: np.ndarray  # (rows, cols) bool
    goals: np.ndarray  # (n, 2) int64
    positions: np.ndarray  # (n, 2) int64, the map's own coordinates
    active: np.ndarray  # (n,) bool
    step: int | None


class MAPFObservation(dict):
    """A joint observation as `MAPFEnv` issues it: a plain dict to everyone else, which also carries the
    scene the env knows it shows. Its global arrays and flags are read-only (they describe the env, as
    POGEMA's tuples do), so while the dict holds the arrays it was issued with, that scene is what it
    shows, and an agent takes it without decoding: reading an observation costs what reading the env does.
    """

    __slots__ = ("_issued", "_taken")
    _issued: tuple[Any, ...]  # (radius, scene, then the READ_ONLY_KEYS arrays as issued)
    _taken: bool  # the scene's arrays were handed out once

    def checked_scene(self, radius: int) -> Scene | None:
        """The issued scene if the dict still holds the issued arrays (its position and flag arrays are
        handed over at the first call, copies at later ones), else None."""
        issued = getattr(self, "_issued", None)
        if issued is None or issued[0] != radius:
            return None
        get = self.get
        _, scene, obstacles, targets, xy, active, step = issued
        if not (
            get("global_xy") is xy
            and get("active") is active
            and get("step") is step
            and get("global_obstacles") is obstacles
            and get("global_target_xy") is targets
        ):
            return None
        if not self._taken:
            self._taken = True
            return scene
        return Scene(scene.free, scene.goals, scene.positions.copy(), scene.active.copy(), scene.step)


READ_ONLY_KEYS = ("global_obstacles", "global_target_xy", "global_xy", "active", "step")


def issue(observation: dict[str, Any], scene: Scene, radius: int) -> MAPFObservation:
    """`observation` as a `MAPFObservation` that carries `scene`; its `READ_ONLY_KEYS` arrays made read-only."""
    out = MAPFObservation(observation)
    for key in READ_ONLY_KEYS:
        out[key].flags.writeable = False
    out._issued = (int(radius), scene, *(out[key] for key in READ_ONLY_KEYS))
    out._taken = False
    return out


@njit(cache=True)
def _unpad_positions(free, global_xy, active_in, radius, positions, active):
    """positions = global_xy - radius and active = active_in, in place; the first agent off the map or on a
    blocked cell, or -1."""
    rows, cols = free.shape
    bad = -1
    for i in range(global_xy.shape[0]):
        r = global_xy[i, 0] - radius
        c = global_xy[i, 1] - radius
        positions[i, 0] = r
        positions[i, 1] = c
        active[i] = active_in[i]
        if bad < 0 and (r < 0 or r >= rows or c < 0 or c >= cols or not free[r, c]):
            bad = i
    return bad


@dataclass(frozen=True, eq=False)
class _Static:
    """The static arrays last decoded (their bytes, to recognise them cheaply) and what they decoded to."""

    obstacles: bytes
    obstacles_shape: tuple[int, ...]
    obstacles_dtype: np.dtype
    targets: bytes
    free: np.ndarray
    goals: np.ndarray


class SceneReader:
    """Reads observations of one obs radius into `Scene`s, remembering the map and goals it decoded last.

    While the map and the goals stay those of the last observation, the same `free` and `goals` arrays
    come back, so a step costs two byte comparisons and one compiled call. `agents_leave` (on_target
    "finish") tells who is active in POGEMA's list, which does not say: the agents not on their goal.
    """

    def __init__(self, radius: int, agents_leave: bool):
        self.radius = int(radius)
        self.agents_leave = bool(agents_leave)
        self._static: _Static | None = None

    def read(self, observation: Any) -> Scene:
        """The scene of a joint observation, or of POGEMA's per-agent list."""
        if type(observation) is MAPFObservation:
            scene = observation.checked_scene(self.radius)
            if scene is not None:
                return scene
        if isinstance(observation, Mapping):
            return self._read_joint(observation)
        if isinstance(observation, Sequence) and not isinstance(observation, (str, bytes)):
            return self._read_list(observation)
        raise ObservationError(_not_an_observation(observation))

    def _read_joint(self, obs: Mapping[str, Any]) -> Scene:
        try:
            obstacles, targets, xy = obs["global_obstacles"], obs["global_target_xy"], obs["global_xy"]
        except KeyError:
            missing = [key for key in ("global_obstacles", "global_xy", "global_target_xy") if key not in obs]
            raise ObservationError(
                f"the observation lacks {', '.join(missing)}: agents read observation_type='MAPF' "
                f"(got keys {sorted(map(str, obs))[:9]})"
            ) from None
        windows = obs.get("obstacles")
        size = 2 * self.radius + 1
        shape = () if windows is None else np.shape(windows)
        if windows is not None and shape[1:] != (size, size):
            raise ObservationError(
                f"local views of shape {shape} are not of obs_radius={self.radius} "
                f"(expected (n, {size}, {size})): an env of another obs radius?"
            )
        return self._scene(obstacles, targets, xy, obs.get("active"), _step(obs.get("step")))

    def _read_list(self, views: Sequence[Any]) -> Scene:
        if not views or not all(isinstance(v, Mapping) for v in views):
            raise ObservationError(_not_an_observation(views))
        missing = [k for k in ("global_obstacles", "global_xy", "global_target_xy") if k not in views[0]]
        if missing:
            raise ObservationError(
                f"agent 0's observation lacks {', '.join(missing)}: agents read POGEMA's observation_type='MAPF'"
            )
        targets = np.array([v["global_target_xy"] for v in views])
        xy = np.array([v["global_xy"] for v in views])
        active = views[0].get("active")
        if active is None:  # POGEMA's list does not say; with "finish" an agent leaves on reaching its goal
            active = ~np.all(xy == targets, axis=1) if self.agents_leave else np.ones(len(views), dtype=np.bool_)
        return self._scene(views[0]["global_obstacles"], targets, xy, active, _step(views[0].get("step")))

    def _scene(self, obstacles: Any, targets: Any, xy: Any, active: Any, step: int | None) -> Scene:
        known = self._static
        if not (
            known is not None
            and type(obstacles) is np.ndarray
            and type(targets) is np.ndarray
            and obstacles.shape == known.obstacles_shape
            and targets.dtype == np.int64
            and obstacles.tobytes() == known.obstacles
            and targets.tobytes() == known.targets
        ):
            known = self._decode_static(obstacles, targets)
        n = len(known.goals)
        if not (type(xy) is np.ndarray and xy.dtype == np.int64 and xy.shape == (n, 2)):
            xy = _int_array(xy, "global_xy", (n, 2))
        if not (type(active) is np.ndarray and active.dtype == np.bool_ and active.shape == (n,)):
            active = np.ones(n, dtype=np.bool_) if active is None else _bool_array(active, "active", n)
        positions, flags = np.empty((n, 2), dtype=np.int64), np.empty(n, dtype=np.bool_)
        bad = _unpad_positions(known.free, xy, active, self.radius, positions, flags)
        if bad >= 0:
            raise ObservationError(f"agent {bad} is at {tuple(xy[bad].tolist())} (padded), not a free cell of this map")
        return Scene(known.free, known.goals, positions, flags, step)

    def _decode_static(self, obstacles: Any, targets: Any) -> _Static:
        """(free, goals) from the padded map and the padded goals, remembered for the next steps."""
        grid = np.asarray(obstacles)
        free = self._unpad_map(grid)
        padded_goals = np.asarray(targets)
        if padded_goals.ndim != 2 or padded_goals.shape[1:] != (2,) or padded_goals.dtype.kind not in "iu":
            raise ObservationError(
                f"global_target_xy must be (n, 2) integer cells, got {padded_goals.dtype} {padded_goals.shape}"
            )
        padded_goals = padded_goals.astype(np.int64)
        goals = padded_goals - self.radius
        i = first_off_map(free, goals)
        if i >= 0:
            raise ObservationError(
                f"agent {i}'s goal {tuple(padded_goals[i].tolist())} (padded) is not a free cell of this map"
            )
        known = _Static(grid.tobytes(), grid.shape, grid.dtype, padded_goals.tobytes(), free, goals)
        self._static = known
        return known

    def _unpad_map(self, grid: np.ndarray) -> np.ndarray:
        r = self.radius
        if grid.ndim != 2 or grid.dtype.kind not in "biuf":
            raise ObservationError(f"global_obstacles must be a 2-D numeric map, got {grid.dtype} {grid.shape}")
        rows, cols = grid.shape[0] - 2 * r, grid.shape[1] - 2 * r
        if rows < 1 or cols < 1:
            raise ObservationError(f"global_obstacles {grid.shape} is too small for a border of obs_radius={r}")
        if not np.isin(grid, (0, 1)).all():
            raise ObservationError("global_obstacles must hold 0 (free) and 1 (blocked) only")
        if r > 0:
            ring = grid[r - 1 : r + rows + 1, r - 1 : r + cols + 1].astype(bool)
            ring[1:-1, 1:-1] = True
            if not ring.all():
                raise ObservationError(
                    f"global_obstacles has no ring of obstacles {r} cells in, as obs_radius={r} pads the map: "
                    f"an observation of another obs radius?"
                )
        free = np.ascontiguousarray(grid[r : r + rows, r : r + cols] == 0)
        return free


def _int_array(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype == np.int64 and value.shape == shape:
        return value
    array = np.asarray(value)
    if array.shape != shape:
        raise ObservationError(f"{name} must have shape {shape} for this team, got {array.shape}")
    if array.dtype.kind not in "iu" and not (array.dtype.kind == "f" and np.all(array == np.round(array))):
        raise ObservationError(f"{name} must hold integer cells, got dtype {array.dtype}")
    return array.astype(np.int64)


def _bool_array(value: Any, name: str, n: int) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype == np.bool_ and value.shape == (n,):
        return value
    array = np.asarray(value)
    if array.shape != (n,) or array.dtype.kind not in "biuf" or not np.isin(array, (0, 1)).all():
        raise ObservationError(f"{name} must be ({n},) flags (0/1) for this team, got {array.dtype} {array.shape}")
    return array.astype(np.bool_)


def _step(value: Any) -> int | None:
    if type(value) is np.ndarray and value.shape == (1,) and value.dtype == np.int64 and value[0] >= 0:
        return int(value[0])
    if value is None:
        return None
    array = np.asarray(value)
    if array.size != 1 or array.dtype.kind not in "iu" or int(array.reshape(-1)[0]) < 0:
        raise ObservationError(f"step must be one non-negative integer, got {value!r}")
    return int(array.reshape(-1)[0])


def _not_an_observation(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return (
            f"got an array of shape {value.shape}: the 'default' local view has no global map or positions; "
            f"make the env with observation_type='MAPF' (or pass the env itself)"
        )
    return (
        f"expected a MAPF observation (a dict, or POGEMA's list of per-agent dicts) or an env, "
        f"got {type(value).__name__}"
    )

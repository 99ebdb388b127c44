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
from envs.state import first_off_map, first_shared_cell

OBSERVATION_TYPES = ("default", "MAPF", "POMAPF")
POGEMA_KEYS = ("obstacles", "agents", "xy", "target_xy", "global_obstacles", "global_xy", "global_target_xy")
EXTRA_KEYS = ("active", "step")
PER_AGENT_KEYS = (
    "obstacles",
    "agents",
    "xy",
    "target_xy",
    "global_xy",
    "global_target_xy",
    "future_goals",
)  # stacked in the joint form ("future_goals" only in lifelong envs that give them: MAPFEnv(future_goals=k))


class ObservationError(EnvsError, ValueError):
    """An observation an agent cannot read: wrong type or shape, another map, radius or team size.

    Its message is always one line: any line break (a numpy repr, an embedded value) is folded into a space.
    """

    def __init__(self, message: object = "") -> None:
        super().__init__(" ".join(str(message).split()))


REQUIRED_KEYS = ("global_obstacles", "global_xy", "global_target_xy")  # what every agent reads
FAR = 2**40  # no map is this large: a coordinate beyond it is refused before any int64 arithmetic on it


def describe(value: Any) -> str:
    """A short one-line description of `value` for an error message (never a multi-line numpy repr)."""
    if isinstance(value, np.ndarray):
        article = "an" if str(value.dtype)[0] in "aeiou" else "a"
        return f"{article} {value.dtype} array of shape {value.shape}"
    if isinstance(value, (list, tuple)):
        return f"a {type(value).__name__} of {len(value)}"
    try:
        text = " ".join(repr(value).split())
    except Exception:  # noqa: BLE001 - a hostile __repr__ must not replace the error being reported
        text = type(value).__name__
    return text if len(text) <= 40 else text[:37] + "..."


def as_array(value: Any, name: str) -> np.ndarray:
    """`np.asarray(value)`, or an `ObservationError` where numpy cannot make one array of it (ragged nesting)."""
    if type(value) is np.ndarray:
        return value
    try:
        return np.asarray(value)
    except (ValueError, TypeError, OverflowError):
        raise ObservationError(f"{name} must be an array of numbers, got {describe(value)} (ragged?)") from None


def integer_cells(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """`value` as int64 cells of `shape` (-1: any length), or an `ObservationError`. Integers, or floats with
    integral values (POGEMA's tuples, a float copy), are cells; fractions, NaN, bools and text are not. The
    one check every observation form goes through (`SceneReader`, `stack_cells`, `act_parallel`)."""
    if type(value) is np.ndarray and value.dtype == np.int64 and value.shape == shape:
        array = value
    else:
        array = as_array(value, name)
        if len(array.shape) != len(shape) or any(want not in (-1, got) for want, got in zip(shape, array.shape)):
            expected = str(shape).replace("-1", "n")
            raise ObservationError(f"{name} must have shape {expected} for this team, got {array.shape}")
        kind = array.dtype.kind
        if kind not in "iuf" or (kind == "f" and not (np.isfinite(array).all() and (array == np.round(array)).all())):
            raise ObservationError(f"{name} must hold integer cells, got {describe(array)} with non-integers")
    if array.size and (array.min() < -FAR or array.max() > FAR):
        raise ObservationError(f"{name} holds a cell far off any map ({describe(array)})")
    return array.astype(np.int64, copy=False)


def stack_cells(values: Sequence[Any], key: str, labels: Sequence[str]) -> np.ndarray:
    """(m, 2) int64: each agent's `key` (one (row, col) cell per agent, `labels[i]` naming agent i in errors)."""
    try:
        stacked = np.array(values)
    except (ValueError, TypeError, OverflowError):
        stacked = None
    if stacked is not None and stacked.shape == (len(values), 2) and stacked.dtype.kind in "iu":
        return integer_cells(stacked, key, (len(values), 2))  # the common case: one call for the team
    cells = [integer_cells(value, f"{label}'s {key}", (2,)) for value, label in zip(values, labels)]
    return np.stack(cells) if cells else np.zeros((0, 2), dtype=np.int64)


def missing_keys(view: Mapping[str, Any], keys: Sequence[str]) -> list[str]:
    """The `keys` that `view` lacks."""
    return [key for key in keys if key not in view]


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


def joint_space(
    num_agents: int, rows: int, cols: int, radius: int, max_episode_steps: int, future_goals: int = 0
) -> spaces.Dict:
    """The `spaces.Dict` of the joint form (`MAPFEnv(..., observation_type="MAPF")`); with `future_goals` k > 0
    (lifelong MAPF) also "future_goals", (n, k, 2) int64: each agent's next k goals after its current one."""
    n, size, far = num_agents, 2 * radius + 1, max(rows, cols) + 2 * radius
    extra = {"future_goals": spaces.Box(0, max(rows, cols), (n, future_goals, 2), np.int64)} if future_goals else {}
    return _dict_space(
        {
            **extra,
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


def agent_space(
    num_agents: int, rows: int, cols: int, radius: int, max_episode_steps: int, future_goals: int = 0
) -> spaces.Dict:
    """The `spaces.Dict` of one agent's view (`MAPFParallelEnv(..., observation_type="MAPF")`)."""
    joint = joint_space(num_agents, rows, cols, radius, max_episode_steps, future_goals)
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

    def joint(
        self, positions: np.ndarray, active: np.ndarray, step: int, goals: np.ndarray | None = None
    ) -> MAPFObservation:
        """The joint observation of a state; `goals`: the current goals where they change (lifelong MAPF)."""
        n, size = len(positions), 2 * self.radius + 1
        if goals is None:
            goals, target_xy, global_target_xy = self._goals, self._target_xy, self._global_target_xy
        else:
            goals = goals.copy()
            target_xy, global_target_xy = goals - self._starts, goals + self.radius
        obstacles = np.empty((n, size, size), dtype=np.float32)
        agents = np.empty((n, size, size), dtype=np.float32)
        mapf_windows(self._global_obstacles, positions, active, self.radius, obstacles, agents)
        observation = {
            "obstacles": obstacles,
            "agents": agents,
            "xy": positions - self._starts,
            "target_xy": target_xy.copy(),
            "global_obstacles": self._global_obstacles.copy(),
            "global_xy": positions + self.radius,
            "global_target_xy": global_target_xy.copy(),
            "active": active.copy(),
            "step": np.array([step], dtype=np.int64),
        }
        scene = Scene(self._free, goals, positions.copy(), active.copy(), int(step))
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


def check_shared_cells(positions: np.ndarray, active: np.ndarray, shape: tuple[int, int], error: type) -> None:
    """An `error` naming two active agents on one cell (no env state has them: `MAPFEnv.set_state` refuses it)."""
    j, i = first_shared_cell(positions, active, shape[0], shape[1])
    if i >= 0:
        raise error(
            f"agents {j} and {i} are both active on cell {tuple(positions[i].tolist())}: "
            f"no env puts two agents on one cell"
        )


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
        missing = missing_keys(obs, REQUIRED_KEYS)
        if missing:
            raise ObservationError(
                f"the observation lacks {', '.join(missing)}: agents read observation_type='MAPF' "
                f"(got keys {sorted(map(str, obs))[:9]})"
            )
        obstacles, targets, xy = obs["global_obstacles"], obs["global_target_xy"], obs["global_xy"]
        windows = obs.get("obstacles")
        size = 2 * self.radius + 1
        shape = () if windows is None else as_array(windows, "obstacles").shape
        if windows is not None and (len(shape) != 3 or shape[1:] != (size, size)):
            raise ObservationError(
                f"local views of shape {shape} are not of obs_radius={self.radius} "
                f"(expected (n, {size}, {size})): an env of another obs radius?"
            )
        return self._scene(obstacles, targets, xy, obs.get("active"), _step(obs.get("step")))

    def _read_list(self, views: Sequence[Any]) -> Scene:
        if not views or not all(isinstance(v, Mapping) for v in views):
            raise ObservationError(_not_an_observation(views))
        for i, view in enumerate(views):
            missing = missing_keys(view, REQUIRED_KEYS)
            if missing:
                raise ObservationError(
                    f"agent {i}'s observation lacks {', '.join(missing)}: agents read POGEMA's observation_type='MAPF'"
                )
        labels = [f"agent {i}" for i in range(len(views))]
        targets = stack_cells([v["global_target_xy"] for v in views], "global_target_xy", labels)
        xy = stack_cells([v["global_xy"] for v in views], "global_xy", labels)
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
            and obstacles.dtype == known.obstacles_dtype
            and targets.dtype == np.int64
            and obstacles.tobytes() == known.obstacles
            and targets.tobytes() == known.targets
        ):
            known = self._decode_static(obstacles, targets)
        n = len(known.goals)
        xy = integer_cells(xy, "global_xy", (n, 2))
        if not (type(active) is np.ndarray and active.dtype == np.bool_ and active.shape == (n,)):
            active = np.ones(n, dtype=np.bool_) if active is None else _bool_array(active, "active", n)
        positions, flags = np.empty((n, 2), dtype=np.int64), np.empty(n, dtype=np.bool_)
        bad = _unpad_positions(known.free, xy, active, self.radius, positions, flags)
        if bad >= 0:
            raise ObservationError(f"agent {bad} is at {tuple(xy[bad].tolist())} (padded), not a free cell of this map")
        check_shared_cells(positions, flags, known.free.shape, ObservationError)
        return Scene(known.free, known.goals, positions, flags, step)

    def _decode_static(self, obstacles: Any, targets: Any) -> _Static:
        """(free, goals) from the padded map and the padded goals, remembered for the next steps."""
        grid = as_array(obstacles, "global_obstacles")
        free = self._unpad_map(grid)
        padded_goals = integer_cells(targets, "global_target_xy", (-1, 2))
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


def _bool_array(value: Any, name: str, n: int | None) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype == np.bool_ and value.shape == (n,):
        return value
    array = as_array(value, name)
    shape = "(n,)" if n is None else f"({n},)"
    if (
        array.ndim != 1
        or (n is not None and array.shape != (n,))
        or array.dtype.kind not in "biuf"
        or not np.isin(array, (0, 1)).all()
    ):
        raise ObservationError(f"{name} must be {shape} flags (0/1) for this team, got {describe(array)}")
    return array.astype(np.bool_)


def team_flags(value: Any, name: str = "active") -> np.ndarray:
    """(n,) bool: the team's `active` flags of one agent's view (any length n), or an `ObservationError`."""
    return _bool_array(value, name, None)


def _step(value: Any) -> int | None:
    if type(value) is np.ndarray and value.shape == (1,) and value.dtype == np.int64 and value[0] >= 0:
        return int(value[0])
    if value is None:
        return None
    array = as_array(value, "step")
    if array.size != 1 or array.dtype.kind not in "iu" or int(array.reshape(-1)[0]) < 0:
        raise ObservationError(f"step must be one non-negative integer, got {describe(value)}")
    return int(array.reshape(-1)[0])


def read_step(value: Any) -> int | None:
    """The `step` of an observation (None if absent), or an `ObservationError`."""
    return _step(value)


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

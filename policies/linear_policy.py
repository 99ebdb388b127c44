"""A learned rollout policy cheap enough for the compiled search: a linear score on a few local features per action.

A torch network costs a forward pass per simulated step, far too slow to roll out with (docs/guidance.md). This
policy is a conditional logit: each legal action `a` of an agent gets the score `w . phi(a)` from the features
below, and the action is drawn from the softmax of the scores (greedy: the highest, the first on ties). The
weights `w` are learned (`train.rollout_imitate`, by imitating an expert's moves), passed to the compiled
search as one float64 array, and saved as a small JSON checkpoint (`save_linear` / `load_linear`).

Features of action `a` of agent i (its target cell t; `here` its cell; other agents as they stand now):

===  =================  ==============================================================================
col  name               value
===  =================  ==============================================================================
0    progress           BFS distance to the goal at `here` minus at t (1 closer, 0 level, -1 farther)
1    wait               1 for the wait action
2    occupied           a move into a cell another active agent stands on
3    occupant_on_goal   ... and that agent stands on its own goal
4    stay_on_goal       waiting on the agent's own goal
5    leave_goal         a move off the agent's own goal
6    crowd              other active agents on t's four neighbours, / 4
7    reaches_goal       a move onto the agent's goal
8    blocked_progress   a move that gets closer into an occupied cell
===  =================  ==============================================================================

Illegal actions (off the grid, into an obstacle) are never chosen; inactive agents wait. One
`envs.random.random_unit` draw per agent with two or more legal actions (none when greedy).
`reference_features` and `reference_probabilities` are the plain-numpy twins the tests hold the kernels to.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from envs.grid_tables import goal_distances
from envs.random import new_rng, random_unit
from envs.rules import MOVES, NUM_ACTIONS
from envs.settings import EnvSettings
from policies.base import Continuity, EpisodeTracker, PolicyError, check_seed
from policies.interface import AgentInput, AgentInterface

FEATURE_NAMES = (
    "progress",
    "wait",
    "occupied",
    "occupant_on_goal",
    "stay_on_goal",
    "leave_goal",
    "crowd",
    "reaches_goal",
    "blocked_progress",
)
NUM_FEATURES = len(FEATURE_NAMES)
LINEAR_VERSION = 1  # the feature layout; a checkpoint made for another is refused
KIND = "linear-rollout"
MAX_FILE_BYTES = 4 * 2**20  # the largest model.json `load_linear` reads (the shipped ones are under 30 KB)
NOBODY = -1


@njit(cache=True, inline="always")
def _features(free, dist, occupancy, positions, goals, i, a):
    """(legal, the NUM_FEATURES features...) of agent i's action `a`, as one tuple (no array written)."""
    rows, cols = free.shape
    r0, c0 = positions[i, 0], positions[i, 1]
    r, c = r0 + MOVES[a, 0], c0 + MOVES[a, 1]
    if not (0 <= r < rows and 0 <= c < cols and free[r, c]):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    on_goal = r0 == goals[i, 0] and c0 == goals[i, 1]
    moving = a != 0
    other = occupancy[r * cols + c] if moving else NOBODY
    occupied = other != NOBODY and other != i
    progress = float(dist[i, r0, c0] - dist[i, r, c])
    crowd = 0
    for m in range(1, 5):
        nr, nc = r + MOVES[m, 0], c + MOVES[m, 1]
        if 0 <= nr < rows and 0 <= nc < cols:
            j = occupancy[nr * cols + nc]
            if j != NOBODY and j != i:
                crowd += 1
    other_on_goal = occupied and positions[other, 0] == goals[other, 0] and positions[other, 1] == goals[other, 1]
    return (
        True,
        progress,
        0.0 if moving else 1.0,
        1.0 if occupied else 0.0,
        1.0 if other_on_goal else 0.0,
        1.0 if on_goal and not moving else 0.0,
        1.0 if on_goal and moving else 0.0,
        crowd / 4.0,
        1.0 if moving and r == goals[i, 0] and c == goals[i, 1] else 0.0,
        1.0 if occupied and progress > 0 else 0.0,
    )


@njit(cache=True, inline="always")
def action_features(free, dist, occupancy, positions, goals, i, a, out):
    """Write the features of agent i's action `a` to out (NUM_FEATURES,); False if `a` is illegal.

    occupancy (rows * cols,) int64: the active agent in each cell now, NOBODY elsewhere.
    """
    legal, f0, f1, f2, f3, f4, f5, f6, f7, f8 = _features(free, dist, occupancy, positions, goals, i, a)
    out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8] = f0, f1, f2, f3, f4, f5, f6, f7, f8
    return legal


@njit(cache=True, inline="always")
def linear_action(free, dist, occupancy, positions, goals, i, weights, greedy, rng, scores):
    """Agent i's action under the linear policy: drawn from the softmax of the legal actions' scores (greedy:
    the best, the first on ties). Scratch: scores (5,)."""
    best = -math.inf
    legal = 0
    w = weights
    for a in range(NUM_ACTIONS):
        ok, f0, f1, f2, f3, f4, f5, f6, f7, f8 = _features(free, dist, occupancy, positions, goals, i, a)
        if ok:
            s = (
                w[0] * f0
                + w[1] * f1
                + w[2] * f2
                + w[3] * f3
                + w[4] * f4
                + w[5] * f5
                + w[6] * f6
                + w[7] * f7
                + w[8] * f8
            )
            scores[a] = s
            legal += 1
            if s > best:
                best = s
        else:
            scores[a] = -math.inf
    if greedy or legal == 1:
        for a in range(NUM_ACTIONS):
            if scores[a] == best:
                return a
    total = 0.0
    for a in range(NUM_ACTIONS):
        scores[a] = math.exp(scores[a] - best) if scores[a] > -math.inf else 0.0
        total += scores[a]
    u = random_unit(rng) * total
    last = 0
    for a in range(NUM_ACTIONS):
        if scores[a] > 0.0:
            last = a
            u -= scores[a]
            if u < 0.0:
                return a
    return last


@njit(cache=True, inline="always")
def mark_agents(occupancy, positions, active, cols, clear):
    """occupancy[cell] = the active agent standing there (`clear`: back to NOBODY): the policy's view of the others."""
    for i in range(positions.shape[0]):
        if active[i]:
            occupancy[positions[i, 0] * cols + positions[i, 1]] = NOBODY if clear else i


@njit(cache=True)
def linear_actions(
    free, dist, occupancy, positions, goals, active, agents, extra, weights, greedy, rng, scores, actions
):
    """actions[i] for i in `agents` and then in `extra`: agent i's `linear_action` if it is active, else 0 (wait),
    every active agent seen where it stands. One compiled call, not inlined into the search's kernels (the
    search's rollouts pass every agent, its fill step the listed ones); `occupancy` all NOBODY, restored."""
    mark_agents(occupancy, positions, active, free.shape[1], False)
    for t in range(agents.shape[0] + extra.shape[0]):
        i = agents[t] if t < agents.shape[0] else extra[t - agents.shape[0]]
        actions[i] = (
            linear_action(free, dist, occupancy, positions, goals, i, weights, greedy, rng, scores) if active[i] else 0
        )
    mark_agents(occupancy, positions, active, free.shape[1], True)


@njit(cache=True)
def linear_keys(free, dist, occupancy, positions, goals, active, weights, keys):
    """keys[i, a] = -(w . phi(a)) for every active agent i and legal action a (+inf if illegal): the policy's
    preference as `policies.pibt.pibt_step`'s candidate order, best first (rollout "linear_pibt"). No draw.
    `occupancy` all NOBODY, restored."""
    mark_agents(occupancy, positions, active, free.shape[1], False)
    w = weights  # the score spelled out as in linear_action: these loops run once per simulated step
    for i in range(positions.shape[0]):
        if not active[i]:
            continue
        for a in range(NUM_ACTIONS):
            ok, f0, f1, f2, f3, f4, f5, f6, f7, f8 = _features(free, dist, occupancy, positions, goals, i, a)
            keys[i, a] = (
                -(
                    w[0] * f0
                    + w[1] * f1
                    + w[2] * f2
                    + w[3] * f3
                    + w[4] * f4
                    + w[5] * f5
                    + w[6] * f6
                    + w[7] * f7
                    + w[8] * f8
                )
                if ok
                else math.inf
            )
    mark_agents(occupancy, positions, active, free.shape[1], True)


@njit(cache=True)
def joint_features(free, dist, positions, goals, active, occupancy, out, legal):
    """Every agent's action features at once (a dataset's rows): out (n, 5, NUM_FEATURES), legal (n, 5) bool
    (inactive agents: all False); `occupancy` all NOBODY, restored."""
    mark_agents(occupancy, positions, active, free.shape[1], False)
    for i in range(positions.shape[0]):
        for a in range(NUM_ACTIONS):
            legal[i, a] = active[i] and action_features(free, dist, occupancy, positions, goals, i, a, out[i, a])
            if not legal[i, a]:
                out[i, a, :] = 0.0
    mark_agents(occupancy, positions, active, free.shape[1], True)


class LinearPolicy(AgentInterface):
    """The linear rollout policy acting alone (`mapf-hybrid eval --algos linear`): every agent samples its
    action from the softmax of its scores (`greedy`: takes the best), with `weights`, or those saved in
    `checkpoint` (the shipped linear-v1 if both are None)."""

    def __init__(
        self,
        seed: int = 0,
        settings: EnvSettings | None = None,
        checkpoint: str | Path | None = None,
        greedy: bool = False,
        weights: np.ndarray | None = None,
    ):
        from policies.shipped import LINEAR_CHECKPOINT

        self.seed = check_seed(seed)
        if weights is not None:
            self.weights = checked_weights(weights)
        else:
            self.weights = load_linear(LINEAR_CHECKPOINT if checkpoint is None else checkpoint)
        self.greedy = bool(greedy)
        self._input = AgentInput(settings)
        self._tracker = EpisodeTracker()
        self.reset()

    def reset(self) -> None:
        self._rng = new_rng(self.seed)
        self._tracker.clear()
        self._input.reset()
        self._dist: tuple[Any, np.ndarray] | None = None

    def act(self, source: Any) -> np.ndarray:
        world, state = self._input.read(source)
        if self._tracker.observe(world, state.step) == Continuity.NEW_EPISODE:
            self._rng = new_rng(self.seed)
        if self._dist is None or self._dist[0] is not world:
            self._dist = (world, goal_distances(world.free, world.goals))
        n = world.num_agents
        out = np.zeros(n, dtype=np.int64)
        occupancy = np.full(world.free.size, NOBODY, dtype=np.int64)
        linear_actions(
            world.free,
            self._dist[1],
            occupancy,
            state.positions,
            world.goals,
            state.active,
            np.arange(n, dtype=np.int64),
            np.zeros(0, dtype=np.int64),
            self.weights,
            self.greedy,
            self._rng,
            np.zeros(NUM_ACTIONS),
            out,
        )
        return out


# --- the plain-numpy twins -------------------------------------------------------------------------------


def reference_features(
    free: np.ndarray, dist: np.ndarray, positions: np.ndarray, goals: np.ndarray, active: np.ndarray, i: int
) -> np.ndarray:
    """(5, NUM_FEATURES) float64: agent i's features of every action, NaN rows for illegal actions."""
    rows, cols = free.shape
    here = tuple(int(v) for v in positions[i])
    stands = {tuple(int(v) for v in positions[j]): j for j in range(len(positions)) if active[j]}
    on_goal = here == tuple(int(v) for v in goals[i])
    table = np.full((NUM_ACTIONS, NUM_FEATURES), np.nan)
    for a in range(NUM_ACTIONS):
        cell = (here[0] + int(MOVES[a, 0]), here[1] + int(MOVES[a, 1]))
        if not (0 <= cell[0] < rows and 0 <= cell[1] < cols and free[cell]):
            continue
        other = stands.get(cell) if a else None
        occupied = other is not None and other != i
        progress = float(dist[i][here] - dist[i][cell])
        around = [(cell[0] + int(dr), cell[1] + int(dc)) for dr, dc in MOVES[1:]]
        crowd = sum(1 for x in around if stands.get(x, i) != i)
        other_on_goal = occupied and tuple(int(v) for v in positions[other]) == tuple(int(v) for v in goals[other])
        table[a] = [
            progress,
            float(a == 0),
            float(occupied),
            float(other_on_goal),
            float(on_goal and a == 0),
            float(on_goal and a != 0),
            crowd / 4.0,
            float(a != 0 and cell == tuple(int(v) for v in goals[i])),
            float(occupied and progress > 0),
        ]
    return table


def reference_probabilities(features: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(5,) the softmax over the legal actions (the rows of `features` that are not NaN) of `features @ weights`."""
    legal = ~np.isnan(features[:, 0])
    scores = np.where(legal, np.nan_to_num(features) @ weights, -np.inf)
    scores = np.exp(scores - scores[legal].max())
    return scores / scores.sum()


# --- checkpoints ----------------------------------------------------------------------------------------


def save_linear(path: str | Path, weights: np.ndarray, meta: dict[str, Any] | None = None) -> Path:
    """Write the weights (and `meta`, JSON-able) to `path`/model.json; returns the directory."""
    weights = checked_weights(weights)
    directory = Path(path)
    directory.mkdir(parents=True, exist_ok=True)
    body = {
        "kind": KIND,
        "version": LINEAR_VERSION,
        "features": list(FEATURE_NAMES),
        "weights": [float(w) for w in weights],
        "meta": dict(meta or {}),
    }
    tmp = directory / "model.json.tmp"
    tmp.write_text(json.dumps(body, indent=1) + "\n")
    tmp.replace(directory / "model.json")
    return directory


def load_linear(path: str | Path) -> np.ndarray:
    """The (NUM_FEATURES,) float64 weights saved in `path` (a directory or its model.json), or a one-line
    PolicyError (missing, not JSON, another kind or feature version, wrong size, non-finite)."""
    file = Path(path)
    if file.is_dir():
        file = file / "model.json"
    try:
        if file.stat().st_size > MAX_FILE_BYTES:  # checked before reading: the file is parsed whole
            raise PolicyError(f"{file} holds more than {MAX_FILE_BYTES:,} bytes: not a linear rollout checkpoint")
        body = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        raise PolicyError(f"cannot read a linear rollout checkpoint at {file}: {error}") from None
    if not isinstance(body, dict) or body.get("kind") != KIND:
        raise PolicyError(f"{file} is not a linear rollout checkpoint (kind {KIND!r})")
    if body.get("version") != LINEAR_VERSION or body.get("features") != list(FEATURE_NAMES):
        raise PolicyError(f"{file} was made for another feature layout (version {body.get('version')!r})")
    return checked_weights(body.get("weights"))


def format_weights(weights: np.ndarray) -> str:
    """The weights as one line, name=value per feature (what the training scripts print)."""
    return " ".join(f"{name}={w:+.3f}" for name, w in zip(FEATURE_NAMES, weights, strict=True))


def checked_weights(weights: object) -> np.ndarray:
    """`weights` as (NUM_FEATURES,) finite float64, or a one-line PolicyError."""
    try:
        array = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError):
        raise PolicyError(f"linear rollout weights must be {NUM_FEATURES} numbers, got {weights!r}") from None
    if array.shape != (NUM_FEATURES,) or not np.isfinite(array).all():
        raise PolicyError(f"linear rollout weights must be {NUM_FEATURES} finite numbers, got shape {array.shape}")
    return np.ascontiguousarray(array)

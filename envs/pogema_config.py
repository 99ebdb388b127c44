"""POGEMA's `GridConfig` fields read as our scenario and rules, so a POGEMA user ports in one line.

`envs.MAPFEnv.from_pogema(size=16, density=0.3, num_agents=16, seed=0, collision_system="soft", ...)`
builds the episode POGEMA 1.4.0 builds for `GridConfig(...)` with the same fields: the same map, starts and
goals (`envs.pogema_scenario`, draw for draw) and the same rules. `from_pogema(**grid_config.dict())` works
too: the fields POGEMA only uses internally are accepted at their defaults.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.errors import ScenarioError
from envs.generators import pogema_scenario
from envs.grid import Grid
from envs.scenario import Scenario
from envs.settings import EnvSettings

# GridConfig's own defaults (POGEMA 1.4.0) for the fields that choose the episode.
POGEMA_DEFAULTS: dict[str, Any] = {
    "size": 8,
    "density": 0.3,
    "num_agents": 1,
    "seed": None,
    "map": None,
    "agents_xy": None,
    "targets_xy": None,
    "collision_system": "priority",
    "on_target": "finish",
    "max_episode_steps": 64,
    "obs_radius": 5,
    "observation_type": "default",
}
# Fields of GridConfig that do not change the episode: accepted at these values (as `.dict()` gives them).
_INERT = {
    "FREE": 0,
    "OBSTACLE": 1,
    "MOVES": [[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]],
    "persistent": False,
    "empty_outside": True,
    "map_name": None,
    "integration": None,
    "auto_reset": None,
    "possible_agents_xy": None,
    "possible_targets_xy": None,
}


def pogema_fields(fields: dict[str, Any]) -> tuple[Scenario, EnvSettings, str]:
    """(scenario, rules, observation type) of the episode `GridConfig(**fields)` describes.

    Raises `ScenarioError` (one line) on a field POGEMA has that we do not play (`seed=None`, which draws a
    new map at every reset; `collision_system="block_both"`; a non-default inert field) or an unknown one;
    `SettingsError` on a rule out of range.
    """
    unknown = sorted(set(fields) - set(POGEMA_DEFAULTS) - set(_INERT))
    if unknown:
        raise ScenarioError(f"unknown GridConfig field(s) {unknown}; the fields read are {sorted(POGEMA_DEFAULTS)}")
    changed = sorted(name for name in set(fields) & set(_INERT) if fields[name] != _INERT[name])
    if changed:
        raise ScenarioError(f"GridConfig field(s) {changed} are only supported at POGEMA's defaults")
    given = {**POGEMA_DEFAULTS, **{k: v for k, v in fields.items() if k in POGEMA_DEFAULTS}}
    if given["collision_system"] == "block_both":
        raise ScenarioError(
            "collision_system='block_both' is not supported; use 'priority', 'soft' or our 'random_priority'"
        )
    settings = EnvSettings(
        collision=given["collision_system"],
        on_target=given["on_target"],
        max_episode_steps=given["max_episode_steps"],
        obs_radius=given["obs_radius"],
    )
    scenario = _scenario(given)
    if settings.on_target == "restart":
        scenario = _lifelong(scenario, given)
    return scenario, settings, given["observation_type"]


def _lifelong(scenario: Scenario, given: dict[str, Any]) -> Scenario:
    """The scenario with what `PogemaLifeLong` draws next goals from: the `targets_xy` sequences when given,
    else generators seeded with `seed` (also when the map's placement was given, as POGEMA does)."""
    targets = given["targets_xy"]
    if targets is not None:
        return Scenario(scenario.grid, scenario.starts, scenario.goals, scenario.name, goal_sequences=targets)
    if given["seed"] is None:
        raise ScenarioError("on_target='restart' draws next goals from seed: give an integer seed")
    return Scenario(scenario.grid, scenario.starts, scenario.goals, scenario.name, goal_seed=given["seed"])


def _scenario(given: dict[str, Any]) -> Scenario:
    """The map, starts and goals: POGEMA's generator, its placement on a given map, or the given cells."""
    agents_xy, targets_xy = given["agents_xy"], given["targets_xy"]
    if (agents_xy is None) != (targets_xy is None):
        raise ScenarioError("give both agents_xy and targets_xy, or neither")
    drawn = agents_xy is None and not (isinstance(given["map"], str) and any(ch.isalpha() for ch in given["map"]))
    if drawn and given["seed"] is None:
        raise ScenarioError(
            "seed=None (POGEMA draws a new map or placement at every reset) is not supported: give an integer seed"
        )
    if given["map"] is None:
        if agents_xy is not None:
            raise ScenarioError("agents_xy and targets_xy need a map= to stand on")
        return pogema_scenario(
            size=given["size"], density=given["density"], num_agents=given["num_agents"], seed=given["seed"]
        )
    grid, lettered = _grid(given["map"])
    if lettered is not None:
        if given["on_target"] == "restart":
            raise ScenarioError(
                "POGEMA 1.4.0 cannot play a lettered map under on_target='restart' (it fails at the first "
                "arrival): give agents_xy and targets_xy goal sequences instead"
            )
        if agents_xy is not None:
            raise ScenarioError(
                "the map places agents with letters: give agents_xy and targets_xy there or here, not both"
            )
        agents_xy, targets_xy = lettered
    if agents_xy is not None:
        if given["on_target"] == "restart":  # goal sequences: the first goal of each is the agent's goal
            targets_xy = [_first_goal(sequence) for sequence in targets_xy]
        return Scenario(grid, agents_xy, targets_xy, name="pogema map")
    return pogema_scenario(grid=grid, num_agents=given["num_agents"], seed=given["seed"])


def _first_goal(sequence: Any) -> Any:
    """The first cell of one agent's `targets_xy` sequence (POGEMA's restart form), or a `ScenarioError`."""
    try:
        first = sequence[0]
        first[0]
    except (TypeError, IndexError, KeyError):
        raise ScenarioError(
            "on_target='restart' needs targets_xy as goal sequences, one list of [row, col] cells per agent"
        ) from None
    return first


def _grid(map_field: object) -> tuple[Grid, tuple[list[list[int]], list[list[int]]] | None]:
    """The grid of a `map=` field (POGEMA text, or rows of 0 free / 1 blocked), and the lettered agents.

    In POGEMA's text a lower-case letter is an agent's start and the same upper-case letter its target,
    agents ordered by letter (`GridConfig.str_map_to_list`); such cells are free.
    """
    if isinstance(map_field, str):
        starts: dict[str, list[int]] = {}
        targets: dict[str, list[int]] = {}
        rows = [line for line in map_field.split() if line]
        for r, line in enumerate(rows):
            for c, ch in enumerate(line):
                if ch.isascii() and ch.isalpha():
                    (starts if ch.islower() else targets)[ch.lower()] = [r, c]
        if sorted(starts) != sorted(targets):
            raise ScenarioError("the map's letters must pair each agent (a-z) with its target (A-Z)")
        text = "\n".join("".join("." if ch.isascii() and ch.isalpha() else ch for ch in line) for line in rows)
        grid = Grid.from_string(text, name="pogema map")
        if not starts:
            return grid, None
        return grid, ([starts[k] for k in sorted(starts)], [targets[k] for k in sorted(targets)])
    try:
        obstacles = np.asarray(map_field)
    except ValueError:
        raise ScenarioError("map= must be POGEMA text or equal-length rows of 0 (free) and 1 (blocked)") from None
    return Grid.from_obstacles(obstacles, name="pogema map"), None

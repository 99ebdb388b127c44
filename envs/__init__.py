"""The world: grids, scenarios, generators, benchmark suites, the compiled transition core and the envs.

`import envs` registers the Gymnasium id "MAPF-v0" (`gymnasium.make("MAPF-v0", scenario=sc)`).
"""

import gymnasium
from gymnasium.envs.registration import WrapperSpec

from envs.env import MAPFEnv
from envs.errors import ActionError, EnvsError, GridError, ScenarioError
from envs.generators import pogema_scenario
from envs.grid import Grid
from envs.parallel import MAPFParallelEnv
from envs.rules import MOVES, NUM_ACTIONS
from envs.scenario import Scenario
from envs.settings import GAMMA, PAPER_SETTINGS, EnvSettings
from envs.state import EnvState, World
from envs.suites import SUITE_NAMES, Suite, load_suite

__all__ = [
    "GAMMA",
    "MOVES",
    "NUM_ACTIONS",
    "PAPER_SETTINGS",
    "SUITE_NAMES",
    "ActionError",
    "EnvSettings",
    "EnvState",
    "EnvsError",
    "Grid",
    "GridError",
    "MAPFEnv",
    "MAPFParallelEnv",
    "Scenario",
    "ScenarioError",
    "Suite",
    "World",
    "load_suite",
    "pogema_scenario",
]

if "MAPF-v0" not in gymnasium.registry:  # EpisodeEndMetrics: metrics also when make's TimeLimit ends an episode
    gymnasium.register(
        id="MAPF-v0",
        entry_point="envs.env:MAPFEnv",
        additional_wrappers=(WrapperSpec("EpisodeEndMetrics", "envs.wrappers:EpisodeEndMetrics", {}),),
    )

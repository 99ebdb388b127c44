"""The world: grids, scenarios, generators, benchmark suites, the compiled transition core and the envs."""

from envs.errors import ActionError, EnvsError, GridError, ScenarioError
from envs.grid import Grid
from envs.scenario import Scenario
from envs.settings import GAMMA, PAPER_SETTINGS, EnvSettings
from envs.generators import pogema_scenario
from envs.suites import SUITE_NAMES, Suite, load_suite

__all__ = ["ActionError", "EnvSettings", "EnvsError", "GAMMA", "PAPER_SETTINGS", "Grid", "GridError", "SUITE_NAMES", "Scenario", "ScenarioError", "Suite",
           "load_suite", "pogema_scenario"]

from envs.env import MAPFEnv
from envs.parallel import MAPFParallelEnv
from envs.rules import MOVES, NUM_ACTIONS
from envs.state import EnvState, World

__all__ += ["MAPFEnv", "MAPFParallelEnv", "MOVES", "NUM_ACTIONS", "EnvState", "World"]


def _register() -> None:
    import gymnasium

    if "MAPF-v0" not in gymnasium.registry:
        gymnasium.register(id="MAPF-v0", entry_point="envs.env:MAPFEnv")


_register()

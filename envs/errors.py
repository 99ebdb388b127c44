"""The exceptions of the `envs` package: one family, raised at the boundary with what is wrong and where."""

from __future__ import annotations


class EnvsError(Exception):
    """Base class of every error the `envs` package raises on purpose."""


class GridError(EnvsError, ValueError):
    """A map is malformed: ragged rows, unknown characters, empty, or a bad MovingAI header."""


class ScenarioError(EnvsError, ValueError):
    """Starts and goals do not make a solvable, well-formed scenario on their grid."""


class ActionError(EnvsError, ValueError):
    """A joint action of the wrong shape or with values outside 0..4."""


class SettingsError(EnvsError, ValueError):
    """The rules of an episode (`EnvSettings`) are not valid: an unknown rule name or an out-of-range number."""

"""The exceptions of the `hybrid` package: one family, raised at the Python edge with what is wrong."""

from __future__ import annotations


class HybridError(Exception):
    """Base class of every error the `hybrid` package raises on purpose."""


class ConfigError(HybridError, ValueError):
    """A planner preset name, an override name or an override value is not valid; the message lists what is."""


class EvaluatorError(HybridError, ValueError):
    """An injected leaf value or prior returned something of the wrong shape or with non-finite values."""


class SearchInputError(HybridError, ValueError):
    """An argument of `hybrid.search` (state, generator, subgoals, agent order, ranking, tree) is malformed."""


class RunStopped(HybridError, RuntimeError):
    """The run stopped for a reason outside its episodes (a full disk, a lost Ray); what was finished is kept."""

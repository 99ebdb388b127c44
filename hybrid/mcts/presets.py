"""`make_planner`: a preset's name (and overrides) to the planner that plays it.

Most presets give a `Planner` (hybrid.mcts.planner); those with `anchor` set give an `AnchoredPlanner`
(hybrid.mcts.anchored), which holds a `Planner` for its search. This module sits above both, so neither
planner module imports the other's caller. The preset table itself is `hybrid.mcts.config.PRESETS`.
"""

from __future__ import annotations

from envs.settings import EnvSettings
from hybrid.errors import ConfigError
from hybrid.mcts.anchored import AnchoredPlanner
from hybrid.mcts.config import NETWORK_PRESETS, needs_network, preset
from hybrid.mcts.planner import Planner


def make_planner(
    name: str, *, checkpoint=None, net=None, settings: EnvSettings | None = None, **overrides
) -> Planner | AnchoredPlanner:
    """The preset `name` (a key of `hybrid.PRESETS`) with `overrides` (any `SearchConfig` field); unknown
    names raise a ConfigError listing the valid ones.

    The network-guided presets (`hybrid.mcts.config.NETWORK_PRESETS`: "nn_prior_mamcts", "guided_mamcts",
    "nn_rollout_mamcts", "dagger_mamcts", "ppo_prior_mamcts") take `checkpoint` (a policies.save_checkpoint
    directory) or `net` (a policies.PolicyValueNet), else a shipped checkpoint (policies.shipped: guided-v1,
    dagger-v1 for dagger_mamcts, ppo-shared-v1 for ppo_prior_mamcts); see docs/guidance.md. The other presets
    take neither.
    """
    config = preset(name).replace(**overrides)
    if needs_network(config):
        from hybrid.mcts.guidance import attach_network  # torch and the network only for the presets that use them

        config = attach_network(config, name, checkpoint=checkpoint, net=net)
    elif checkpoint is not None or net is not None:
        raise ConfigError(
            f"planner {name!r} takes no network (checkpoint=/net=); the presets that do: {list(NETWORK_PRESETS)}"
        )
    if config.anchor is not None:
        return AnchoredPlanner(config, name=name, settings=settings)
    return Planner(config, name=name, settings=settings)

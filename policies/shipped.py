"""The trained networks that ship with the package (docs/training.md says how each was trained), without torch.

`hybrid.make_planner` uses guided-v1 for the network-guided presets when neither `checkpoint=` nor `net=`
is given (dagger_mamcts names dagger-v1 instead), and the `learned` algorithm of `mapf-hybrid eval` acts
with guided-v1.
"""

from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"
SHIPPED_CHECKPOINT = DATA / "guided-v1"
# The DAgger net (docs/training.md): the pure search labels the states the guided search reaches. Better
# at 200 iterations, worse at 1000 (docs/guidance.md), so the default stays guided-v1.
DAGGER_NAME = "dagger-v1"
DAGGER_CHECKPOINT = DATA / DAGGER_NAME
# The shared-policy PPO net (train.ppo --shared, docs/ppo.md "As the search's prior"): the prior of ppo_prior_mamcts.
PPO_NAME = "ppo-shared-v1"
PPO_CHECKPOINT = DATA / PPO_NAME
# The linear rollout policy (policies.linear_policy, train.rollout_imitate): the "linear" policy's weights.
LINEAR_CHECKPOINT = DATA / "linear-v1"
# The same features as LaCAM's candidate order, learned against LaCAM's plan cost (train.order_search): what
# `lacam:order=learned` and classic_guided_mamcts use (docs/training.md, docs/benchmark.md).
LINEAR_CLASSIC_NAME = "linear-classic-v1"
LINEAR_CLASSIC_CHECKPOINT = DATA / LINEAR_CLASSIC_NAME


def shipped_linear(name: str | Path) -> Path:
    """A linear-rollout checkpoint by the name of a shipped one (a folder of DATA, e.g. "linear-classic-v1") or
    by its path."""
    path = Path(name)
    return DATA / path if len(path.parts) == 1 and (DATA / path).is_dir() else path


def shipped_checkpoint(name: str | None = None) -> Path | None:
    """The directory of the shipped checkpoint `name` (a folder of DATA; None: the default, guided-v1), or
    None if this install lacks its files (a source tree without them)."""
    path = SHIPPED_CHECKPOINT if name is None else DATA / name
    return path if all((path / f).is_file() for f in ("model.pt", "model.json")) else None

"""The trained network that ships with the package (docs/guidance.md says how it was trained), without torch.

`hybrid.make_planner` uses it for the network-guided presets when neither `checkpoint=` nor `net=` is
given, and the `learned` algorithm of `mapf-hybrid eval` acts with it.
"""

from __future__ import annotations

from pathlib import Path

SHIPPED_CHECKPOINT = Path(__file__).resolve().parent / "data" / "guided-v1"
# The DAgger net (docs/training.md): the pure search labels the states the guided search reaches. Better
# at 200 iterations (docs/guidance.md); not yet the default, since the comparison's rows use guided-v1.
DAGGER_CHECKPOINT = Path(__file__).resolve().parent / "data" / "dagger-v1"


def shipped_checkpoint() -> Path | None:
    """The shipped checkpoint's directory, or None if this install lacks it (a source tree without the files)."""
    files = ("model.pt", "model.json")
    return SHIPPED_CHECKPOINT if all((SHIPPED_CHECKPOINT / f).is_file() for f in files) else None

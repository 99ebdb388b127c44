"""Names and codes shared by the core, the reference and every caller: actions, collision rules, on-target modes."""

from __future__ import annotations

import numpy as np

# Actions, as in POGEMA: 0 wait, 1 up (row-1), 2 down (row+1), 3 left (col-1), 4 right (col+1).
WAIT, UP, DOWN, LEFT, RIGHT = range(5)
NUM_ACTIONS = 5
MOVES = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int64)  # (5, 2) row/col offsets

COLLISION_RULES = {"random_priority": 0, "priority": 1, "soft": 2}
RANDOM_PRIORITY, PRIORITY, SOFT = 0, 1, 2
ON_TARGET_MODES = {"finish": 0, "nothing": 1, "restart": 2}
FINISH, NOTHING, RESTART = 0, 1, 2

NOT_ARRIVED = -1  # arrival-step sentinel: the agent is not (or not stably) on its goal


def collision_code(name: str) -> int:
    """The kernel code of a collision rule name, with an error listing the valid names."""
    try:
        return COLLISION_RULES[name]
    except KeyError:
        raise ValueError(f"unknown collision rule {name!r}; expected one of {sorted(COLLISION_RULES)}") from None


def on_target_code(name: str) -> int:
    """The kernel code of an on-target mode name, with an error listing the valid names."""
    try:
        return ON_TARGET_MODES[name]
    except KeyError:
        raise ValueError(f"unknown on_target mode {name!r}; expected one of {sorted(ON_TARGET_MODES)}") from None

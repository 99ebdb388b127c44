"""Pictures of a state: text (`ansi`) and an RGB array (`rgb_array`)."""

from __future__ import annotations

import numpy as np

_PALETTE = np.array(
    [
        [230, 25, 75],
        [60, 180, 75],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
        [240, 50, 230],
        [210, 245, 60],
        [250, 190, 212],
        [0, 128, 128],
        [220, 190, 255],
        [170, 110, 40],
        [128, 0, 0],
        [170, 255, 195],
        [128, 128, 0],
        [0, 0, 128],
    ],
    dtype=np.uint8,
)
_AGENT_CHARS = "ABCDEFGHIJKLMNOPQRSTUVWXYZ"


def render_ansi(free: np.ndarray, goals: np.ndarray, positions: np.ndarray, active: np.ndarray) -> str:
    """One character per cell: `#` blocked, `.` free, a letter for an active agent, its lower case for its goal."""
    canvas = [["." if f else "#" for f in row] for row in free]
    for i, (r, c) in enumerate(goals):
        canvas[r][c] = _AGENT_CHARS[i % 26].lower()
    for i, (r, c) in enumerate(positions):
        if active[i]:
            canvas[r][c] = _AGENT_CHARS[i % 26]
    return "\n".join("".join(row) for row in canvas) + "\n"


def render_rgb(
    free: np.ndarray, goals: np.ndarray, positions: np.ndarray, active: np.ndarray, cell: int = 16
) -> np.ndarray:
    """An (rows*cell, cols*cell, 3) uint8 image: grey obstacles, filled squares for agents, rings for goals."""
    rows, cols = free.shape
    img = np.full((rows * cell, cols * cell, 3), 255, dtype=np.uint8)
    blocked = np.kron(~free, np.ones((cell, cell), dtype=bool))
    img[blocked] = (90, 90, 90)
    img[::cell, :] = (200, 200, 200)
    img[:, ::cell] = (200, 200, 200)
    pad = max(1, cell // 5)
    for i, (r, c) in enumerate(goals):
        colour = _PALETTE[i % len(_PALETTE)]
        y, x = r * cell, c * cell
        img[y + pad : y + cell - pad, x + pad : x + cell - pad] = colour
        img[y + 2 * pad : y + cell - 2 * pad, x + 2 * pad : x + cell - 2 * pad] = 255
    for i, (r, c) in enumerate(positions):
        if active[i]:
            y, x = r * cell, c * cell
            img[y + pad : y + cell - pad, x + pad : x + cell - pad] = _PALETTE[i % len(_PALETTE)]
    return img

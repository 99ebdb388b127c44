"""Shared fixtures: the recorded POGEMA episodes and small random scenarios."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import envs

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def pogema_cases() -> list[dict]:
    """The 90 episodes POGEMA 1.4.0 recorded (see tests/data/POGEMA_CASES.md)."""
    return json.loads((DATA / "pogema_cases.json").read_text())


def random_scenario(rng: np.random.Generator, rows: int, cols: int, density: float, num_agents: int) -> envs.Scenario:
    """A valid scenario on a random map: starts and goals drawn inside the largest free component."""
    while True:
        free = rng.random((rows, cols)) >= density
        labels = envs.grid.connected_components(free)
        if labels.max() < 0:
            continue
        sizes = np.bincount(labels[labels >= 0])
        cells = np.argwhere(labels == int(sizes.argmax()))
        if len(cells) < num_agents:
            continue
        starts = cells[rng.choice(len(cells), num_agents, replace=False)]
        goals = cells[rng.choice(len(cells), num_agents, replace=False)]
        return envs.Scenario(envs.Grid(free), starts, goals)

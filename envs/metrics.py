"""End-of-episode metrics: CSR, ISR, EL (the paper's tables), makespan, SoC."""

from __future__ import annotations

import numpy as np

from envs.rules import NOT_ARRIVED


def episode_metrics(arrival: np.ndarray, steps: int, max_episode_steps: int) -> dict[str, float]:
    """Metrics of a finished episode from each agent's arrival step (NOT_ARRIVED if not on its goal).

    EL is the mean over agents of the arrival step, counting `max_episode_steps` for an agent that
    never arrived (POGEMA's `ep_length` under `finish`); `steps` is the number of joint steps taken
    (POGEMA's `ep_length` under `nothing`).
    """
    arrived = arrival != NOT_ARRIVED
    cost = np.where(arrived, arrival, max_episode_steps)
    return {
        "CSR": float(arrived.all()),
        "ISR": float(arrived.mean()),
        "EL": float(cost.mean()),
        "makespan": int(cost.max()) if arrived.all() else int(max_episode_steps),
        "SoC": int(cost.sum()),
        "steps": int(steps),
    }


def lifelong_metrics(reached: np.ndarray, steps: int, max_episode_steps: int) -> dict[str, float]:
    """Metrics of a lifelong episode from the goals each agent reached: POGEMA's `avg_throughput` (all
    arrivals / max_episode_steps), arrivals in all, per agent (mean) and per step actually taken."""
    total = int(np.sum(reached))
    return {
        "avg_throughput": total / max_episode_steps,
        "arrivals": total,
        "goals_per_agent": float(np.mean(reached)) if len(reached) else 0.0,
        "throughput": total / steps if steps else 0.0,
        "steps": int(steps),
    }

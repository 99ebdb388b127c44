"""`windowed`: rolling-horizon window planning for lifelong MAPF (PIBT rollout + LNS over a window of steps)."""

from policies.windowed.policy import WindowedPolicy

__all__ = ["WindowedPolicy"]

"""How the planners scale with the agents: ms per decision and peak memory for PIBT, LaCAM and `lacam_lns`
(per plan) and `classic_mamcts`, at 64, 128 and 256 agents on a 64x64 map, with the growth from the fewest
agents to the most.

    python benchmarks/scale.py                                  # 64x64, density 0.2, 64/128/256 agents
    python benchmarks/scale.py --agents 64 128 256 --steps 16 --mcts classic_mamcts:iterations=200

Classic MAPF (soft collisions, agents stay on their goals, 256 steps), `envs.pogema_scenario(size=64,
density=0.2, num_agents=k, seed=0)`, every agent acting from the MAPF observation. PIBT and the MCTS preset
are timed over the first `--steps` decisions of an episode (the first decision, which compiles or loads
the numba cache, is untimed: a throwaway agent makes it first); for the anchored `classic_mamcts` the first decision
(its `lacam_lns` plan) is printed apart and the mean is over the later decisions; LaCAM's and `lacam_lns`'s figure is their one
plan (LaCAM* and LNS included; they then play the plan: their later decisions cost microseconds). Peak memory is `tracemalloc`'s peak of Python and
numpy allocations during those decisions (numba's own scratch is allocated through numpy and counted).
Growth: ms per decision at the most agents divided by ms at the fewest, beside the agent ratio (linear
growth would equal it).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import tracemalloc

import numpy as np

import envs
import hybrid


def measure(spec: str, sc: envs.Scenario, settings: envs.EnvSettings, steps: int) -> tuple[float, float, float]:
    """(ms of the first decision, mean ms per decision over the first `steps`, peak MiB) of `spec` (LaCAM: its
    plan, the first decision; an anchored planner, which plans at its first decision: the mean of the later
    ones)."""
    warm = envs.MAPFEnv(sc, observation_type="MAPF", **settings.env_kwargs())
    hybrid.make_agent(spec, seed=1, settings=settings).act(warm.reset(seed=1)[0])  # compile / load caches
    env = envs.MAPFEnv(sc, observation_type="MAPF", **settings.env_kwargs())
    obs, _ = env.reset(seed=0)
    agent = hybrid.make_agent(spec, seed=0, settings=settings)
    times = []
    tracemalloc.start()
    for _ in range(1 if spec.startswith("lacam") else steps):
        start = time.perf_counter()
        actions = agent.act(obs)
        times.append(time.perf_counter() - start)
        obs, _, terminated, truncated, _ = env.step(actions)
        if terminated or truncated:
            break
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    later = times[1:] or times
    return times[0] * 1e3, float(np.mean(later if spec.startswith("classic") else times)) * 1e3, peak / 2**20


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--agents", type=int, nargs="+", default=[64, 128, 256])
    parser.add_argument("--steps", type=int, default=16, help="decisions timed per planner and agent count")
    parser.add_argument("--mcts", default="classic_mamcts", help="the MCTS spec to time (default classic_mamcts)")
    args = parser.parse_args(argv)
    settings = envs.EnvSettings(collision="soft", on_target="nothing", max_episode_steps=256)
    specs = ["pibt", "lacam", "lacam_lns", args.mcts]
    print(
        f"# scale: {args.size}x{args.size} density 0.2, classic MAPF; {time.strftime('%Y-%m-%d')}, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"
    )
    print("| planner | " + " | ".join(f"{k} agents: ms / MiB" for k in args.agents) + " | growth (agents x) |")
    print("|---" * (len(args.agents) + 2) + "|")
    for spec in specs:
        cells, ms = [], []
        for k in args.agents:
            sc = envs.pogema_scenario(size=args.size, density=0.2, num_agents=k, seed=0)
            first, t, mib = measure(spec, sc, settings, args.steps)
            plan = f"first {first:.0f}, then " if spec.startswith("classic") else ""
            cells.append(f"{plan}{t:.2f} / {mib:.1f}")
            ms.append(t)
        growth = ms[-1] / ms[0]
        label = f"{spec} (per plan)" if spec.startswith("lacam") else spec
        print(f"| {label} | {' | '.join(cells)} | {growth:.2f} ({args.agents[-1] / args.agents[0]:.0f}x) |")


if __name__ == "__main__":
    main()

"""Lifelong MAPF at warehouse scale: ms per step and peak memory of the lifelong planners at 1,000 and 10,000
agents on a generated 256x256 warehouse, with the growth from the fewest agents to the most.

    python benchmarks/lifelong_scale.py                                   # pibt, 1000 and 10000 agents
    python benchmarks/lifelong_scale.py --algos pibt windowed --agents 1000 10000 --steps 64

The map is `envs.generators.warehouse_grid()` (256x256, shelves 2x8, aisles 3: 47,936 free cells, 22,000
goal-only pick faces, 25,936 start-only cells); the agents are placed by POGEMA's placement from those cells
(`envs.pogema_scenario(grid=..., seed=0)`) and get each next goal from the pick faces as POGEMA's lifelong
mode draws them (soft collisions, 256-step episodes, obs radius 5). Each (algorithm, agent count) runs in a
fresh process: an untimed first episode step compiles or loads the numba cache, then `--steps` steps are timed.
Printed per run: the agent's mean ms per decision (`agent.act` on the env; its share of the step), the env's
own step beside it in the same run (the baseline: the raw simulator with its observation), the throughput
over the timed steps, and the process's peak resident memory (`ru_maxrss`) and that of the same process
before the agent was built (the env and map alone). Growth: ms at the most agents / ms at the fewest,
beside the agent ratio (linear growth would equal it).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np

SETTINGS = {"collision": "soft", "on_target": "restart", "max_episode_steps": 256, "obs_radius": 5}


def one_run(algo: str, agents: int, steps: int) -> dict:
    """Time `steps` decisions of `algo` with `agents` agents in this process; the figures as a dict."""
    import envs
    import hybrid
    from envs.generators import warehouse_grid

    grid = warehouse_grid()
    sc = envs.pogema_scenario(grid=grid, num_agents=agents, seed=0)
    sc = envs.Scenario(sc.grid, sc.starts, sc.goals, sc.name, goal_seed=0)
    settings = envs.EnvSettings(**SETTINGS)
    env = envs.MAPFEnv(sc, settings=settings)
    env.reset(seed=0)
    base_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    agent = hybrid.make_agent(algo, seed=0, settings=settings)
    env.step(agent.act(env))  # compiles or loads the numba cache, builds the first tables
    decide, step, arrivals = [], [], 0
    for _ in range(steps):
        t0 = time.perf_counter()
        actions = agent.act(env)
        t1 = time.perf_counter()
        info = env.step(actions)[4]
        t2 = time.perf_counter()
        decide.append(t1 - t0)
        step.append(t2 - t1)
        arrivals += info["arrivals"]
    return {
        "algo": algo,
        "agents": agents,
        "decide_ms": 1e3 * float(np.mean(decide)),
        "env_ms": 1e3 * float(np.mean(step)),
        "throughput": arrivals / steps,
        "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "env_mib": base_mib,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", default=["pibt"])
    parser.add_argument("--agents", type=int, nargs="+", default=[1000, 10000])
    parser.add_argument("--steps", type=int, default=32, help="decisions timed per run (after one untimed)")
    parser.add_argument("--one", nargs=2, metavar=("ALGO", "AGENTS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(one_run(args.one[0], int(args.one[1]), args.steps)))
        return
    print(
        f"# lifelong scale: generated 256x256 warehouse, soft, restart; {args.steps} steps timed; "
        f"{time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"
    )
    print("| algorithm | agents | ms / decision | env step ms (baseline) | throughput | peak MiB (env alone) |")
    print("|---|---|---|---|---|---|")
    for algo in args.algos:
        ms = []
        for k in args.agents:
            out = subprocess.run(
                [sys.executable, __file__, "--one", algo, str(k), "--steps", str(args.steps)],
                capture_output=True,
                text=True,
                check=True,
            ).stdout
            r = json.loads(out.strip().splitlines()[-1])
            ms.append(r["decide_ms"])
            print(
                f"| {algo} | {k} | {r['decide_ms']:.1f} | {r['env_ms']:.1f} | {r['throughput']:.1f} | "
                f"{r['peak_mib']:.0f} ({r['env_mib']:.0f}) |"
            )
        if len(ms) > 1:
            print(f"| {algo} growth | {args.agents[-1] / args.agents[0]:.0f}x agents | {ms[-1] / ms[0]:.2f}x | | | |")


if __name__ == "__main__":
    main()

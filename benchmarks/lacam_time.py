"""Milliseconds per LaCAM plan and nodes expanded, with PIBT's milliseconds per step as the baseline.

    python benchmarks/lacam_time.py                                # 32x32 and 64x64, 16/64/128/256 agents
    python benchmarks/lacam_time.py --sizes 64 --agents 256 --seeds 3 --anytime 1.0

For each map side and agent count: the POGEMA scenario `envs.pogema_scenario(size=, density=0.2,
num_agents=, seed=s)` for s in 0..--seeds-1. LaCAM plans from the starts (`policies.lacam_search`, classic
MAPF: agents stay on their goals, the BFS tables given, so the time is the search's; `--repeats` plans per
scenario, the mean reported), and PIBT (`policies.PIBTPolicy`, soft collisions, on_target "nothing") plays
the same scenario for `--pibt-steps` steps, each `act(env)` timed. The first call of each compiles or
loads the numba cache and is not timed. Columns: ms per plan (mean, max), high-level nodes (configurations)
and iterations (constraint-tree expansions, one generator call each), plan makespan and sum of loss, the
instances solved, and PIBT's mean ms per step. With `--anytime SECONDS`, LaCAM* then refines for that long
and its sum of loss is printed beside.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import envs
import policies


def pibt_step_ms(sc: envs.Scenario, steps: int) -> float:
    """Mean ms per PIBTPolicy.act(env) over `steps` steps of one soft/nothing episode (restarted if it ends)."""
    rules = envs.EnvSettings(collision="soft", on_target="nothing", max_episode_steps=steps)
    env = envs.MAPFEnv(sc, **rules.env_kwargs())
    env.reset(seed=0)
    agent = policies.PIBTPolicy(seed=0, settings=rules)
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        actions = agent.act(env)
        times.append(time.perf_counter() - start)
        *_, terminated, truncated, _ = env.step(actions)
        if terminated or truncated:
            env.reset(seed=0)
    return 1e3 * float(np.mean(times))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[32, 64], help="map sides (default 32 64)")
    parser.add_argument("--agents", type=int, nargs="+", default=[16, 64, 128, 256], help="agent counts")
    parser.add_argument("--density", type=float, default=0.2, help="obstacle density (default 0.2)")
    parser.add_argument("--seeds", type=int, default=1, help="scenario seeds 0..N-1 per row (default 1)")
    parser.add_argument("--repeats", type=int, default=3, help="plans timed per scenario (default 3)")
    parser.add_argument("--node-limit", type=int, default=100_000, help="LaCAM's node limit (default 100000)")
    parser.add_argument("--time-budget", type=float, default=10.0, help="LaCAM's seconds per plan (default 10)")
    parser.add_argument("--anytime", type=float, default=None, help="also run LaCAM* for this many seconds")
    parser.add_argument("--pibt-steps", type=int, default=64, help="PIBT steps timed per scenario (default 64)")
    args = parser.parse_args(argv)

    warm = envs.pogema_scenario(size=8, density=0.2, num_agents=4, seed=0)
    policies.lacam_search(warm.grid.free, warm.goals, warm.starts)  # compiles or loads: not timed
    pibt_step_ms(warm, 2)
    header = f"{'map':>6s} {'agents':>6s} {'ms/plan':>9s} {'max ms':>9s} {'nodes':>8s} {'iters':>8s}"
    header += f" {'makespan':>8s} {'SoL':>7s} {'solved':>6s} {'pibt ms/step':>12s}"
    if args.anytime is not None:
        header += f" {'LaCAM* SoL':>10s}"
    print(
        f"density {args.density:g}, seeds 0..{args.seeds - 1}, {args.repeats} plans each; node limit {args.node_limit}"
    )
    print(header)
    for size in args.sizes:
        for n in args.agents:
            ms, nodes, iters, makespan, cost, solved, pibt, star = [], [], [], [], [], 0, [], []
            for seed in range(args.seeds):
                sc = envs.pogema_scenario(size=size, density=args.density, num_agents=n, seed=seed)
                free, goals, starts = sc.grid.free, sc.goals, sc.starts
                dist = policies.goal_distances(free, goals)
                for _ in range(args.repeats):
                    start = time.perf_counter()
                    result = policies.lacam_search(
                        free, goals, starts, rng=0, node_limit=args.node_limit, time_budget=args.time_budget, dist=dist
                    )
                    ms.append(1e3 * (time.perf_counter() - start))
                nodes.append(result.nodes)
                iters.append(result.iterations)
                makespan.append(result.length)
                cost.append(result.cost)
                solved += result.solved
                pibt.append(pibt_step_ms(sc, args.pibt_steps))
                if args.anytime is not None:
                    refined = policies.lacam_search(
                        free, goals, starts, rng=0, anytime=True, node_limit=10**7, time_budget=args.anytime, dist=dist
                    )
                    star.append(refined.cost)
            row = (
                f"{size:>4d}^2 {n:>6d} {np.mean(ms):9.2f} {np.max(ms):9.2f} {np.mean(nodes):8.0f} {np.mean(iters):8.0f}"
            )
            row += f" {np.mean(makespan):8.1f} {np.mean(cost):7.0f} {solved:>3d}/{args.seeds:<2d} {np.mean(pibt):12.3f}"
            if args.anytime is not None:
                row += f" {np.mean(star):10.0f}"
            print(row, flush=True)


if __name__ == "__main__":
    main()

"""LaCAM's first plan with PIBT's candidates in distance order against a learned order, on the same instances.

    python benchmarks/lacam_order.py --suite pogema-mazes --first-map 16 --maps 32       # held-out entries
    python benchmarks/lacam_order.py --generated 20 --size 20 --density 0.3 --agents 32 48 64   # tuning maps

The orders are `policies.lacam_search`'s `weights`: "distance" (LaCAM's own), "learned" (the shipped
linear-classic-v1) or a linear-rollout checkpoint's path. Each instance is planned once per order from its
starts (plain LaCAM: the first solution, no refinement; `--anytime-work W`: LaCAM* for W / n more
configurations, as `lacam_lns` runs it before LNS), seed 0, `--node-limit` configurations. Printed per agent count:
instances solved within the node limit, then over the instances every order solved the plan's sum of loss
(the search's cost: per step, the agents not resting on their goals; POGEMA's SoC also counts the steps an
agent rests on its goal before it leaves it again, so it is never lower) and makespan, the configurations
made and the milliseconds per plan (the search's: the BFS tables are computed once per instance, outside
it), and each order's sum of loss against the first order's, paired (mean of the per-instance ratios - 1,
95% t interval).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import envs
from hybrid.eval.report import t_interval
from policies import PolicyError, goal_distances
from policies.lacam import lacam_search, order_weights


def instances(args: argparse.Namespace) -> list[tuple[int, list[envs.Scenario]]]:
    """(agent count, its scenarios) for each count asked."""
    if args.suite is not None:
        suite = envs.load_suite(args.suite)
        counts = args.agents or list(suite.agent_counts)
        last = min(len(suite), args.first_map + args.maps)
        return [(k, [suite.instance(m, k) for m in range(args.first_map, last)]) for k in counts]
    seeds = range(args.first_map, args.first_map + args.generated)
    return [
        (k, [envs.pogema_scenario(size=args.size, density=args.density, num_agents=k, seed=s) for s in seeds])
        for k in args.agents or [32]
    ]


def interval(values: list[float]) -> str:
    """mean ± 95% t half-width, as a percentage."""
    if not values:
        return "-"
    iv = t_interval(values)
    return f"{100 * iv.mean:+.1f}% ± {100 * iv.half:.1f}%"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default=None, help="a benchmark suite (default: generated random maps)")
    parser.add_argument("--first-map", type=int, default=0, help="first entry (generated: first seed)")
    parser.add_argument("--maps", type=int, default=16, help="entries of the suite (default 16)")
    parser.add_argument("--generated", type=int, default=20, help="generated maps: how many seeds (default 20)")
    parser.add_argument("--size", type=int, default=20)
    parser.add_argument("--density", type=float, default=0.3)
    parser.add_argument("--agents", type=int, nargs="*", default=None, help="agent counts (suite: its own)")
    parser.add_argument("--orders", nargs="+", default=["distance", "learned"])
    parser.add_argument("--node-limit", type=int, default=100_000)
    parser.add_argument("--anytime-work", type=int, default=None, help="LaCAM*: W / n configurations more")
    args = parser.parse_args(argv)
    try:
        weights = {order: order_weights(order) for order in args.orders}
    except PolicyError as error:
        parser.error(f"--orders: {error}")
    warm = envs.pogema_scenario(size=8, density=0.2, num_agents=4, seed=0)
    for w in weights.values():  # compiles or loads: not timed
        lacam_search(warm.grid.free, warm.goals, warm.starts, weights=w)
    try:
        planned = instances(args)
    except envs.EnvsError as error:  # an unknown suite, an agent count it does not hold, a map too small
        parser.error(str(error))
    print(f"# {args.suite or 'generated'}; orders {args.orders}; node limit {args.node_limit}")
    for k, scenarios in planned:
        runs: dict[str, list] = {order: [] for order in args.orders}
        extra = None if args.anytime_work is None else max(1, args.anytime_work // k)
        for sc in scenarios:
            dist = goal_distances(sc.grid.free, sc.goals)  # once per instance, outside the timing
            for order, w in weights.items():
                start = time.perf_counter()
                r = lacam_search(
                    sc.grid.free,
                    sc.goals,
                    sc.starts,
                    rng=0,
                    node_limit=args.node_limit,
                    weights=w,
                    anytime=extra is not None,
                    extra_nodes=extra,
                    dist=dist,
                )
                runs[order].append((r.solved, r.cost, r.length, r.nodes, 1000 * (time.perf_counter() - start)))
        both = [i for i in range(len(scenarios)) if all(runs[o][i][0] for o in args.orders)]
        print(f"\n{k} agents, {len(scenarios)} instances, {len(both)} solved by every order")
        print(f"| order | solved | sum of loss | makespan | nodes | ms / plan | vs {args.orders[0]} |")
        print("|---|---|---|---|---|---|---|")
        base = runs[args.orders[0]]
        for order in args.orders:
            rows = runs[order]
            mean = [np.mean([rows[i][c] for i in both]) if both else float("nan") for c in (1, 2, 3, 4)]
            ratio = [rows[i][1] / base[i][1] - 1 for i in both if base[i][1] > 0]
            print(
                f"| {order} | {sum(r[0] for r in rows)}/{len(rows)} | {mean[0]:.1f} | {mean[1]:.1f} | "
                f"{mean[2]:.0f} | {mean[3]:.1f} | {interval(ratio) if order != args.orders[0] else '-'} |"
            )


if __name__ == "__main__":
    main()

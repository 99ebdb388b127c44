"""Search iterations per second with the network in the loop (hybrid.mcts.guidance), next to subgoal_mamcts_plus.

    python benchmarks/guided_iterations.py --agents 16 --iterations 200 --decisions 10 --leaf-batch 1 8 16 32

The shipped checkpoint (an untrained PolicyValueNet without it; the weights change the tree, not the
cost of a forward pass) on cooperative-16x16 scenario 0; every preset plays the same `--decisions` steps of one episode after one warm-up decision
(numba compilation, torch start-up). Prints a Markdown table for docs/guidance.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
import torch

import envs
import hybrid
from policies.network import PolicyValueNet, load_checkpoint
from policies.shipped import shipped_checkpoint


def time_preset(
    name: str, scenario, iterations: int, decisions: int, net, leaf_batch: int | None = None
) -> tuple[float, float, float]:
    """(iterations/s, ms per decision, evaluator calls per iteration) over `decisions` steps after a warm-up."""
    extra = {} if name not in hybrid.NETWORK_PRESETS else {"net": net, "leaf_batch": leaf_batch}
    planner = hybrid.make_planner(name, iterations=iterations, seed=0, **extra)
    calls = [0]
    if extra:
        net.register_forward_hook(lambda *_: calls.__setitem__(0, calls[0] + 1))
    env = envs.MAPFEnv(scenario)
    env.reset(seed=0)
    env.step(planner.act(env))  # warm-up
    calls[0] = 0
    seconds, done = 0.0, 0
    for _ in range(decisions):
        start = time.perf_counter()
        actions = planner.act(env)
        seconds += time.perf_counter() - start
        done += planner.last_result.iterations
        _, _, terminated, truncated, _ = env.step(actions)
        if terminated or truncated:
            break
    net._forward_hooks.clear()
    return done / seconds, seconds / decisions * 1e3, calls[0] / max(done, 1)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, default=16, help="agents (the first k of the scenario)")
    parser.add_argument("--iterations", type=int, default=200, help="search iterations per decision")
    parser.add_argument("--decisions", type=int, default=10, help="timed decisions")
    parser.add_argument(
        "--leaf-batch",
        type=int,
        nargs="+",
        default=[1, 8, 16, 32],
        help="leaf_batch values to time for the network presets",
    )
    args = parser.parse_args(argv)
    scenario = envs.load_suite("cooperative-16x16")[0].first(args.agents)
    path = shipped_checkpoint()
    net = PolicyValueNet(seed=0) if path is None else load_checkpoint(path)
    print(
        f"# {args.agents} agents, cooperative-16x16 scenario 0, {args.iterations} iterations/decision, "
        f"{args.decisions} decisions; {time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} CPUs, "
        f"torch {torch.__version__}, forward passes on 1 thread (NetworkEvaluator default)\n"
    )
    print("| preset | leaf_batch | iterations/s | ms/iteration | ms/decision | forward passes/iteration |")
    print("|---|---|---|---|---|---|")
    rate, ms, calls = time_preset("subgoal_mamcts_plus", scenario, args.iterations, args.decisions, net)
    print(f"| subgoal_mamcts_plus | - | {rate:,.0f} | {1e3 / rate:.3f} | {ms:.1f} | {calls:.2f} |")
    for name in ("nn_prior_mamcts", "guided_mamcts", "nn_rollout_mamcts"):
        for batch in args.leaf_batch:
            rate, ms, calls = time_preset(name, scenario, args.iterations, args.decisions, net, batch)
            print(f"| {name} | {batch} | {rate:,.0f} | {1e3 / rate:.3f} | {ms:.1f} | {calls:.3f} |")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()

"""Milliseconds per decision (one `act(env)` call for all agents) of the tree-free policies.

    python benchmarks/policy_time.py                      # 16 agents, 16x16, density 0.3, 64 decisions
    python benchmarks/policy_time.py --agents 8 --on-target nothing

Each policy first acts once on a throwaway env (that call compiles or loads the numba cache and is not
timed); then the decisions of `--steps` env steps are timed, playing POGEMA scenarios of seeds
`--seed`, `--seed + 1`, ... one after another when an episode ends early. Prints mean and p95.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import envs
import policies

POLICIES = {"random": policies.RandomPolicy, "astar": policies.AStarPolicy, "pibt": policies.PIBTPolicy}


def time_policy(make_policy, args: argparse.Namespace) -> tuple[np.ndarray, float]:
    """Per-decision seconds over `args.steps` env steps, and the mean number of active agents."""

    def new_env(seed: int) -> envs.MAPFEnv:
        sc = envs.pogema_scenario(size=args.size, density=args.density, num_agents=args.agents, seed=seed)
        env = envs.MAPFEnv(sc, on_target=args.on_target, max_episode_steps=args.steps)
        env.reset(seed=seed)
        return env

    warm = new_env(args.seed)
    make_policy(seed=0).act(warm)  # compiles (or loads the cache): not timed
    policy = make_policy(seed=0)
    times, active = [], []
    seed = args.seed
    env = new_env(seed)
    while len(times) < args.steps:
        active.append(int(env.state.active.sum()))
        start = time.perf_counter()
        actions = policy.act(env)
        times.append(time.perf_counter() - start)
        _, _, terminated, truncated, _ = env.step(actions)
        if terminated or truncated:
            seed += 1
            env = new_env(seed)
    return np.array(times), float(np.mean(active))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=16, help="agents per scenario (default 16)")
    parser.add_argument("--size", type=int, default=16, help="map side (default 16)")
    parser.add_argument("--density", type=float, default=0.3, help="obstacle density (default 0.3)")
    parser.add_argument("--steps", type=int, default=64, help="decisions to time (default 64, one episode's K_max)")
    parser.add_argument("--seed", type=int, default=0, help="first scenario seed (default 0)")
    parser.add_argument(
        "--on-target",
        default="finish",
        choices=["finish", "nothing"],
        help="the env's on_target rule (default finish: finished agents leave)",
    )
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=list(POLICIES))
    args = parser.parse_args(argv)
    print(
        f"{args.agents} agents, {args.size}x{args.size}, density {args.density:g}, on_target={args.on_target}, "
        f"{args.steps} decisions"
    )
    print(f"{'policy':8s} {'mean ms':>8s} {'p95 ms':>8s} {'max ms':>8s} {'mean active':>12s}")
    for name in args.policies:
        seconds, active = time_policy(POLICIES[name], args)
        ms = seconds * 1e3
        print(f"{name:8s} {ms.mean():8.3f} {np.percentile(ms, 95):8.3f} {ms.max():8.3f} {active:12.1f}")


if __name__ == "__main__":
    main()

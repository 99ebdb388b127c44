"""Milliseconds per decision (one `act(env)` call for all agents) of the tree-free policies, and microseconds
per simulated joint step of the search's compiled default policies (what a rollout pays).

    python benchmarks/policy_time.py                      # 16 agents, 16x16, density 0.3, 64 decisions
    python benchmarks/policy_time.py --agents 8 --on-target nothing

Each policy first acts once on a throwaway env (that call compiles or loads the numba cache and is not
timed); then the decisions of `--steps` env steps are timed, playing POGEMA scenarios of seeds
`--seed`, `--seed + 1`, ... one after another when an episode ends early. Prints mean and p95.

The second table times `hybrid.mcts.rollouts.rollout_value` itself (no Python per step): `--rollouts` rollouts
of up to `--steps` joint steps from the start of each of the same scenarios, per policy code ("random",
"astar_subgoal", "pibt", "linear" and "linear_pibt" with the shipped weights), as microseconds per simulated joint step
(the step's transition included) and as a multiple of PIBT's.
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


def time_rollouts(args: argparse.Namespace) -> dict[str, float]:
    """Microseconds per simulated joint step of each compiled default policy (module docstring)."""
    from envs.core import make_workspace
    from envs.grid_tables import goal_distances
    from hybrid.mcts.config import SearchConfig
    from hybrid.mcts.rollouts import POLICIES as CODES
    from hybrid.mcts.rollouts import make_policy_scratch, rollout_value
    from hybrid.mcts.sim import make_sim_world, sim_state
    from policies.subgoals import init_subgoals

    out: dict[str, float] = {}
    for name, code in CODES.items():
        config = SearchConfig(rollout_policy=name)
        total_time, total_steps = 0.0, 0
        for k in range(4):
            sc = envs.pogema_scenario(size=args.size, density=args.density, num_agents=args.agents, seed=args.seed + k)
            world = envs.MAPFEnv(sc, on_target=args.on_target, max_episode_steps=args.steps).world
            n, (rows, cols) = world.num_agents, world.free.shape
            dist = goal_distances(world.free, world.goals)
            sim_world = make_sim_world(world.free, world.goals, dist)
            params = config.params(world)
            ws, ps = make_workspace(rows, cols, n), make_policy_scratch(rows, cols, n, None, config.linear_weights())
            positions = np.ascontiguousarray(sc.starts, dtype=np.int64)
            subgoals = np.zeros((n, 2), dtype=np.int64)
            init_subgoals(sim_world.subgoal_cells, positions, subgoals)
            start = sim_state(positions, np.ones(n, dtype=bool), subgoals, 0)
            scratch = sim_state(positions, np.ones(n, dtype=bool), subgoals, 0)
            buffers = np.zeros(n, np.int64), np.zeros(n, np.bool_), np.zeros(n, np.bool_), np.zeros(2, np.int64)
            rng = envs.random.new_rng(k)
            rollout_value(code, sim_world, params, start, args.steps, rng, ws, ps, scratch, *buffers)  # compile
            buffers[3][:] = 0
            tick = time.perf_counter()
            for _ in range(args.rollouts // 4):
                rollout_value(code, sim_world, params, start, args.steps, rng, ws, ps, scratch, *buffers)
            total_time += time.perf_counter() - tick
            total_steps += int(buffers[3][0])
        out[name] = total_time / max(total_steps, 1) * 1e6
    return out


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
    parser.add_argument("--rollouts", type=int, default=400, help="compiled rollouts timed per policy (default 400)")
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
    per_step = time_rollouts(args)
    print(f"\ncompiled rollouts, {args.rollouts} of up to {args.steps} steps per policy")
    print(f"{'policy':14s} {'us per step':>12s} {'x pibt':>8s}")
    for name, us in per_step.items():
        print(f"{name:14s} {us:12.2f} {us / per_step['pibt']:8.2f}")


if __name__ == "__main__":
    main()

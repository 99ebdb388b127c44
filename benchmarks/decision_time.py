"""Milliseconds per decision of every MCTS preset (and of A* and PIBT), iterations per second, and how a
decision's time compares with the raw cost of the simulator steps it made.

    python benchmarks/decision_time.py                     # cooperative-16x16 scenario 0, 16 agents, 1000 it.
    python benchmarks/decision_time.py --scenarios 0 1 2 --iterations 1000 --presets subgoal_mamcts
    python benchmarks/decision_time.py --presets --no-baselines --scenarios 0 1 2 --path-rounds 5  # paths only

The last table times `act(observation)` (the env's MAPF observation, how `mapf-hybrid eval` drives every
agent) against `act(env)` for PIBT and `subgoal_mamcts_plus`, in interleaved rounds of the same episodes.

Each planner first acts once on a throwaway env (that call compiles or loads the numba cache and is not
timed, and the garbage it leaves is collected); then whole episodes (64 steps at most) of the given scenarios are played and every `act(env)`
is timed. Printed per planner:

- ms/decision: mean over all decisions, and of the first decision (step 0: the longest rollouts for
  the presets that simulate to the episode's end), and the 95th percentile;
- iterations/s: search iterations done over the time spent searching;
- sim steps/decision: simulator joint steps per decision (tree walks, fill steps and rollouts);
- overhead: a decision's time divided by (its simulator steps x the raw cost of one step), the raw
  cost being `envs.core.step_agents` on the same scenario with uniformly random actions in a tight
  compiled loop (10-step runs from the start state). 1.0 would mean the search costs nothing but the
  simulator; the default policies' draws, the tree and Python make up the rest.
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import time

import numpy as np
from numba import njit

import envs
import hybrid
import policies
from envs.core import make_workspace, step_agents
from envs.random import new_rng, random_below


@njit(cache=False)
def _raw_steps(free, goals, starts, runs, depth, collision, rng, ws, positions, active, actions, arrived):
    """`runs` x `depth` joint steps of uniformly random actions from `starts` (positions reset every run)."""
    n = starts.shape[0]
    for _ in range(runs):
        for i in range(n):
            positions[i, 0] = starts[i, 0]
            positions[i, 1] = starts[i, 1]
            active[i] = True
        for _ in range(depth):
            for i in range(n):
                actions[i] = random_below(rng, 5)
            step_agents(free, goals, positions, active, actions, collision, 0, rng, ws, arrived)


def raw_step_seconds(env: envs.MAPFEnv, runs: int = 20000, depth: int = 10) -> float:
    """Seconds per joint step of the bare simulator on `env`'s scenario (best of three)."""
    world, n = env.world, env.num_agents
    starts = np.ascontiguousarray(env.scenario.starts, dtype=np.int64)
    args = (world.free, world.goals, starts)
    scratch = (
        new_rng(0),
        make_workspace(*world.free.shape, n),
        np.zeros((n, 2), np.int64),
        np.zeros(n, np.bool_),
        np.zeros(n, np.int64),
        np.zeros(n, np.bool_),
    )
    _raw_steps(*args, 1, depth, world.collision, *scratch)
    best = np.inf
    for _ in range(3):
        start = time.perf_counter()
        _raw_steps(*args, runs, depth, world.collision, *scratch)
        best = min(best, (time.perf_counter() - start) / (runs * depth))
    return best


def time_agent(agent, scenarios: list[envs.Scenario], observations: bool = False, kind: str | None = None) -> dict:
    """Play every scenario once with `agent`; per-decision seconds and, for planners, iterations and sim steps.

    `observations`: the agent acts from the env's MAPF observation (`act(obs)`), else from the env
    (`act(env)`); `kind`: the env's observation type (default: "MAPF" with observations, else "default").
    """
    kind = kind or ("MAPF" if observations else "default")
    warm = envs.MAPFEnv(scenarios[0], observation_type=kind)
    obs, _ = warm.reset(seed=123)
    agent.act(obs if observations else warm)
    gc.collect()  # compiling leaves garbage behind; do not let its collection land in a timed decision
    seconds, iterations, sim_steps = [], [], []
    for k, sc in enumerate(scenarios):
        env = envs.MAPFEnv(sc, observation_type=kind)
        obs, _ = env.reset(seed=k)
        agent.reset()
        while True:
            source = obs if observations else env
            start = time.perf_counter()
            actions = agent.act(source)
            seconds.append(time.perf_counter() - start)
            result = getattr(agent, "last_result", None)
            if result is not None:
                iterations.append(result.iterations)
                sim_steps.append(result.sim_steps)
            obs, _, terminated, truncated, _ = env.step(actions)
            if terminated or truncated:
                break
    return {"seconds": np.array(seconds), "iterations": np.array(iterations), "sim_steps": np.array(sim_steps)}


PATHS = {  # column -> (act from the observation, the env's observation type)
    "act(env), default env": (False, "default"),
    "act(env), MAPF env": (False, "MAPF"),
    "act(obs), MAPF env": (True, "MAPF"),
}


def compare_paths(names: list[str], iterations: int, scenarios: list[envs.Scenario], rounds: int) -> None:
    """Mean decision time from the observation (`act(obs)`) against `act(env)`, interleaved round by round.

    `act(env)` is timed in an env of each observation type, since producing the MAPF observation between
    decisions (not timed) leaves the caches colder for the next decision whichever way the agent reads."""
    print(f"\n# act(observation) against act(env): medians of {rounds} interleaved rounds, the same episodes")
    print(
        f"| agent | {' | '.join(f'ms/decision {c}' for c in PATHS)} | obs / env (default env) | obs / env (MAPF env) |"
    )
    print("|---" * (len(PATHS) + 3) + "|")
    for name in names:
        spec = f"{name}:iterations={iterations}" if name in hybrid.PRESETS else name
        means: dict[str, list[float]] = {column: [] for column in PATHS}
        for _ in range(rounds):
            for column, (observations, kind) in PATHS.items():
                agent = hybrid.make_agent(spec, seed=0)
                means[column].append(time_agent(agent, scenarios, observations, kind)["seconds"].mean())
        ms = {column: float(np.median(values)) * 1e3 for column, values in means.items()}
        obs = np.array(means["act(obs), MAPF env"])
        ratios = [float(np.median(obs / np.array(means[c]))) for c in ("act(env), default env", "act(env), MAPF env")]
        print(f"| {name} | {' | '.join(f'{v:.4f}' for v in ms.values())} | {ratios[0]:.3f} | {ratios[1]:.3f} |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", default="cooperative-16x16", help="benchmark suite (default cooperative-16x16)")
    parser.add_argument("--scenarios", type=int, nargs="+", default=[0], help="scenario indices in the suite")
    parser.add_argument("--agents", type=int, default=16, help="agents per scenario (the first k)")
    parser.add_argument("--iterations", type=int, default=1000, help="search iterations per decision")
    parser.add_argument(
        "--presets",
        nargs="*",
        default=[n for n in hybrid.PRESETS if n not in hybrid.NETWORK_PRESETS],
        help="MCTS presets to time (the network-guided ones need a checkpoint: see docs/guidance.md)",
    )
    parser.add_argument("--no-baselines", action="store_true", help="skip A* and PIBT")
    parser.add_argument(
        "--path-rounds", type=int, default=7, help="rounds of act(obs) against act(env) (0: skip that table)"
    )
    parser.add_argument(
        "--path-agents", nargs="+", default=["pibt", "subgoal_mamcts_plus"], help="agents timed both ways"
    )
    args = parser.parse_args(argv)

    suite = envs.load_suite(args.suite)
    scenarios = [suite[i].first(args.agents) for i in args.scenarios]
    env = envs.MAPFEnv(scenarios[0])
    env.reset(seed=0)
    raw = raw_step_seconds(env)
    print(
        f"# decision time, {args.agents} agents, {args.suite} scenarios {args.scenarios}, "
        f"{args.iterations} iterations; {time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs"
    )
    print(f"# raw simulator step (envs.core.step_agents, random actions): {raw * 1e6:.3f} us per joint step\n")
    print("| planner | ms/decision (mean) | first | p95 | iterations/s | sim steps/decision | overhead |")
    print("|---|---|---|---|---|---|---|")
    for name in args.presets:
        stats = time_agent(hybrid.make_planner(name, iterations=args.iterations, seed=0), scenarios)
        sec, its, steps = stats["seconds"], stats["iterations"], stats["sim_steps"]
        overhead = float(np.mean(sec / np.maximum(steps * raw, 1e-12)))
        print(
            f"| {name} | {sec.mean() * 1e3:.1f} | {sec[0] * 1e3:.1f} | {np.percentile(sec, 95) * 1e3:.1f} | "
            f"{its.sum() / sec.sum():,.0f} | {steps.mean():,.0f} | {overhead:.2f} |"
        )
    if not args.no_baselines:
        for name, make in (("astar", policies.AStarPolicy), ("pibt", policies.PIBTPolicy)):
            sec = time_agent(make(seed=0), scenarios)["seconds"]
            print(
                f"| {name} | {sec.mean() * 1e3:.3f} | {sec[0] * 1e3:.3f} | {np.percentile(sec, 95) * 1e3:.3f} "
                f"| - | - | - |"
            )
    if args.path_rounds > 0:
        compare_paths(args.path_agents, args.iterations, scenarios, args.path_rounds)


if __name__ == "__main__":
    main()

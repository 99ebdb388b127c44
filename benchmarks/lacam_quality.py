"""Episodes of LaCAM and PIBT on POGEMA's random maps: CSR, ISR, sum of costs, makespan and seconds per episode.

    python benchmarks/lacam_quality.py                              # 32x32, density 0.2, 64 agents, seeds 0..9
    python benchmarks/lacam_quality.py --all-rules --agents 128     # every collision rule and on-target mode

Each scenario is `envs.pogema_scenario(size=, density=, num_agents=, seed=s)` for s in 0..--seeds-1, played in
`envs.MAPFEnv` (env seed 0) by `policies.LaCAMPolicy(seed=0)` and `policies.PIBTPolicy(seed=0)` built for the
env's rules (default: soft collisions, on_target "nothing", 256 steps: POGEMA's classic MAPF). Every episode is
checked with `envs.validate`. The first LaCAM episode compiles or loads the numba cache first (not counted).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import envs
import policies
from envs.validate import validate_episode

ALL_RULES = [
    ("soft", "nothing"),
    ("soft", "finish"),
    ("priority", "nothing"),
    ("random_priority", "nothing"),
    ("random_priority", "finish"),
]


def play(sc: envs.Scenario, agent, rules: envs.EnvSettings) -> tuple[dict, float]:
    env = envs.MAPFEnv(sc, **rules.env_kwargs())
    env.reset(seed=0)
    positions, active = [], []
    start = time.perf_counter()
    while True:
        *_, terminated, truncated, info = env.step(agent.act(env))
        positions.append(info["positions"])
        active.append(info["active"])
        if terminated or truncated:
            seconds = time.perf_counter() - start
            validate_episode(sc.grid.free, sc.goals, sc.starts, positions, active, env.world.on_target)
            return info["metrics"], seconds


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=32, help="map side (default 32)")
    parser.add_argument("--density", type=float, default=0.2, help="obstacle density (default 0.2)")
    parser.add_argument("--agents", type=int, default=64, help="agents (default 64)")
    parser.add_argument("--seeds", type=int, default=10, help="scenario seeds 0..N-1 (default 10)")
    parser.add_argument("--steps", type=int, default=256, help="max episode steps (default 256)")
    parser.add_argument("--collision", default="soft", help="collision rule (default soft)")
    parser.add_argument("--on-target", default="nothing", help="on-target mode (default nothing)")
    parser.add_argument("--all-rules", action="store_true", help="every rule pair of ALL_RULES instead")
    args = parser.parse_args(argv)
    warm = envs.pogema_scenario(size=8, density=0.2, num_agents=4, seed=0)
    policies.lacam_search(warm.grid.free, warm.goals, warm.starts)  # compiles or loads: not timed
    pairs = ALL_RULES if args.all_rules else [(args.collision, args.on_target)]
    print(f"{args.size}x{args.size}, density {args.density:g}, {args.agents} agents, seeds 0..{args.seeds - 1}")
    print(f"{'rules':>24s} {'algo':>6s} {'CSR':>5s} {'ISR':>6s} {'SoC':>8s} {'makespan':>8s} {'s/episode':>9s}")
    for collision, on_target in pairs:
        rules = envs.EnvSettings(collision=collision, on_target=on_target, max_episode_steps=args.steps)
        for name, make in (("lacam", policies.LaCAMPolicy), ("pibt", policies.PIBTPolicy)):
            rows = []
            for seed in range(args.seeds):
                sc = envs.pogema_scenario(size=args.size, density=args.density, num_agents=args.agents, seed=seed)
                metrics, seconds = play(sc, make(seed=0, settings=rules), rules)
                rows.append([metrics["CSR"], metrics["ISR"], metrics["SoC"], metrics["makespan"], seconds])
            m = np.mean(rows, axis=0)
            label = f"{collision}/{on_target}"
            print(f"{label:>24s} {name:>6s} {m[0]:5.2f} {m[1]:6.3f} {m[2]:8.1f} {m[3]:8.1f} {m[4]:9.3f}", flush=True)


if __name__ == "__main__":
    main()

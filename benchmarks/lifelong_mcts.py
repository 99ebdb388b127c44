"""`lifelong_mamcts` against its rollout policy `pibt` in lifelong MAPF: throughput per instance, the paired
difference with a 95% interval, and ms per step, both agents in the same run (docs/lifelong.md).

    python benchmarks/lifelong_mcts.py                       # the tuning set, small: 4 random maps, 64 steps
    python benchmarks/lifelong_mcts.py --full                # the tuning set: 20 random maps + 4 warehouses
    python benchmarks/lifelong_mcts.py --held-out            # the benchmark's sets, untuned (first 8 of each)
    python benchmarks/lifelong_mcts.py --timing              # ms per step at 256 agents
    python benchmarks/lifelong_mcts.py --spec lifelong_mamcts:iterations=32,horizon=8

The tuning set (the only instances anything was tuned on): `MAPFEnv.from_pogema(size=20, density=0.3,
num_agents=64, seed=s, collision_system="soft", on_target="restart", max_episode_steps=256, obs_radius=5)` for
seeds 20000..20019, and a generated warehouse (`envs.generators.warehouse.warehouse_grid(30, 44, aisle=2,
margin=2)`, 128 agents, POGEMA's placement and goal draws, seeds 20000..20003). The held-out set: the first
instances of `pogema-lifelong-random` and `-mazes` at 64 agents and `-warehouse` at 192, with their own rules
(mazes: 128 steps). Agents act from the MAPF observation; the first decision of each agent (numba's compile or
cache load) is made on a throwaway episode first, so ms per step is the search's own time.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Iterator

import numpy as np

import envs
import hybrid
from envs.generators.warehouse import warehouse_grid

PIBT = "pibt"
DEFAULT_SPEC = "lifelong_mamcts"
T95 = {1: 12.71, 2: 4.30, 3: 3.18, 4: 2.78, 5: 2.57, 6: 2.45, 7: 2.36, 8: 2.31, 9: 2.26, 10: 2.23, 15: 2.13, 19: 2.09}

EnvMaker = Callable[[], envs.MAPFEnv]


def random_instance(seed: int, agents: int = 64, steps: int = 256, size: int = 20) -> EnvMaker:
    """The tuning set's random map (POGEMA's own generator and placement for this seed)."""
    return lambda: envs.MAPFEnv.from_pogema(
        size=size, density=0.3, num_agents=agents, seed=seed, collision_system="soft", on_target="restart",
        max_episode_steps=steps, obs_radius=5, observation_type="MAPF",
    )  # fmt: skip


def warehouse_instance(seed: int, agents: int = 128, steps: int = 256, rows: int = 30, cols: int = 44) -> EnvMaker:
    """The tuning set's generated warehouse (goal-only pick faces, start-only aisles)."""
    text = warehouse_grid(rows, cols, aisle=2, margin=2).to_string()
    return lambda: envs.MAPFEnv.from_pogema(
        map=text, num_agents=agents, seed=seed, collision_system="soft", on_target="restart",
        max_episode_steps=steps, obs_radius=5, observation_type="MAPF",
    )  # fmt: skip


def suite_instances(count: int) -> Iterator[tuple[str, EnvMaker]]:
    """The held-out set: the first `count` instances of the benchmark's random, mazes and warehouse sets."""
    for name, agents in (
        ("pogema-lifelong-random", 64),
        ("pogema-lifelong-mazes", 64),
        ("pogema-lifelong-warehouse", 192),
    ):
        suite = envs.load_suite(name)
        for m in range(min(count, len(suite))):
            scenario = suite.instance(m, agents)
            yield (
                f"{name}/{m:03d}@{agents}",
                lambda sc=scenario, s=suite.settings: envs.MAPFEnv(sc, observation_type="MAPF", **s.env_kwargs()),
            )


def play(spec: str, make_env: EnvMaker, seed: int, steps: int | None = None) -> tuple[float, float, int]:
    """(throughput, ms per step, steps) of agent `spec` on one episode; a throwaway first decision is untimed."""
    env = make_env()
    agent = hybrid.make_agent(spec, seed=seed, settings=env.settings)
    obs, _ = env.reset(seed=seed)
    agent.act(obs)  # compile or load the numba cache
    agent.reset()
    obs, _ = env.reset(seed=seed)
    spent, taken, arrivals, done = 0.0, 0, 0, False
    while not done and (steps is None or taken < steps):
        start = time.perf_counter()
        action = agent.act(obs)
        spent += time.perf_counter() - start
        obs, _, terminated, truncated, info = env.step(action)
        arrivals += int(info["arrivals"])
        taken += 1
        done = terminated or truncated
    limit = env.settings.max_episode_steps if done else taken
    return arrivals / limit, 1000.0 * spent / max(taken, 1), taken


def interval(values: list[float]) -> tuple[float, float]:
    """Mean and half-width of its 95% t-interval."""
    x = np.asarray(values, dtype=float)
    if x.size < 2:
        return float(x.mean()), math.nan
    t = T95.get(x.size - 1, T95[max(k for k in T95 if k <= x.size - 1)])
    return float(x.mean()), float(t * x.std(ddof=1) / math.sqrt(x.size))


def compare(instances: list[tuple[str, EnvMaker]], spec: str, steps: int | None) -> None:
    """Print per instance and per group the throughput of pibt and `spec`, the paired difference and ms/step."""
    groups: dict[str, list[tuple[float, float, float, float]]] = {}
    print(f"{'instance':44s} {'pibt':>7s} {'search':>7s} {'diff':>7s} {'pibt ms':>8s} {'search ms':>9s}", flush=True)
    for label, make_env in instances:
        base, base_ms, _ = play(PIBT, make_env, 0, steps)
        ours, ours_ms, _ = play(spec, make_env, 0, steps)
        print(f"{label:44s} {base:7.3f} {ours:7.3f} {ours - base:+7.3f} {base_ms:8.2f} {ours_ms:9.2f}", flush=True)
        groups.setdefault(label.split("/")[0], []).append((base, ours, base_ms, ours_ms))
    print(f"\n{spec}")
    for group, rows in groups.items():
        b, o, bm, om = (list(col) for col in zip(*rows))
        (mb, hb), (mo, ho), (md, hd) = interval(b), interval(o), interval([y - x for x, y in zip(b, o)])
        wins = sum(y > x for x, y in zip(b, o))
        print(
            f"{group}: n={len(b)} pibt {mb:.3f} ± {hb:.3f}, search {mo:.3f} ± {ho:.3f}, paired diff {md:+.3f} ± "
            f"{hd:.3f} ({wins}/{len(b)} better); ms/step pibt {np.mean(bm):.2f}, search {np.mean(om):.2f}"
        )


def timing(spec: str, steps: int) -> None:
    """ms per step at 256 agents: a 64x64 random map and a 64x64 generated warehouse."""
    cases = [
        ("random-64x64@256", random_instance(0, agents=256, size=64)),
        ("warehouse-64x64@256", warehouse_instance(0, agents=256, rows=64, cols=64)),
    ]
    for label, make_env in cases:
        for name in (PIBT, spec):
            thr, ms, taken = play(name, make_env, 0, steps)
            print(f"{label:22s} {name:40s} {ms:8.2f} ms/step over {taken} steps (throughput so far {thr:.3f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", default=DEFAULT_SPEC, help="the lifelong_mamcts spec to compare with pibt")
    parser.add_argument("--full", action="store_true", help="the whole tuning set, whole episodes")
    parser.add_argument("--held-out", type=int, nargs="?", const=8, default=None, metavar="N",
                        help="the benchmark's sets, first N instances each (default 8)")  # fmt: skip
    parser.add_argument("--timing", action="store_true", help="ms per step at 256 agents")
    parser.add_argument("--steps", type=int, default=None, help="stop each episode after this many steps")
    args = parser.parse_args()
    if args.timing:
        timing(args.spec, args.steps or 32)
        return
    if args.held_out is not None:
        compare(list(suite_instances(args.held_out)), args.spec, args.steps)
        return
    if args.full:
        instances = [(f"tune-random/{s}", random_instance(s)) for s in range(20000, 20020)]
        instances += [(f"tune-warehouse/{s}", warehouse_instance(s)) for s in range(20000, 20004)]
        compare(instances, args.spec, args.steps)
    else:
        compare([(f"tune-random/{s}", random_instance(s)) for s in range(20000, 20004)], args.spec, args.steps or 64)


if __name__ == "__main__":
    main()

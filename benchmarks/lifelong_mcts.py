"""`lifelong_mamcts` against its rollout policy `pibt` in lifelong MAPF: throughput per instance, the paired
difference with a 95% interval, and ms per step, both agents in the same run (docs/lifelong.md).

    python benchmarks/lifelong_mcts.py                       # the tuning set, small: 4 random maps, 64 steps
    python benchmarks/lifelong_mcts.py --full                # the tuning set: 20 random maps + 4 warehouses
    python benchmarks/lifelong_mcts.py --held-out            # the benchmark's sets, untuned (first 8 of each)
    python benchmarks/lifelong_mcts.py --timing              # ms per step at 256 agents
    python benchmarks/lifelong_mcts.py --spec lifelong_mamcts:iterations=32,horizon=8
    python benchmarks/lifelong_mcts.py --table results/lifelong-table-mcts   # pair lifelong_table.py's records
    python benchmarks/lifelong_mcts.py --tune tune-puzzle --count 12         # one of the second round's sets

The tuning set (the only instances anything was tuned on): `MAPFEnv.from_pogema(size=20, density=0.3,
num_agents=64, seed=s, collision_system="soft", on_target="restart", max_episode_steps=256, obs_radius=5)` for
seeds 20000..20019, and a generated warehouse (`envs.generators.warehouse.warehouse_grid(30, 44, aisle=2,
margin=2)`, 128 agents, POGEMA's placement and goal draws, seeds 20000..20003). The held-out set: the first
instances of `pogema-lifelong-random` and `-mazes` at 64 agents and `-warehouse` at 192, with their own rules
(mazes: 128 steps). Agents act from the MAPF observation; the first decision of each agent (numba's compile or
cache load) is made on a throwaway episode first, so ms per step is the search's own time.

The second round (boosts, 2026-12-23) was tuned on `--tune SET` (seeds 20000 + i, i < count): `tune-puzzle`
(tight 5x5 maps drawn by `tight_puzzle_text`, 2 + i % 3 agents), `tune-random` (20x20, density 0.3, 8 / 16 /
32 / 64 agents by i % 4), `tune-warehouse` (the 30x44 warehouse, 64 / 128 / 96 agents, 128 steps) and
`tune-big` (64x64, density 0.3, 64 / 128 / 256 agents, 128 steps).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

import envs
import hybrid
from envs.generators.warehouse import warehouse_grid

PIBT = "pibt"
DEFAULT_SPEC = "lifelong_mamcts"
T95 = {1: 12.71, 2: 4.30, 3: 3.18, 4: 2.78, 5: 2.57, 6: 2.45, 7: 2.36, 8: 2.31, 9: 2.26, 10: 2.23, 15: 2.13, 19: 2.09,
       20: 2.09, 25: 2.06, 30: 2.04}  # fmt: skip

EnvMaker = Callable[[], envs.MAPFEnv]
TUNING_SETS = ("tune-puzzle", "tune-random", "tune-warehouse", "tune-big")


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


def tight_puzzle_text(seed: int) -> str:
    """A tight 5x5 map (ours, not the benchmark's): 40% walls at random, redrawn until the open cells (at least
    11) are connected, 1 or 2 of them are junctions and no 2x2 block is open, so agents meet head-on in
    corridors and pass only at the junctions: where PIBT's equal, rising priorities jam for good."""
    rng = np.random.default_rng(seed)
    steps = ((1, 0), (-1, 0), (0, 1), (0, -1))
    while True:
        free = rng.random((5, 5)) >= 0.4
        cells = [(int(r), int(c)) for r, c in np.argwhere(free)]
        degree = {(r, c): sum(0 <= r + dr < 5 and 0 <= c + dc < 5 and bool(free[r + dr, c + dc]) for dr, dc in steps)
                  for r, c in cells}  # fmt: skip
        if len(cells) < 11 or not 1 <= sum(d >= 3 for d in degree.values()) <= 2:
            continue
        if any(free[r : r + 2, c : c + 2].all() for r in range(4) for c in range(4)):
            continue
        seen, stack = {cells[0]}, [cells[0]]
        while stack:
            r, c = stack.pop()
            for dr, dc in steps:
                if (r + dr, c + dc) in degree and (r + dr, c + dc) not in seen:
                    seen.add((r + dr, c + dc))
                    stack.append((r + dr, c + dc))
        if len(seen) == len(cells):
            return "\n".join("".join("." if x else "#" for x in row) for row in free)


def tuning_instances(name: str, count: int) -> list[tuple[str, EnvMaker]]:
    """The second round's tuning sets (module docstring), seeds 20000 + i."""
    out: list[tuple[str, EnvMaker]] = []
    for i in range(count):
        seed = 20000 + i
        if name == "tune-puzzle":
            text, agents = tight_puzzle_text(seed), 2 + i % 3
            make: EnvMaker = lambda t=text, k=agents, s=seed: envs.MAPFEnv.from_pogema(  # noqa: E731
                map=t, num_agents=k, seed=s, collision_system="soft", on_target="restart", max_episode_steps=256,
                obs_radius=5, observation_type="MAPF",
            )  # fmt: skip
        elif name == "tune-random":
            agents = (8, 16, 32, 64)[i % 4]
            make = random_instance(seed, agents=agents)
        elif name == "tune-warehouse":
            agents = (64, 128, 96)[i % 3]
            make = warehouse_instance(seed, agents=agents, steps=128)
        else:
            agents = (64, 128, 256)[i % 3]
            make = random_instance(seed, agents=agents, steps=128, size=64)
        out.append((f"{name}/{seed}@{agents}", make))
    return out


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
    known = int(getattr(agent, "future_goals_needed", 0))  # future_goals=true: the observation carries them
    if known:
        env = envs.MAPFEnv(env.scenario, settings=env.settings, observation_type="MAPF", future_goals=known)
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


def paired_table(folder: Path, spec: str) -> list[str]:
    """Markdown rows pairing `pibt` with `spec` per set and agent count from `benchmarks/lifelong_table.py`'s
    OUT/<set>.jsonl records: both means, the paired difference (95% t-intervals), wins, ms per step."""
    lines = [
        "| set | agents | instances | pibt | lifelong_mamcts | paired difference | better / worse | ms/step pibt / ours |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for path in sorted(folder.glob("*.jsonl")):
        records = {}
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn last line
            records[r["algo"], r["index"], r["agents"]] = r
        for k in sorted({k for (_, _, k) in records}):
            pairs = [(records[PIBT, m, k], records[spec, m, k]) for (a, m, kk) in sorted(records)
                     if a == PIBT and kk == k and (spec, m, k) in records]  # fmt: skip
            if not pairs:
                continue
            b = [x["avg_throughput"] for x, _ in pairs]
            o = [y["avg_throughput"] for _, y in pairs]
            (mb, hb), (mo, ho), (md, hd) = interval(b), interval(o), interval([y - x for x, y in zip(b, o)])
            wins, losses = sum(y > x for x, y in zip(b, o)), sum(y < x for x, y in zip(b, o))
            ms = (np.mean([x["ms_per_step"] for x, _ in pairs]), np.mean([y["ms_per_step"] for _, y in pairs]))
            lines.append(
                f"| {path.stem} | {k} | {len(pairs)} | {mb:.3f} ± {hb:.3f} | {mo:.3f} ± {ho:.3f} | {md:+.3f} ± {hd:.3f}"
                f" | {wins} / {losses} | {ms[0]:.1f} / {ms[1]:.1f} |"
            )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", default=DEFAULT_SPEC, help="the lifelong_mamcts spec to compare with pibt")
    parser.add_argument("--full", action="store_true", help="the whole tuning set, whole episodes")
    parser.add_argument("--held-out", type=int, nargs="?", const=8, default=None, metavar="N",
                        help="the benchmark's sets, first N instances each (default 8)")  # fmt: skip
    parser.add_argument("--timing", action="store_true", help="ms per step at 256 agents")
    parser.add_argument("--steps", type=int, default=None, help="stop each episode after this many steps")
    parser.add_argument("--tune", choices=TUNING_SETS, help="one of the second round's tuning sets")
    parser.add_argument("--count", type=int, default=12, help="instances of --tune (default 12)")
    parser.add_argument("--table", type=Path, metavar="DIR", help="pair the records lifelong_table.py wrote to DIR")
    args = parser.parse_args()
    if args.table is not None:
        if not args.table.is_dir():
            parser.exit(2, f"lifelong_mcts.py: --table {args.table} is not a folder of lifelong_table.py records\n")
        print("\n".join(paired_table(args.table, args.spec)))
        return
    if args.tune is not None:
        compare(tuning_instances(args.tune, args.count), args.spec, args.steps)
        return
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

"""Throughput of `windowed` against `pibt` on lifelong MAPF, with and without known future goals.

    python benchmarks/lifelong_windowed.py              # small: 2 tuning random maps, 64 steps
    python benchmarks/lifelong_windowed.py --full       # tuning sets (8 each) and the benchmark's (untuned)
    python benchmarks/lifelong_windowed.py --sets tune-shelves --agents 96 --count 8 --windowed window=16,iterations=40

Tuning sets (what the defaults were tuned on; generated here, never the benchmark's): `tune-random`,
`MAPFEnv.from_pogema(size=20, density=0.3, num_agents=64, seed=10000 + i, ...)`; `tune-maze`, labmaze 21x21 mazes
(seed 10000 + i), 64 agents, 128 steps; `tune-warehouse`, a generated 33x46 shelf map, 192 agents; `tune-shelves`,
33x46 warehouses whose pattern is drawn from the seed (`warehouse_variant`), 192 agents; `tune-puzzle`, tight 5x5
maps (`puzzle_text`), 2-4 agents; `tune-big`, random 64x64 maps (density 0.3), 256 agents. `--agents` overrides a
set's agent count. Benchmark sets (held out, run once untuned): the first instances of `pogema-lifelong-random` /
`-mazes` at 64 agents and `-warehouse` at 192, beside the recorded RHCR and Follower on the same instances. Prints
mean throughput (arrivals per step, POGEMA's avg_throughput) with 95% t-intervals over instances and ms per step
(same run); each `--windowed OPTIONS` (e.g. `window=16,iterations=40`) adds a windowed agent built with them, and
then the paired difference of every windowed agent from the first one (same instances).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from envs import MAPFEnv, load_suite
from envs.settings import EnvSettings
from policies import PIBTPolicy, WindowedPolicy

SOFT: dict = {"collision_system": "soft", "on_target": "restart", "obs_radius": 5}
AGENTS: dict[str, Callable[[EnvSettings], object]] = {
    "pibt": lambda s: PIBTPolicy(seed=0, settings=s),
    "windowed": lambda s: WindowedPolicy(seed=0, settings=s),
    "windowed+FG": lambda s: WindowedPolicy(seed=0, settings=s, future_goals=True),
}


def warehouse_text(rows: int = 33, cols: int = 46) -> str:
    """A warehouse-like map: 2 x 8 shelf blocks in a grid of one-cell aisles, an open border of 3 cells."""
    grid = np.zeros((rows, cols), dtype=bool)
    for r in range(3, rows - 3, 3):
        for c in range(3, cols - 3, 9):
            grid[r : r + 2, c : min(c + 8, cols - 3)] = True
    return "\n".join("".join("#" if x else "." for x in row) for row in grid)


def shelf_text(rows: int, cols: int, shelf_rows: int, shelf_cols: int, row_gap: int, col_gap: int, side: int) -> str:
    """A shelf map: blocks of shelf_rows x shelf_cols shelves ('#') with pick faces ('$', goals only) on their long
    sides, `row_gap` free rows between block rows (faces included), `col_gap` free columns between blocks, `side`
    free columns (starts, '@') on each side; the rest are aisles ('@')."""
    text = np.full((rows, cols), "@")
    period_r, period_c = shelf_rows + row_gap, shelf_cols + col_gap
    for r in range(2, rows - shelf_rows - 1, period_r):
        for c in range(side, cols - side - shelf_cols + 1, period_c):
            text[r : r + shelf_rows, c : c + shelf_cols] = "#"
            text[r - 1, c : c + shelf_cols] = "$"
            text[r + shelf_rows, c : c + shelf_cols] = "$"
    return "\n".join("".join(line) for line in text)


def warehouse_variant(seed: int, num_agents: int, steps: int = 256) -> MAPFEnv:
    """A generated warehouse of the benchmark's size (33x46), its pattern drawn from `seed` (`shelf_text`: shelves
    1-2 rows x 6-12 columns, 2-3 free rows and 1-3 free columns between blocks, 2-8 free columns on each side), or
    one of `envs.generators.warehouse_grid`'s (1 seed in 4: shelves 1-2 x 6-10, aisles 2-3, margin 2-4); POGEMA's
    placement and goal draws from `seed`."""
    from envs import Grid, Scenario, pogema_scenario
    from envs.generators import warehouse_grid

    rng = np.random.default_rng(seed)
    if seed % 4 == 3:
        shape = dict(shelf_rows=int(rng.integers(1, 3)), shelf_cols=int(rng.integers(6, 11)),
                     aisle=int(rng.integers(2, 4)), margin=int(rng.integers(2, 5)))  # fmt: skip
        grid = warehouse_grid(33, 46, **shape)
    else:
        text = shelf_text(33, 46, int(rng.integers(1, 3)), int(rng.integers(6, 13)), int(rng.integers(2, 4)),
                          int(rng.integers(1, 4)), int(rng.integers(2, 9)))  # fmt: skip
        grid = Grid.from_string(text, name=f"shelves-{seed}")
    sc = pogema_scenario(grid=grid, num_agents=num_agents, seed=seed)
    sc = Scenario(sc.grid, sc.starts, sc.goals, sc.name, goal_seed=seed)
    return MAPFEnv(
        sc, settings=EnvSettings(collision="soft", on_target="restart", max_episode_steps=steps, obs_radius=5)
    )


def puzzle_text(seed: int) -> str:
    """A tight 5x5 map like the benchmark's puzzles (drawn here, never theirs): walls at random (30%), redrawn
    until the open cells (at least 14) are connected and 1 to 3 of them are junctions (3 or more open
    neighbours), so agents meet in corridors and dead ends but can always pass each other somewhere."""
    rng = np.random.default_rng(seed)
    steps = ((1, 0), (-1, 0), (0, 1), (0, -1))
    while True:
        free = rng.random((5, 5)) >= 0.3
        cells = [tuple(int(x) for x in c) for c in np.argwhere(free)]
        degree = {c: sum(0 <= c[0] + dr < 5 and 0 <= c[1] + dc < 5 and free[c[0] + dr, c[1] + dc] for dr, dc in steps)
                  for c in cells}  # fmt: skip
        if len(cells) < 14 or not 1 <= sum(d >= 3 for d in degree.values()) <= 3:
            continue
        seen, stack = {cells[0]}, [cells[0]]
        while stack:
            r, c = stack.pop()
            for dr, dc in steps:
                q = (r + dr, c + dc)
                if q in degree and q not in seen:
                    seen.add(q)
                    stack.append(q)
        if len(seen) == len(cells):
            return "\n".join("".join("." if x else "#" for x in row) for row in free)


def tuning_envs(name: str, count: int, steps: int | None, agents: int | None = None) -> Iterator[MAPFEnv]:
    """The first `count` instances of tuning set `name` (`agents` overrides its agent count)."""
    for i in range(count):
        seed = 10000 + i
        if name == "tune-shelves":
            yield warehouse_variant(seed, agents or 192, steps or 256)
        elif name == "tune-puzzle":
            text = puzzle_text(seed)
            yield MAPFEnv.from_pogema(
                map=text, num_agents=agents or 2 + i % 3, seed=seed, max_episode_steps=steps or 256, **SOFT
            )
        elif name == "tune-big":
            yield MAPFEnv.from_pogema(
                size=64, density=0.3, num_agents=agents or 256, seed=seed, max_episode_steps=steps or 256, **SOFT
            )
        elif name == "tune-random":
            yield MAPFEnv.from_pogema(
                size=20, density=0.3, num_agents=agents or 64, seed=seed, max_episode_steps=steps or 256, **SOFT
            )
        elif name == "tune-maze":
            from envs.generators.labmaze_maps import labmaze_grid

            text = labmaze_grid(seed, width=21, height=21).to_string()
            yield MAPFEnv.from_pogema(
                map=text, num_agents=agents or 64, seed=seed, max_episode_steps=steps or 128, **SOFT
            )
        else:
            text = warehouse_text()
            yield MAPFEnv.from_pogema(
                map=text, num_agents=agents or 192, seed=seed, max_episode_steps=steps or 256, **SOFT
            )


BENCH = {"bench-random": ("pogema-lifelong-random", 64), "bench-mazes": ("pogema-lifelong-mazes", 64)}
BENCH["bench-warehouse"] = ("pogema-lifelong-warehouse", 192)


def bench_envs(name: str, count: int, steps: int | None, agents: int | None = None) -> Iterator[MAPFEnv]:
    """The first `count` instances of benchmark set `name` at its agent count (or `agents`)."""
    suite_name, default = BENCH[name]
    agents = agents or default
    suite = load_suite(suite_name)
    settings = suite.settings if steps is None else EnvSettings(**{**vars(suite.settings), "max_episode_steps": steps})
    for i in range(min(count, len(suite))):
        yield MAPFEnv(suite.instance(i, agents), settings=settings)


def play(agent: Any, env: MAPFEnv) -> tuple[float, float]:
    """(avg_throughput, ms per step) of one episode."""
    env.reset(seed=0)
    agent.reset()
    arrivals, spent = 0, 0.0
    for _ in range(env.max_episode_steps):
        t0 = time.perf_counter()
        actions = agent.act(env)
        spent += time.perf_counter() - t0
        _, _, terminated, truncated, info = env.step(actions)
        arrivals += info["arrivals"]
        if terminated or truncated:
            break
    return arrivals / env.max_episode_steps, 1000 * spent / env.max_episode_steps


def interval(values: list[float]) -> str:
    """mean ± the half-width of its 95% t-interval."""
    x = np.asarray(values, dtype=float)
    if len(x) < 2:
        return f"{x.mean():.2f}"
    try:
        from scipy.stats import t

        q = float(t.ppf(0.975, len(x) - 1))
    except ImportError:
        q = 1.96
    return f"{x.mean():.2f} ± {q * x.std(ddof=1) / np.sqrt(len(x)):.2f}"


def recorded(name: str, count: int, algorithm: str, agents: int) -> str:
    """The recorded `algorithm`'s mean ± interval on the first `count` instances of benchmark set `name`."""
    from envs.suites.pogema_lifelong import recorded_lifelong_results

    suite_name = BENCH[name][0]
    results = recorded_lifelong_results(suite_name, algorithm)
    values = [results[(i, agents)].avg_throughput for i in range(count) if (i, agents) in results]
    return interval(values) if values else "-"


def parse_options(text: str) -> dict[str, Any]:
    """`window=16,iterations=40,future_goals=true` -> WindowedPolicy keyword arguments (ints, floats, booleans)."""
    out: dict[str, Any] = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"bad windowed option {item!r}: write KEY=VALUE[,KEY=VALUE...]")
        low = value.lower()
        out[key] = low == "true" if low in ("true", "false") else float(value) if "." in value else int(value)
    return out


def paired(scores: dict[str, list[float]], labels: list[str]) -> str:
    """'label: mean difference ± 95% half-width' of each label from the first, over the same instances."""
    base = np.asarray(scores[labels[0]])
    parts = []
    for label in labels[1:]:
        diff = np.asarray(scores[label]) - base
        parts.append(f"{label} - {labels[0]}: " + interval(list(diff)))
    return "; ".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="tuning sets and benchmark sets, full episodes")
    parser.add_argument("--sets", default=None, help="comma-separated sets (tune-random, tune-maze, tune-warehouse, "
                        "tune-shelves, tune-puzzle, tune-big, bench-random, bench-mazes, bench-warehouse)")  # fmt: skip
    parser.add_argument("--count", type=int, default=None, help="instances per set")
    parser.add_argument("--steps", type=int, default=None, help="episode length (default: the set's)")
    parser.add_argument("--agents", type=int, default=None, help="agents per instance (default: the set's)")
    parser.add_argument("--windowed", nargs="*", default=[], metavar="OPTIONS",
                        help="extra windowed agents, each KEY=VALUE[,KEY=VALUE...] (WindowedPolicy options)")  # fmt: skip
    args = parser.parse_args(argv)
    sets = args.sets or ("tune-random,tune-maze,tune-warehouse," + ",".join(BENCH) if args.full else "tune-random")
    count = args.count or (8 if args.full else 2)
    steps = args.steps if (args.steps or args.full) else 64
    known = {"tune-random", "tune-maze", "tune-warehouse", "tune-shelves", "tune-puzzle", "tune-big", *BENCH}
    chosen = [s for s in sets.split(",") if s]
    bad = not chosen or any(s not in known for s in chosen) or count < 1 or (steps is not None and steps < 1)
    try:
        extra = {f"windowed:{text}": parse_options(text) for text in args.windowed}
    except ValueError as error:
        print(f"usage: {error}", file=sys.stderr)
        return 2
    if bad or (args.agents is not None and args.agents < 1):
        print(f"usage: --sets from {sorted(known)}, --count >= 1, --steps >= 1, --agents >= 1", file=sys.stderr)
        return 2
    agents = dict(AGENTS)
    for label, options in extra.items():
        agents[label] = lambda s, o=options: WindowedPolicy(seed=0, settings=s, **o)
    print("| set | instances | agents | steps | " + " | ".join(agents) + " | ms/step " + " / ".join(agents)
          + " | RHCR | Follower |")  # fmt: skip
    print("|---" * (7 + len(agents)) + "|")
    for name in chosen:
        envs_ = list((tuning_envs if name.startswith("tune") else bench_envs)(name, count, steps, args.agents))
        scores: dict[str, list[float]] = {a: [] for a in agents}
        times: dict[str, list[float]] = {a: [] for a in agents}
        for env in envs_:
            for label, make in agents.items():
                score, ms = play(make(env.settings), env)
                scores[label].append(score)
                times[label].append(ms)
        env0 = envs_[0]
        n = env0.world.num_agents
        rec = [recorded(name, len(envs_), a, n) for a in ("RHCR", "Follower")] if name in BENCH else ["-", "-"]
        cells = [interval(scores[a]) for a in agents]
        ms_text = " / ".join(f"{np.mean(times[a]):.1f}" for a in agents)
        print(f"| {name} | {len(envs_)} | {n} | {env0.max_episode_steps} | " + " | ".join(cells)
              + f" | {ms_text} | {rec[0]} | {rec[1]} |", flush=True)  # fmt: skip
        if extra:
            print(f"paired ({name}): " + paired(scores, [a for a in agents if a.startswith("windowed")]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

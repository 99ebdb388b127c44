"""Lifelong throughput of `decentralized_policy` on generated scenarios, by option (e.g. its sampling temperature),
beside `decentralized_greedy` and centralized `pibt` on the same episodes: what its defaults are chosen on.

    python benchmarks/local_policy_tuning.py                                   # 12 scenarios, temperatures 0.5-3
    python benchmarks/local_policy_tuning.py --count 24 --options temperature=1 temperature=2 --workers 2
    python benchmarks/local_policy_tuning.py --checkpoint runs/local-v2/step_000040000

Scenarios: `train.local_episodes.Sampler`'s (the data set's kind: random maps and mazes of 17-21 cells, 8-64
agents, lifelong rules, 256 / 128 steps) with scenario seeds from --seed (default 30,000,000: clear of the
evaluation suites and of the training data's 1,000,000-10,999,999 and the DAgger rounds' 200,000,000 on), never
the benchmark's instances. Prints per algorithm the mean avg_throughput with a 95% t-interval, and the mean
paired difference from the first decentralized_policy option (same episodes).
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hybrid.eval.intervals import t_interval  # noqa: E402
from train.local_episodes import Sampler, episode_settings  # noqa: E402


def play(task: tuple[str, int, str | None]) -> tuple[str, int, float]:
    """(algorithm spec, scenario seed, checkpoint) -> (spec, seed, avg_throughput)."""
    import numpy as np

    from hybrid.eval.agents import make_agent
    from hybrid.eval.tasks import run_episode

    spec, seed, checkpoint = task
    episode = Sampler().draw(np.random.default_rng(seed), seed)
    settings = episode_settings("lifelong", episode.kind, 5)
    scenario = episode.scenario()
    options: dict[str, Any] = (
        {"checkpoint": checkpoint} if checkpoint and spec.startswith("decentralized_policy") else {}
    )
    agent = make_agent(spec, seed=0, settings=settings, **options)
    return spec, seed, float(run_episode(scenario, agent, settings, 0).metrics["avg_throughput"])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=12, help="scenarios")
    parser.add_argument("--seed", type=int, default=30_000_000, help="the first scenario seed")
    parser.add_argument(
        "--options", nargs="+", default=["temperature=0.5", "temperature=1", "temperature=2", "temperature=3"],
        help="decentralized_policy options to compare, one spec each",
    )  # fmt: skip
    parser.add_argument("--checkpoint", default=None, help="a decentralized_policy checkpoint (default: shipped)")
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    from envs.suites import check_training_seeds

    seeds = list(range(args.seed, args.seed + args.count))
    check_training_seeds(seeds)
    specs = [f"decentralized_policy:{o}" for o in args.options] + ["decentralized_greedy", "pibt"]
    tasks = [(spec, s, args.checkpoint) for spec in specs for s in seeds]
    if args.workers > 1:
        with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
            results = pool.map(play, tasks)
    else:
        results = [play(t) for t in tasks]
    by = {(spec, s): v for spec, s, v in results}
    first = specs[0]
    print(f"# decentralized_policy tuning: {args.count} generated lifelong scenarios (seeds {seeds[0]}..{seeds[-1]})")
    print("| algorithm | avg_throughput | paired difference from " + first + " |\n|---|---|---|")
    for spec in specs:
        values = [by[(spec, s)] for s in seeds]
        diffs = [by[(spec, s)] - by[(first, s)] for s in seeds]
        level, change = t_interval(values), t_interval(diffs)
        print(f"| {spec} | {level.mean:.3f} ± {level.half:.3f} | {change.mean:+.3f} ± {change.half:.3f} |")


if __name__ == "__main__":
    main()

"""How far the recorded LaCAM's sum of costs is from the lower bound, per POGEMA benchmark set and agent count.

    python benchmarks/soc_lower_bound.py [--sets pogema-random ...]

Issue 13 asks for a sum of costs at least 10% below the recorded LaCAM's where both solve. No plan can
cost less than the sum of the agents' shortest-path lengths (POGEMA counts at least 1 per agent), so on an
instance where the recorded SoC is below `bound / 0.9` that target is impossible for any planner. For
every solved recorded instance this prints, per set and count: the instances, the recorded SoC over the
bound (median and largest), the share of instances where the target is impossible, and the largest cut
any planner could make in the mean SoC (to the bound everywhere). Nothing is played; it takes about 20 s.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from envs.generators import shortest_path_lengths
from envs.suites import load_suite
from envs.suites.pogema_benchmark import SUITE_NAMES, recorded_results

TARGET_CUT = 0.10


def bound_rows(name: str, algorithm: str = "LaCAM") -> list[tuple[int, int, float, float, float, float]]:
    """(agents, instances, median SoC/bound, largest SoC/bound, share impossible, largest mean cut) per count."""
    suite = load_suite(name)
    lengths: dict[int, np.ndarray] = {}
    pairs: dict[int, list[tuple[int, int]]] = defaultdict(list)
    for (m, k), result in recorded_results(name, algorithm).items():
        if result.CSR != 1.0:
            continue
        if m not in lengths:
            lengths[m] = shortest_path_lengths(suite[m])
        pairs[k].append((result.SoC, int(np.maximum(lengths[m][:k], 1).sum())))
    rows = []
    for k in sorted(pairs):
        soc, bound = (np.array(v, dtype=float) for v in zip(*pairs[k], strict=True))
        ratio = soc / bound
        impossible = float(np.mean((1.0 - TARGET_CUT) * soc < bound))
        rows.append(
            (k, len(soc), float(np.median(ratio)), float(ratio.max()), impossible, 1.0 - bound.sum() / soc.sum())
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=list(SUITE_NAMES), choices=SUITE_NAMES)
    parser.add_argument("--algorithm", default="LaCAM", choices=("LaCAM", "SCRIMP"))
    args = parser.parse_args(argv)
    print(
        f"| set | agents | solved by recorded {args.algorithm} | SoC / bound: median | largest "
        f"| target (-{TARGET_CUT:.0%}) impossible on | best possible cut of the mean SoC |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name in args.sets:
        for k, n, median, largest, impossible, cut in bound_rows(name, args.algorithm):
            print(f"| {name} | {k} | {n} | {median:.3f} | {largest:.3f} | {impossible:.0%} | {cut:.1%} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Paired comparison of two algorithms on the same episodes: is B better than A, and by how much?

Two `mapf-hybrid eval` runs of different algorithms on the same suite, maps, agent counts and seeds play
the same scenarios with the same start draws, so most of the spread between maps cancels in the
per-episode difference B - A. Per (suite, agent count): the episodes both algorithms played (matched
on suite, map, agents, episode seed and env settings), each metric's mean for A and B, and the mean
difference with Student's t 95% interval over the pairs (`hybrid.eval.report.t_interval`). An interval
wholly above 0 says B is better on that metric; one that holds 0 says the runs cannot tell them apart.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hybrid.eval.evaluate import EvaluationError, read_episodes
from hybrid.eval.lifelong import is_lifelong
from hybrid.eval.report import METRICS, Interval, t_interval

PAIR_KEY = ("suite", "map", "agents", "seed", "collision", "on_target", "max_steps")
LIFELONG_COMPARED = ("avg_throughput", "arrivals")  # what a lifelong (on_target "restart") comparison shows


@dataclass(frozen=True)
class PairedCell:
    """One (suite, agent count): `pairs` matched episodes, per metric A's and B's means and B - A."""

    suite: str
    agents: int
    pairs: int
    mean_a: Mapping[str, float]
    mean_b: Mapping[str, float]
    difference: Mapping[str, Interval]


def read_folders(folders: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The episode records of `mapf-hybrid eval --out` folders (episodes.jsonl, or episodes.jsonl.gz as
    kept under archive/), all folders together."""
    records: list[dict[str, Any]] = []
    for folder in map(Path, folders):
        logs = [path for path in (folder / "episodes.jsonl", folder / "episodes.jsonl.gz") if path.is_file()]
        if not logs:
            raise EvaluationError(f"{folder} holds no episodes.jsonl or episodes.jsonl.gz")
        records.extend(read_episodes(logs[0]))
    return records


def paired_cells(records: Iterable[Mapping[str, Any]], algo_a: str, algo_b: str) -> list[PairedCell]:
    """The paired comparison of `algo_b` against `algo_a` (their `eval --algos` labels), one cell per
    (suite, agent count) in which both played matching episodes. Raises EvaluationError when an algorithm
    played no episode, when a record is repeated, or when no episode of A has a match in B."""
    if algo_a == algo_b:
        raise EvaluationError(f"compare needs two different algorithms, got {algo_a!r} twice")
    played: dict[str, dict[tuple, Mapping[str, Any]]] = {algo_a: {}, algo_b: {}}
    for record in records:
        by_key = played.get(record["algo"])
        if by_key is None:
            continue
        key = tuple(record.get(k) for k in PAIR_KEY)
        if key in by_key:
            raise EvaluationError(f"episode {dict(zip(PAIR_KEY, key))} of {record['algo']!r} appears twice")
        by_key[key] = record
    for algo, by_key in played.items():
        if not by_key:
            raise EvaluationError(f"no episode of {algo!r} in the records")
    common = sorted(set(played[algo_a]) & set(played[algo_b]), key=lambda k: (k[0], k[2], k[1], k[3]))
    if not common:
        raise EvaluationError(
            f"{algo_a!r} and {algo_b!r} played no episode in common (same suite, map, agents, seed and env settings)"
        )
    cells = []
    groups: dict[tuple[str, int], list[tuple]] = {}
    for key in common:
        groups.setdefault((key[0], key[2]), []).append(key)
    for (suite, agents), keys in groups.items():
        metrics = LIFELONG_COMPARED if is_lifelong(keys[0][PAIR_KEY.index("on_target")]) else METRICS
        a = {m: np.array([played[algo_a][k][m] for k in keys], dtype=float) for m in metrics}
        b = {m: np.array([played[algo_b][k][m] for k in keys], dtype=float) for m in metrics}
        cells.append(
            PairedCell(
                suite=suite,
                agents=int(agents),
                pairs=len(keys),
                mean_a={m: float(a[m].mean()) for m in metrics},
                mean_b={m: float(b[m].mean()) for m in metrics},
                difference={m: t_interval(b[m] - a[m]) for m in metrics},
            )
        )
    if len({tuple(c.mean_a) for c in cells}) > 1:
        raise EvaluationError("the records mix lifelong (on_target 'restart') and classic episodes: compare each apart")
    return cells


def format_paired(cells: Sequence[PairedCell], algo_a: str, algo_b: str) -> str:
    """A Markdown table: per cell, each metric as `A -> B, B - A [low, high]`."""

    def one(cell: PairedCell, m: str) -> str:
        d = cell.difference[m]
        digits = 1 if m in ("EL", "arrivals") else 3
        bounds = "n/a" if np.isnan(d.low) else f"{d.low:+.{digits}f}, {d.high:+.{digits}f}"
        return f"{cell.mean_a[m]:.{digits}f} -> {cell.mean_b[m]:.{digits}f}, {d.mean:+.{digits}f} [{bounds}]"

    shown = tuple(cells[0].mean_a) if cells else METRICS  # a lifelong comparison: throughput and arrivals
    lines = [
        f"A = {algo_a}",
        f"B = {algo_b}",
        "",
        "| suite | agents | pairs | " + " | ".join(f"{m}: A -> B, B - A [95% CI]" for m in shown) + " |",
        "|---|---|---|" + "---|" * len(shown),
    ]
    lines += [f"| {c.suite} | {c.agents} | {c.pairs} | " + " | ".join(one(c, m) for m in shown) + " |" for c in cells]
    return "\n".join(lines)

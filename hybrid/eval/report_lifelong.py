"""The tables of a lifelong-MAPF evaluation (on_target "restart"): throughput instead of CSR, ISR and EL.

Per algorithm and agent count over its episodes (one per map):
- avg_throughput: POGEMA's (all arrivals / max_steps; it divides by the step limit, which a lifelong episode
  always runs), the mean and Student's t 95% interval over the episodes (n - 1 degrees of freedom), cut to
  [0, agents]; shown as `mean ± half-width`; a single episode has none (`± n/a`);
- arrivals: the goals reached in an episode, mean; ms/step: the mean time of `act` per step; n: the episodes.
Beside ours, the POGEMA benchmark's recorded results (`hybrid.eval.lifelong.recorded_results`: RHCR, Follower,
MATS-LP) on exactly the instances we ran (same map, same agent count), marked "(recorded)", with the same
interval; their arrivals are avg_throughput x max_steps. `hybrid.eval.report` calls these for a lifelong report.
"""

from __future__ import annotations

import csv
import io
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from hybrid.eval.intervals import MARKERS, Interval, dodge_offsets, format_interval, md_table, t_interval, timing_rows
from hybrid.eval.lifelong import RecordedResult, is_lifelong

RECORDED = "recorded"  # the mark of the benchmark's rows


@dataclass(frozen=True)
class LifelongCell:
    """One algorithm at one agent count of a lifelong evaluation, over its episodes."""

    algo: str
    agents: int
    episodes: int
    avg_throughput: Interval
    arrivals: float  # means over episodes
    goals_per_agent: float
    throughput: float  # arrivals per step taken (the same as avg_throughput when every episode ran its limit)
    steps: float
    decision_mean: float  # seconds per step, pooled over every step of every episode
    decision_p95: float
    decision_max: float
    wall_time: float  # seconds, summed over episodes


@dataclass(frozen=True)
class RecordedCell:
    """A method the benchmark recorded, at one agent count, over the instances of ours it has (`episodes` of our
    `of`: MATS-LP has only part of some sets)."""

    algo: str
    agents: int
    episodes: int
    of: int
    avg_throughput: Interval
    arrivals: float
    runtime: float  # the benchmark's seconds per episode, mean


def _throughput_interval(values: Sequence[float], agents: int) -> Interval:
    return t_interval(values, within=(0.0, float(agents)))


def summarize_lifelong_cell(algo: str, agents: int, records: Sequence[Mapping[str, Any]]) -> LifelongCell:
    """Aggregate the lifelong records of one (algorithm, agent count)."""
    if not records:
        raise ValueError(f"no episodes for {algo!r} with {agents} agents")
    times = np.concatenate([np.asarray(r["decision_time"]["per_step"], dtype=float) for r in records])

    def mean(key: str) -> float:
        return float(np.mean([float(r.get(key, 0.0)) for r in records]))

    return LifelongCell(
        algo=algo,
        agents=agents,
        episodes=len(records),
        avg_throughput=_throughput_interval([r["avg_throughput"] for r in records], agents),
        arrivals=mean("arrivals"),
        goals_per_agent=mean("goals_per_agent"),
        throughput=mean("throughput"),
        steps=mean("steps"),
        decision_mean=float(times.mean()) if times.size else 0.0,
        decision_p95=float(np.percentile(times, 95)) if times.size else 0.0,
        decision_max=float(times.max()) if times.size else 0.0,
        wall_time=float(sum(r["wall_time"] for r in records)),
    )


def recorded_cells(
    results: Sequence[RecordedResult], instances: Mapping[int, set[int]], max_steps: int
) -> tuple[RecordedCell, ...]:
    """The recorded methods' cells on exactly `instances` (agent count -> the maps we ran with it), in the order
    of `results`' methods, then by agent count; a method with none of our instances at a count has no cell."""
    groups: dict[tuple[str, int], list[RecordedResult]] = {}
    for r in results:
        if r.map in instances.get(r.agents, ()):
            groups.setdefault((r.algorithm, r.agents), []).append(r)
    cells = []
    for (algo, k), rows in sorted(groups.items(), key=lambda item: item[0][1]):
        values = [r.avg_throughput for r in rows]
        cells.append(
            RecordedCell(
                algo=algo,
                agents=k,
                episodes=len(rows),
                of=len(instances[k]),
                avg_throughput=_throughput_interval(values, k),
                arrivals=float(np.mean(values)) * max_steps,
                runtime=float(np.mean([r.runtime for r in rows])),
            )
        )
    return tuple(cells)


# --- formatting ---------------------------------------------------------------------------------


class Report(Protocol):
    """What these tables read of a `hybrid.eval.report.Report` (a lifelong one)."""

    @property
    def suite(self) -> str: ...
    @property
    def algos(self) -> tuple[str, ...]: ...
    @property
    def agents(self) -> tuple[int, ...]: ...
    @property
    def maps(self) -> int: ...
    @property
    def seed(self) -> int: ...
    @property
    def rules(self) -> Mapping[str, Any]: ...
    @property
    def command(self) -> str | None: ...
    @property
    def recorded(self) -> tuple[RecordedCell, ...]: ...
    def lifelong_cell(self, algo: str, agents: int) -> LifelongCell | None: ...


HEADER = ["Agents", "Algorithm", "avg_throughput", "arrivals", "ms/step", "n"]


def _throughput_text(iv: Interval) -> str:
    return format_interval("avg_throughput", iv)


def _rows(report: Report) -> list[list[str]]:
    """One row per (agent count, algorithm), ours first, then the recorded methods' on the same instances."""
    body = []
    for k in report.agents:
        for algo in report.algos:
            c = report.lifelong_cell(algo, k)
            if c is not None:
                ms = f"{c.decision_mean * 1e3:.3g}"
                body.append(
                    [str(k), algo, _throughput_text(c.avg_throughput), f"{c.arrivals:.1f}", ms, str(c.episodes)]
                )
        for r in report.recorded:
            if r.agents == k:
                n = str(r.episodes) if r.episodes == r.of else f"{r.episodes} of {r.of}"
                body.append([str(k), f"{r.algo} ({RECORDED})", _throughput_text(r.avg_throughput),
                             f"{r.arrivals:.1f}", "", n])  # fmt: skip
    return body


def legend(report: Report) -> str:
    rules = report.rules
    steps = rules.get("max_steps")
    text = (
        f"{report.suite}, {report.maps} maps, seed {report.seed} (lifelong MAPF: {rules.get('collision')}, "
        f"on_target={rules.get('on_target')}, {steps} steps). avg_throughput: POGEMA's, all arrivals / {steps} "
        "(max_steps), mean [a Student t 95% interval over the n episodes, kept inside 0..agents]; arrivals: goals "
        "reached per episode, "
        "mean; ms/step: mean decision time (act) per step."
    )
    if report.recorded:
        text += (
            f" '({RECORDED})' rows: the POGEMA benchmark's recorded results of that method on exactly the instances "
            "we ran (same maps and agent counts; 'k of n': it has only k of them)."
        )
    return text


def _aligned(header: list[str], body: list[list[str]]) -> list[str]:
    width = [max(len(r[j]) for r in [header] + body) for j in range(len(header))]

    def line(cells: list[str]) -> str:
        return " | ".join(c.ljust(w) if j < 2 else c.rjust(w) for j, (c, w) in enumerate(zip(cells, width)))

    return [line(header), "-" * len(line(header)), *(line(r) for r in body)]


def format_lifelong_table(report: Report) -> str:
    """The lifelong table as aligned text: one row per agent count and algorithm."""
    lines = _aligned(HEADER, _rows(report))
    return "\n".join(lines) + "\n" + textwrap.fill(legend(report), width=max(100, len(lines[0]))) + "\n"


def lifelong_markdown(report: Report) -> str:
    """The results page of a lifelong evaluation: the command, the throughput table, the decision-time table."""
    parts = [f"# Evaluation: {report.suite} (lifelong MAPF)\n"]
    if report.command:
        parts.append(f"Made with:\n\n```\n{report.command}\n```\n")
    parts.append(legend(report) + "\n")
    parts.append(md_table(HEADER, _rows(report)))
    theader, tbody = timing_rows(report)
    parts.append("\nDecision time per step (mean / 95th percentile of `act`):\n")
    parts.append(md_table(theader, tbody))
    return "\n".join(parts)


CSV_COLUMNS = (
    "suite",
    "algo",
    "source",
    "agents",
    "episodes",
    "avg_throughput_mean",
    "avg_throughput_low",
    "avg_throughput_high",
    "avg_throughput_half",
    "arrivals_mean",
    "goals_per_agent_mean",
    "throughput_per_step_mean",
    "steps_mean",
    "decision_mean_s",
    "decision_p95_s",
    "decision_max_s",
    "wall_time_s",
    "recorded_runtime_s",
)


def lifelong_csv(report: Report) -> str:
    """One row per (algorithm, agent count), source "ours", then the recorded methods' rows, source "recorded"."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for algo in report.algos:
        for k in report.agents:
            c = report.lifelong_cell(algo, k)
            if c is None:
                continue
            t = c.avg_throughput
            writer.writerow(
                [report.suite, algo, "ours", k, c.episodes, t.mean, t.low, t.high, t.half, c.arrivals,
                 c.goals_per_agent, c.throughput, c.steps, c.decision_mean, c.decision_p95, c.decision_max,
                 c.wall_time, ""]
            )  # fmt: skip
    for r in report.recorded:
        t = r.avg_throughput
        writer.writerow(
            [report.suite, r.algo, RECORDED, r.agents, r.episodes, t.mean, t.low, t.high, t.half, r.arrivals,
             "", "", "", "", "", "", "", r.runtime]
        )  # fmt: skip
    return out.getvalue()


def plot_lifelong(report: Report, path: str | Path) -> Path:
    """avg_throughput against agent count, one line per algorithm with 95% CI error bars, and the recorded
    methods dashed with hollow markers (PNG); each line has its own colour, marker and small horizontal shift, so
    equal values do not hide each other; beside it the decision time per step (log scale)."""
    import matplotlib
    from matplotlib.figure import Figure

    path = Path(path)
    fig = Figure(figsize=(11, 4), layout="constrained")
    ax, tax = fig.subplots(1, 2)
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    recorded = list(dict.fromkeys(r.algo for r in report.recorded))
    offsets = dodge_offsets(report.agents, len(report.algos) + len(recorded))
    for i, algo in enumerate(report.algos):
        style = dict(color=colours[i % len(colours)], marker=MARKERS[i % len(MARKERS)])
        cells = [c for c in (report.lifelong_cell(algo, k) for k in report.agents) if c is not None]
        ks = np.array([c.agents for c in cells], dtype=float) + offsets[i]
        _errorbars(ax, ks, [c.avg_throughput for c in cells], label=algo, **style)
        tax.plot(ks, [max(c.decision_mean * 1e3, 1e-3) for c in cells], label=algo, **style)
    for j, algo in enumerate(recorded, start=len(report.algos)):
        style = dict(color=colours[j % len(colours)], marker=MARKERS[j % len(MARKERS)], linestyle="--")
        theirs = [r for r in report.recorded if r.algo == algo]
        ks = np.array([r.agents for r in theirs], dtype=float) + offsets[j]
        _errorbars(ax, ks, [r.avg_throughput for r in theirs], label=f"{algo} ({RECORDED})", markerfacecolor="none",
                   **style)  # fmt: skip
    ax.set_ylabel("avg_throughput (arrivals / max_steps)")
    tax.set_ylabel("decision time per step (ms)")
    tax.set_yscale("log")
    low, high = min(report.agents), max(report.agents)
    margin = float(np.abs(offsets).max(initial=0.0)) + 0.06 * max(high - low, 4)  # the shifted points stay inside
    for a in (ax, tax):
        a.set_xlim(low - margin, high + margin)
        a.set_xlabel("agents")
        a.set_xticks(list(report.agents))
        a.grid(alpha=0.3)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize="small")
    fig.suptitle(f"{report.suite} (lifelong): {report.maps} maps, mean and 95% CI")
    fig.savefig(path, dpi=120)
    return path


def _errorbars(ax: Any, ks: np.ndarray, intervals: Sequence[Interval], **style: Any) -> None:
    mean = np.array([iv.mean for iv in intervals])
    err = np.nan_to_num(np.array([[iv.mean - iv.low for iv in intervals], [iv.high - iv.mean for iv in intervals]]))
    ax.errorbar(ks, mean, yerr=err, capsize=3, **style)


def lifelong_instances(records: Sequence[Mapping[str, Any]]) -> dict[int, set[int]]:
    """Agent count -> the maps the records played with it (the instances recorded rows are matched on)."""
    out: dict[int, set[int]] = {}
    for r in records:
        out.setdefault(int(r["agents"]), set()).add(int(r["map"]))
    return out


def check_one_mode(records: Sequence[Mapping[str, Any]]) -> bool:
    """Whether the records are lifelong (on_target "restart"); a ValueError when they mix lifelong and classic."""
    modes = {is_lifelong(r.get("on_target")) for r in records}
    if len(modes) > 1:
        raise ValueError("cannot report lifelong (on_target 'restart') and classic episodes in one table")
    return modes == {True}

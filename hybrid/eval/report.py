"""Aggregating episode records into the paper's tables: 95% confidence intervals, text, CSV, markdown, PNG.

Per algorithm and agent count over the episodes (one per map); docs/evaluation.md says why these intervals:
- CSR: binary per episode, so the Wilson score interval of the success proportion over the episodes.
- ISR: the share of all the cell's agents that arrived (the mean of the per-episode fractions: every
  episode has the same agent count) and the Wilson score interval at the *effective* number of agents
  (Korn and Graubard's interval for a clustered sample, the episodes the clusters): `p (1 - p) / var`,
  `var` the variance of the mean between episodes (agents of one episode succeed or fail together, so
  they count for less than independent ones), at most the number of agents, times `(z / t_{n-1})^2` for
  the few episodes that estimate `var`; never fewer than the n episodes, and n when they show no spread
  (`rate_interval`). A single episode has no interval (`n/a`).
- The rates' intervals are asymmetric and stay inside [0, 1], so they are shown as `mean [low, high]`.
- EL: the mean and Student's t interval (n - 1 degrees of freedom), cut to [0, max steps], shown
  as `mean ± half-width` (`mean [low, high]` where it was cut); a single episode has no interval
  (`± n/a`), identical values `± 0.00`.
- Decision time: the mean and 95th percentile of the per-step `act` times pooled over the episodes.
With the paper's numbers (`hybrid.eval.paper_tables`), a paper row follows each agent count; a `*` marks a
paper value outside our interval. Lifelong records (on_target "restart") have no CSR, ISR or EL: their tables
(throughput, arrivals, ms per step, the benchmark's recorded methods) are `hybrid.eval.report_lifelong`'s.
"""

from __future__ import annotations

import csv
import io
import math
import textwrap
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hybrid.eval.intervals import CONFIDENCE as CONFIDENCE  # re-exported: the names callers take from here
from hybrid.eval.intervals import MARKERS as MARKERS
from hybrid.eval.intervals import RATES as RATES
from hybrid.eval.intervals import Interval, format_interval, md_table, t_interval, timing_rows
from hybrid.eval.intervals import dodge_offsets as dodge_offsets
from hybrid.eval.intervals import format_seconds as format_seconds
from hybrid.eval.intervals import rate_interval as rate_interval
from hybrid.eval.intervals import wilson_interval as wilson_interval
from hybrid.eval.lifelong import RecordedResult
from hybrid.eval.paper_tables import PAPER_DECISION_SECONDS_16, PaperCell, PaperTable
from hybrid.eval.report_lifelong import (
    LifelongCell,
    RecordedCell,
    check_one_mode,
    format_lifelong_table,
    lifelong_csv,
    lifelong_instances,
    lifelong_markdown,
    plot_lifelong,
    recorded_cells,
    summarize_lifelong_cell,
)

METRICS = ("ISR", "CSR", "EL")

# --- aggregation --------------------------------------------------------------------------------


@dataclass(frozen=True)
class CellSummary:
    """One algorithm at one agent count, over its episodes."""

    algo: str
    agents: int
    episodes: int
    ISR: Interval
    CSR: Interval
    EL: Interval
    makespan: float  # means over episodes
    SoC: float
    steps: float
    decision_mean: float  # seconds per step, pooled over every step of every episode
    decision_p95: float
    decision_max: float
    wall_time: float  # seconds, summed over episodes

    def metric(self, name: str) -> Interval:
        return getattr(self, name)


def summarize_cell(algo: str, agents: int, records: Sequence[Mapping[str, Any]]) -> CellSummary:
    """Aggregate the records of one (algorithm, agent count)."""
    if not records:
        raise ValueError(f"no episodes for {algo!r} with {agents} agents")
    csr = [float(r["CSR"]) for r in records]
    if any(v not in (0.0, 1.0) for v in csr):
        raise ValueError(f"{algo!r}, {agents} agents: CSR must be 0 or 1 per episode")
    times = np.concatenate([np.asarray(r["decision_time"]["per_step"], dtype=float) for r in records])
    return CellSummary(
        algo=algo,
        agents=agents,
        episodes=len(records),
        ISR=rate_interval([r["ISR"] for r in records], agents),
        CSR=wilson_interval(int(sum(csr)), len(csr)),
        EL=t_interval([r["EL"] for r in records], within=(0.0, float(records[0].get("max_steps") or math.inf))),
        makespan=float(np.mean([r["makespan"] for r in records])),
        SoC=float(np.mean([r["SoC"] for r in records])),
        steps=float(np.mean([r["steps"] for r in records])),
        decision_mean=float(times.mean()) if times.size else 0.0,
        decision_p95=float(np.percentile(times, 95)) if times.size else 0.0,
        decision_max=float(times.max()) if times.size else 0.0,
        wall_time=float(sum(r["wall_time"] for r in records)),
    )


@dataclass(frozen=True)
class Report:
    """The tables of one evaluation: cells by (algo, agents), in the given algorithm and agent order."""

    suite: str
    algos: tuple[str, ...]
    agents: tuple[int, ...]
    cells: Mapping[tuple[str, int], Any]  # CellSummary; in a lifelong report LifelongCell (hybrid.eval.report_lifelong)
    maps: int
    seed: int
    rules: Mapping[str, Any]  # collision, on_target, max_steps, as the records hold them
    paper: PaperTable | None = None
    command: str | None = field(default=None, compare=False)
    lifelong: bool = False  # the records are of lifelong MAPF (on_target "restart"): throughput tables
    recorded: tuple[RecordedCell, ...] = ()  # lifelong: the benchmark's recorded methods on the same instances

    def cell(self, algo: str, agents: int) -> CellSummary | None:
        return self.cells.get((algo, agents))

    def lifelong_cell(self, algo: str, agents: int) -> LifelongCell | None:
        return self.cells.get((algo, agents))

    def paper_cell(self, algo: str, agents: int) -> PaperCell | None:
        """The paper's numbers for `algo` (only an exact paper algorithm name, no overrides)."""
        return self.paper.get(algo, agents) if self.paper is not None else None


def build_report(
    records: Iterable[Mapping[str, Any]],
    *,
    suite: str | None = None,
    maps: int | None = None,
    seed: int = 0,
    paper: PaperTable | None = None,
    command: str | None = None,
    recorded: Sequence[RecordedResult] = (),
) -> Report:
    """Group `records` by (algo, agents) and summarize; algorithms in first-seen order, agent counts sorted.
    Lifelong records (on_target "restart", never mixed with classic ones) make a throughput report, with the
    `recorded` results (`hybrid.eval.lifelong.recorded_results`) of exactly the instances the records played."""
    records = list(records)
    if not records:
        raise ValueError("no episode records to report")
    lifelong = check_one_mode(records)
    groups: dict[tuple[str, int], list[Mapping[str, Any]]] = {}
    algos: list[str] = []
    for r in records:
        if r["algo"] not in algos:
            algos.append(r["algo"])
        groups.setdefault((r["algo"], int(r["agents"])), []).append(r)
    agents = tuple(sorted({k for _, k in groups}))
    summarize = summarize_lifelong_cell if lifelong else summarize_cell
    cells = {key: summarize(key[0], key[1], rs) for key, rs in groups.items()}
    rules = {k: records[0].get(k) for k in ("collision", "on_target", "max_steps")}
    matched = recorded_cells(recorded, lifelong_instances(records), int(rules["max_steps"] or 1)) if lifelong else ()
    return Report(
        suite=suite or records[0]["suite"],
        algos=tuple(algos),
        agents=agents,
        cells=cells,
        maps=maps if maps is not None else len({r["map"] for r in records}),
        seed=seed,
        rules=rules,
        paper=paper,
        command=command,
        lifelong=lifelong,
        recorded=matched,
    )


# --- formatting ---------------------------------------------------------------------------------


def format_paper_value(metric: str, value: float, ours: Interval | None) -> str:
    """The paper's number as printed, `*` when it lies outside our interval."""
    outside = ours is not None and not math.isnan(ours.low) and not ours.contains(value)
    return f"{float(value)!r}{'*' if outside else ''}"  # repr: the shortest text, as the paper prints it (1.0, 18.8)


def _metric_rows(report: Report) -> tuple[list[str], list[list[str]]]:
    """Header and body of the paper-layout table, one cell list per row (paper rows after ours)."""
    header = ["Agents"] + [m for _ in report.algos for m in METRICS]
    body = []
    for k in report.agents:
        row = [str(k)]
        for algo in report.algos:
            cell = report.cell(algo, k)
            row += [format_interval(m, cell.metric(m)) if cell else "" for m in METRICS]
        body.append(row)
        if report.paper is not None and any(report.paper_cell(a, k) for a in report.algos):
            prow = [f"{k} paper"]
            for algo in report.algos:
                pc, cell = report.paper_cell(algo, k), report.cell(algo, k)
                prow += [
                    format_paper_value(m, getattr(pc, m), cell.metric(m) if cell else None) if pc else ""
                    for m in METRICS
                ]
            body.append(prow)
    return header, body


def _legend(report: Report) -> str:
    rules = report.rules
    text = (
        f"{report.suite}, {report.maps} maps, seed {report.seed} ({rules.get('collision')}, "
        f"on_target={rules.get('on_target')}, {rules.get('max_steps')} steps). 95% intervals: CSR: mean [Wilson, "
        "over episodes]; ISR: mean [Wilson, over the effective number of agents the spread between episodes "
        "gives, at least the episodes]; EL: mean ± Student t half-width ([low, high] where cut at 0 or max steps). "
        "EL: mean arrival step, max steps if not arrived."
    )
    if report.paper is not None:
        text += (
            f" 'paper' rows: Table {report.paper.number} of the paper ({report.paper.text_caption}); "
            "* = outside our interval."
        )
    return text


def format_table(report: Report) -> str:
    """The paper-layout table as aligned text: rows = agent counts, column groups = algorithms (a lifelong report:
    `hybrid.eval.report_lifelong.format_lifelong_table`)."""
    if report.lifelong:
        return format_lifelong_table(report)
    header, body = _metric_rows(report)
    width = [max(len(r[j]) for r in [header] + body) for j in range(len(header))]
    groups = []
    for g, algo in enumerate(report.algos):
        span = sum(width[1 + 3 * g : 4 + 3 * g]) + 2 * 2
        if len(algo) > span:  # a long label (an ablation spec) widens its group's last column
            width[3 + 3 * g] += len(algo) - span
            span = len(algo)
        groups.append(algo.center(span))
    sep = " | "
    lines = [" " * width[0] + sep + sep.join(groups)]

    def line(cells: list[str]) -> str:
        parts = [cells[0].ljust(width[0])]
        for g in range(len(report.algos)):
            parts.append("  ".join(cells[j].rjust(width[j]) for j in range(1 + 3 * g, 4 + 3 * g)))
        return sep.join(parts)

    lines.append(line(header))
    lines.append("-" * len(lines[-1]))
    lines += [line(r) for r in body]
    return "\n".join(lines) + "\n" + textwrap.fill(_legend(report), width=max(100, len(lines[-1]))) + "\n"


def _paper_timing_note(report: Report) -> str | None:
    if report.paper is None:
        return None
    known = [f"{a} {PAPER_DECISION_SECONDS_16[a]:g} s" for a in report.algos if a in PAPER_DECISION_SECONDS_16]
    return ("paper, 16 agents, mean over both suites: " + ", ".join(known)) if known else None


def format_timing_table(report: Report) -> str:
    """Decision time per step (mean / 95th percentile of `act`) by agent count and algorithm."""
    header, body = timing_rows(report)
    width = [max(len(r[j]) for r in [header] + body) for j in range(len(header))]
    lines = ["Decision time per step, mean / p95:"]
    for row in [header] + body:
        lines.append(row[0].ljust(width[0]) + " | " + " | ".join(c.rjust(w) for c, w in zip(row[1:], width[1:])))
    note = _paper_timing_note(report)
    if note:
        lines.append(note)
    return "\n".join(lines) + "\n"


CSV_COLUMNS = (
    "suite",
    "algo",
    "agents",
    "episodes",
    "ISR_mean",
    "ISR_low",
    "ISR_high",
    "ISR_half",
    "CSR_mean",
    "CSR_low",
    "CSR_high",
    "EL_mean",
    "EL_low",
    "EL_high",
    "EL_half",
    "makespan_mean",
    "SoC_mean",
    "steps_mean",
    "decision_mean_s",
    "decision_p95_s",
    "decision_max_s",
    "wall_time_s",
    "paper_ISR",
    "paper_CSR",
    "paper_EL",
)
TIMING_COLUMNS = ("decision_mean_s", "decision_p95_s", "decision_max_s", "wall_time_s")


def to_csv(report: Report) -> str:
    """One row per (algorithm, agent count): every interval bound, means, timings, the paper's numbers (a lifelong
    report: `hybrid.eval.report_lifelong.lifelong_csv`)."""
    if report.lifelong:
        return lifelong_csv(report)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for algo in report.algos:
        for k in report.agents:
            c = report.cell(algo, k)
            if c is None:
                continue
            pc = report.paper_cell(algo, k)
            writer.writerow(
                [
                    report.suite,
                    algo,
                    k,
                    c.episodes,
                    c.ISR.mean,
                    c.ISR.low,
                    c.ISR.high,
                    c.ISR.half,
                    c.CSR.mean,
                    c.CSR.low,
                    c.CSR.high,
                    c.EL.mean,
                    c.EL.low,
                    c.EL.high,
                    c.EL.half,
                    c.makespan,
                    c.SoC,
                    c.steps,
                    c.decision_mean,
                    c.decision_p95,
                    c.decision_max,
                    c.wall_time,
                    *((pc.ISR, pc.CSR, pc.EL) if pc else ("", "", "")),
                ]
            )
    return out.getvalue()


def to_markdown(report: Report) -> str:
    """The results page: the command, the paper-layout table, the decision-time table."""
    if report.lifelong:
        return lifelong_markdown(report)
    header, body = _metric_rows(report)
    header = [header[0]] + [f"{algo} {m}" for algo in report.algos for m in METRICS]
    parts = [f"# Evaluation: {report.suite}\n"]
    if report.command:
        parts.append(f"Made with:\n\n```\n{report.command}\n```\n")
    parts.append(_legend(report) + "\n")
    parts.append(md_table(header, body))
    theader, tbody = timing_rows(report)
    parts.append("\nDecision time per step (mean / 95th percentile of `act`):\n")
    parts.append(md_table(theader, tbody))
    note = _paper_timing_note(report)
    if note:
        parts.append(f"\n{note[0].upper()}{note[1:]}.\n")
    return "\n".join(parts)


def plot(report: Report, path: str | Path) -> Path:
    """ISR, CSR and EL against agent count, one line per algorithm with 95% CI error bars (PNG); each algorithm
    has its own colour and marker and a small horizontal shift, so equal values do not hide each other (a lifelong
    report: throughput, `hybrid.eval.report_lifelong.plot_lifelong`)."""
    if report.lifelong:
        return plot_lifelong(report, path)
    import matplotlib
    from matplotlib.figure import Figure  # no pyplot: no global backend, nothing left open

    path = Path(path)
    fig = Figure(figsize=(13, 4), layout="constrained")
    axes = fig.subplots(1, 3)
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    offsets = dodge_offsets(report.agents, len(report.algos))
    for i, algo in enumerate(report.algos):
        style = dict(color=colours[i % len(colours)], marker=MARKERS[i % len(MARKERS)])
        cells = [c for c in (report.cell(algo, k) for k in report.agents) if c is not None]
        ks = np.array([c.agents for c in cells], dtype=float) + offsets[i]
        for ax, metric in zip(axes, METRICS):
            ivs = [c.metric(metric) for c in cells]
            mean = np.array([iv.mean for iv in ivs])
            err = np.nan_to_num(np.array([[iv.mean - iv.low for iv in ivs], [iv.high - iv.mean for iv in ivs]]))
            ax.errorbar(ks, mean, yerr=err, capsize=3, label=algo, **style)
            paper = [(k + offsets[i], report.paper_cell(algo, k)) for k in (c.agents for c in cells)]
            shown = [(x, getattr(pc, metric)) for x, pc in paper if pc is not None]
            if shown:
                ax.plot(*zip(*shown), linestyle="--", markerfacecolor="none", label=f"{algo} (paper)", **style)
    for ax, metric in zip(axes, METRICS):
        ax.set_xlabel("agents")
        ax.set_ylabel(metric)
        ax.set_xticks(list(report.agents))
        ax.grid(alpha=0.3)
        if metric in ("ISR", "CSR"):
            ax.set_ylim(-0.03, 1.03)
        else:
            ax.set_ylim(0, (report.rules.get("max_steps") or 64) * 1.03)
    axes[0].legend(fontsize="small")
    fig.suptitle(f"{report.suite}: {report.maps} maps, mean and 95% CI")
    fig.savefig(path, dpi=120)
    return path


def write_report(report: Report, out_dir: str | Path) -> dict[str, Path]:
    """Write results.csv, results.md and results.png into `out_dir`; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out_dir / "results.csv", "markdown": out_dir / "results.md", "png": out_dir / "results.png"}
    paths["csv"].write_text(to_csv(report))
    paths["markdown"].write_text(to_markdown(report))
    plot(report, paths["png"])
    return paths

"""The pieces both the classic and the lifelong tables use (`hybrid.eval.report`, `hybrid.eval.report_lifelong`):
95% intervals (Student's t, Wilson, the clustered-sample rate interval; docs/evaluation.md says why each), how
numbers and durations are printed, the markdown table, the decision-time rows and the plot's sideways shift.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

CONFIDENCE = 0.95
RATES = ("ISR", "CSR")  # in [0, 1], with Wilson intervals
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")  # one per algorithm in the plot, so equal values stay apart


# --- confidence intervals -----------------------------------------------------------------------


@dataclass(frozen=True)
class Interval:
    """A mean with a confidence interval [low, high] (NaN bounds when there is too little data)."""

    mean: float
    low: float
    high: float

    @property
    def half(self) -> float:
        """Half the interval's width (the `±` of a symmetric interval)."""
        return (self.high - self.low) / 2

    def contains(self, value: float, tol: float = 1e-9) -> bool:
        return not math.isnan(self.low) and self.low - tol <= value <= self.high + tol


def t_interval(
    values: Sequence[float], confidence: float = CONFIDENCE, within: tuple[float, float] | None = None
) -> Interval:
    """The mean of `values` and Student's t confidence interval (n-1 degrees of freedom), cut to `within`
    (the values' possible range) if given: the mean lies there, so cutting keeps the coverage."""
    from scipy import stats

    x = np.asarray(values, dtype=float)
    if x.size == 0:
        raise ValueError("t_interval needs at least one value")
    mean = float(x.mean())
    if x.size == 1:
        return Interval(mean, math.nan, math.nan)
    sem = float(stats.sem(x))
    if sem == 0.0:
        return Interval(mean, mean, mean)
    half = float(stats.t.ppf((1 + confidence) / 2, x.size - 1)) * sem
    low, high = within if within is not None else (-math.inf, math.inf)
    return Interval(mean, max(low, mean - half), min(high, mean + half))


def _wilson_bounds(p: float, n: float, confidence: float) -> tuple[float, float]:
    """The Wilson score interval of a proportion `p` observed over `n` (possibly fractional) trials."""
    z = NormalDist().inv_cdf((1 + confidence) / 2)
    shrink = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / shrink
    spread = z / shrink * math.sqrt(max(p * (1 - p), 0.0) / n + z * z / (4 * n * n))
    return (0.0 if p <= 0 else max(0.0, centre - spread)), (1.0 if p >= 1 else min(1.0, centre + spread))


def wilson_interval(successes: int, n: int, confidence: float = CONFIDENCE) -> Interval:
    """The success proportion `successes / n` and its Wilson score interval."""
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval needs 0 <= successes <= n and n >= 1, got {successes} of {n}")
    return Interval(successes / n, *_wilson_bounds(successes / n, n, confidence))


def rate_interval(fractions: Sequence[float], units: int, confidence: float = CONFIDENCE) -> Interval:
    """The mean of per-episode `fractions` (each the share of `units` agents that succeeded) and its Wilson
    interval at the effective sample size `p (1 - p) / var` (`var`: the variance of the mean between episodes),
    at most the `len(fractions) * units` agents, times `(z / t_{n-1})^2` since `var` is estimated from n
    episodes (Korn and Graubard, 1998: a proportion from a clustered sample; agents of one episode succeed or
    fail together). Never fewer than the n episodes: a fraction's variance is at most `p (1 - p)`, so the
    Wilson interval over the episodes holds whatever the agents do together; and n when the episodes show no
    spread (all equal: nothing tells independent agents from all-or-nothing ones). Inside [0, 1]; a single
    episode has no interval (NaN bounds)."""
    from scipy import stats

    x = np.asarray(fractions, dtype=float)
    if x.size == 0 or units < 1:
        raise ValueError(f"rate_interval needs at least one fraction and units >= 1, got {x.size} and {units}")
    if not np.all((x >= 0) & (x <= 1)):
        raise ValueError(f"rate_interval needs fractions in [0, 1], got {x[(x < 0) | (x > 1)][0]!r}")
    p = float(x.mean())
    if x.size == 1:
        return Interval(p, math.nan, math.nan)
    var = float(x.var(ddof=1)) / x.size
    effective = float(x.size)
    if var > 0.0:
        level = (1 + confidence) / 2
        few = (NormalDist().inv_cdf(level) / float(stats.t.ppf(level, x.size - 1))) ** 2
        effective = max(effective, min(float(x.size * units), p * (1 - p) / var) * few)
    return Interval(p, *_wilson_bounds(p, effective, confidence))


# --- formatting ---------------------------------------------------------------------------------


def number_text(x: float, digits: int = 2) -> str:
    return "n/a" if math.isnan(x) else f"{x:.{digits}f}"


def format_interval(metric: str, iv: Interval) -> str:
    """`mean [low, high]` for the rates (ISR, CSR) and any interval that is not symmetric about its mean (an EL
    interval cut at 0 or max steps), `mean ± half` for the others; `n/a` for no interval."""
    if math.isnan(iv.low):
        return f"{number_text(iv.mean)} [n/a]" if metric in RATES else f"{number_text(iv.mean)} ± n/a"
    symmetric = math.isclose(iv.high - iv.mean, iv.mean - iv.low, rel_tol=1e-9, abs_tol=1e-12)
    if metric in RATES or not symmetric:
        return f"{number_text(iv.mean)} [{number_text(iv.low)}, {number_text(iv.high)}]"
    return f"{number_text(iv.mean)} ± {number_text(iv.half)}"


def format_seconds(seconds: float) -> str:
    """A duration with a unit that keeps 3 significant figures readable: 850 µs, 12.3 ms, 4.20 s."""
    if seconds < 1e-3:
        return f"{seconds * 1e6:.0f} µs"
    if seconds < 1.0:
        return f"{seconds * 1e3:.3g} ms"
    return f"{seconds:.3g} s"


def md_table(header: list[str], body: list[list[str]]) -> str:
    lines = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---:" if j else ":---" for j in range(len(header))) + "|",
    ]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines) + "\n"


def dodge_offsets(agents: Sequence[int], algorithms: int) -> np.ndarray:
    """The horizontal shift of each algorithm's points in the plot, centred on the true count: 8% of the closest
    gap between agent counts from one algorithm to the next (at most 30% in all), so equal values side by side
    stay visible and every point stays nearer its own count than any other."""
    gaps = np.diff(np.sort(np.unique(np.asarray(agents, dtype=float))))
    gap = float(gaps.min()) if gaps.size else 1.0
    if algorithms < 2:
        return np.zeros(max(algorithms, 0))
    span = min(0.08 * (algorithms - 1), 0.3) * gap
    return np.linspace(-span / 2, span / 2, algorithms)


def timing_rows(report: Any) -> tuple[list[str], list[list[str]]]:
    header = ["Agents"] + list(report.algos)
    body = []
    for k in report.agents:
        row = [str(k)]
        for algo in report.algos:
            cell = report.cell(algo, k)
            row.append(f"{format_seconds(cell.decision_mean)} / {format_seconds(cell.decision_p95)}" if cell else "")
        body.append(row)
    return header, body

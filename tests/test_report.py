"""Aggregation and output: confidence intervals against known values, the paper layout, CSV, markdown, PNG,
and the paper's tables checked against the TeX source."""

from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hybrid.eval import paper_tables, report
from hybrid.eval.report import Interval, build_report, rate_interval, t_interval, wilson_interval

PAPER_TEX = Path(__file__).resolve().parents[2] / "shared" / "paper" / "mcts-mapf-preliminary-results.tex"


def fake_records(algos=("astar", "random"), agents=(4, 8), maps=10, seed=0) -> list[dict]:
    """Deterministic synthetic episode records (astar solves more than random)."""
    rng = np.random.default_rng(seed)
    records = []
    for algo in algos:
        for k in agents:
            for m in range(maps):
                p = 0.9 if algo == "astar" else 0.2
                arrived = rng.random(k) < p
                steps = rng.integers(10, 64, size=k)
                cost = np.where(arrived, steps, 64)
                times = list(rng.random(int(cost.max())) * 1e-3)
                records.append(
                    {
                        "suite": "cooperative-16x16",
                        "map": m,
                        "agents": k,
                        "algo": algo,
                        "seed": m * 1000 + k,
                        "collision": "random_priority",
                        "on_target": "finish",
                        "max_steps": 64,
                        "CSR": float(arrived.all()),
                        "ISR": float(arrived.mean()),
                        "EL": float(cost.mean()),
                        "makespan": int(cost.max()),
                        "SoC": int(cost.sum()),
                        "steps": int(cost.max()),
                        "decision_time": {
                            "mean": float(np.mean(times)),
                            "p95": float(np.percentile(times, 95)),
                            "max": float(np.max(times)),
                            "per_step": times,
                        },
                        "wall_time": float(sum(times)),
                    }
                )
    return records


# --- intervals ----------------------------------------------------------------------------------


def test_wilson_known_values():
    all_ones = wilson_interval(100, 100)
    assert all_ones.mean == 1.0 and all_ones.high == 1.0
    assert all_ones.low == pytest.approx(0.963006502, abs=1e-9)  # z^2 / (n + z^2) below 1
    all_zeros = wilson_interval(0, 100)
    assert (all_zeros.mean, all_zeros.low) == (0.0, 0.0)
    assert all_zeros.high == pytest.approx(1 - 0.963006502, abs=1e-9)
    half = wilson_interval(5, 10)
    assert (half.low, half.high) == (pytest.approx(0.236593, abs=1e-6), pytest.approx(0.763407, abs=1e-6))
    z = 1.959963984540054  # the closed form, for one asymmetric case
    n, p = 20, 0.15
    centre, spread = (
        (p + z * z / (2 * n)) / (1 + z * z / n),
        z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)),
    )
    iv = wilson_interval(3, 20)
    assert (iv.low, iv.high) == (pytest.approx(centre - spread), pytest.approx(centre + spread))
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_t_interval_known_values():
    iv = t_interval([1, 2, 3, 4, 5])
    assert iv.mean == 3.0
    assert iv.half == pytest.approx(2.776445105 * math.sqrt(2.5) / math.sqrt(5), rel=1e-9)
    assert t_interval([0.7] * 10) == Interval(0.7, 0.7, 0.7)  # all equal: zero width
    single = t_interval([0.5])
    assert single.mean == 0.5 and math.isnan(single.half)
    with pytest.raises(ValueError):
        t_interval([])
    cut = t_interval([60.0, 64.0, 64.0], within=(0.0, 64.0))  # EL near max steps: cut there, coverage kept
    assert cut.high == 64.0 and cut.low == t_interval([60.0, 64.0, 64.0]).low
    assert report.format_interval("EL", cut) == f"{cut.mean:.2f} [{cut.low:.2f}, 64.00]"


def _wilson(p: float, n: float) -> tuple[float, float]:
    """The Wilson score interval's closed form (95%), for `n` trials, fractional or not."""
    z = 1.959963984540054
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    spread = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return pytest.approx(max(0.0, centre - spread)), pytest.approx(min(1.0, centre + spread))


def test_rate_interval_known_values():
    t3 = 4.302652729911275  # Student's t, 97.5%, 2 degrees of freedom: 3 episodes estimate the spread
    z = 1.959963984540054
    # equal fractions: no spread to tell independent agents from all-or-nothing ones, so the 3 episodes count
    same = rate_interval([0.5, 0.5, 0.5], 8)
    assert same.mean == 0.5 and (same.low, same.high) == _wilson(0.5, 3)
    everyone = rate_interval([1.0] * 3, 4)  # every agent arrived on 3 maps: as sure as CSR 3 of 3, no surer
    assert everyone == wilson_interval(3, 3)
    # all-or-nothing episodes: p (1 - p) / var = n - 1, discounted for the 4 episodes: the floor of n = 4 holds
    assert rate_interval([1.0, 0.0, 1.0, 1.0], 8) == wilson_interval(3, 4)
    # agents that vary independently earn more: p (1 - p) / var trials, times (z / t_{n-1})^2
    spread = [0.5, 0.625, 0.375]
    var = np.var(spread, ddof=1) / 3
    wide = rate_interval(spread, 8)
    assert (wide.low, wide.high) == _wilson(0.5, min(24, 0.25 / var) * (z / t3) ** 2)
    assert wide.high - wide.low < same.high - same.low  # narrower than the 3 episodes alone
    assert math.isnan(rate_interval([0.75], 8).low)  # one episode: no spread measured, no interval
    for bad in ([], [1.5], [-0.1, 0.5]):
        with pytest.raises(ValueError):
            rate_interval(bad, 8)


@settings(max_examples=200, deadline=None)
@given(
    st.integers(1, 32).flatmap(lambda k: st.tuples(st.just(k), st.lists(st.integers(0, k), min_size=1, max_size=40)))
)
def test_rate_intervals_stay_inside_0_1(case):
    """The defect class: any rate's interval (ISR from any per-episode counts, CSR) inside [0, 1] around its mean."""
    k, arrived = case
    iv = rate_interval([a / k for a in arrived], k)
    csr = wilson_interval(sum(a == k for a in arrived), len(arrived))
    for interval in (iv, csr):
        assert 0.0 <= interval.mean <= 1.0
        if len(arrived) > 1 or interval is csr:
            assert 0.0 <= interval.low <= interval.mean <= interval.high <= 1.0
            assert interval.high > interval.low  # never a claim of certainty from a finite sample


def test_isr_interval_covers_the_true_rate():
    """Coverage of the ISR interval on simulated episodes whose agents succeed together (beta-binomial, intra-episode
    correlation 0.5) near the top of the range: about 95%, where Student's t (even cut to [0, 1]) falls far short
    since a few maps often all show ISR 1 and give it no width."""
    rng = np.random.default_rng(0)
    mu, rho, k, n, runs = 0.95, 0.5, 8, 10, 500
    p = rng.beta(mu * (1 - rho) / rho, (1 - mu) * (1 - rho) / rho, size=(runs, n))
    isr = rng.binomial(k, p) / k
    ours = np.mean([rate_interval(x, k).contains(mu) for x in isr])
    student = np.mean([t_interval(x, within=(0.0, 1.0)).contains(mu) for x in isr])
    assert ours >= 0.93 and student < 0.8, (ours, student)


def test_report_rates_stay_inside_0_1_on_few_maps():
    """The user's case: 3 maps, ISR near 1; the old t interval printed `0.88 ± 0.35` and wrote ISR_high 1.22."""
    records = [r for r in fake_records(algos=("astar",), agents=(8,), maps=3)]
    for r, isr in zip(records, (1.0, 1.0, 0.625)):
        r["ISR"] = isr
    rep = build_report(records)
    cell = rep.cell("astar", 8)
    assert 0.0 <= cell.ISR.low < cell.ISR.mean < cell.ISR.high <= 1.0
    row = next(csv.DictReader(io.StringIO(report.to_csv(rep))))
    assert float(row["ISR_high"]) <= 1.0 and float(row["CSR_high"]) <= 1.0
    text = report.format_table(rep)
    assert f"{cell.ISR.mean:.2f} [{cell.ISR.low:.2f}, {cell.ISR.high:.2f}]" in text
    assert f"{cell.ISR.mean:.2f} ±" not in text


def test_format_interval_forms():
    assert report.format_interval("ISR", Interval(0.5, 0.4, 0.6)) == "0.50 [0.40, 0.60]"  # a rate: always bounds
    assert report.format_interval("CSR", Interval(1.0, 0.96, 1.0)) == "1.00 [0.96, 1.00]"
    assert report.format_interval("EL", Interval(30.0, 28.0, 32.0)) == "30.00 ± 2.00"
    assert report.format_interval("EL", Interval(63.0, 61.0, 64.0)) == "63.00 [61.00, 64.00]"  # cut: asymmetric
    assert report.format_interval("ISR", Interval(0.5, math.nan, math.nan)) == "0.50 [n/a]"
    assert report.format_interval("EL", Interval(30.0, math.nan, math.nan)) == "30.00 ± n/a"


# --- aggregation and layout ---------------------------------------------------------------------


def test_summary_values():
    records = fake_records()
    rep = build_report(records)
    assert rep.algos == ("astar", "random") and rep.agents == (4, 8) and rep.maps == 10
    cell = rep.cell("astar", 8)
    mine = [r for r in records if r["algo"] == "astar" and r["agents"] == 8]
    assert cell.episodes == 10
    assert cell.ISR == rate_interval([r["ISR"] for r in mine], 8)
    assert cell.CSR == wilson_interval(int(sum(r["CSR"] for r in mine)), 10)
    assert cell.EL.mean == pytest.approx(np.mean([r["EL"] for r in mine]))
    pooled = np.concatenate([r["decision_time"]["per_step"] for r in mine])
    assert cell.decision_mean == pytest.approx(pooled.mean())
    assert cell.decision_p95 == pytest.approx(np.percentile(pooled, 95))


def test_table_layout_with_paper_rows():
    rep = build_report(fake_records(), paper=paper_tables.TABLE_1)
    text = report.format_table(rep)
    lines = text.splitlines()
    assert "astar" in lines[0] and "random" in lines[0] and lines[0].index("astar") < lines[0].index("random")
    assert re.match(r"Agents\s+\|\s+ISR\s+CSR\s+EL\s+\|\s+ISR\s+CSR\s+EL$", lines[1])
    body = [line for line in lines[3:] if line[:1].isdigit() and "|" in line]
    assert [line.split()[0:2] for line in body] == [["4", "|"], ["4", "paper"], ["8", "|"], ["8", "paper"]]
    row4 = body[0]
    cell = rep.cell("astar", 4)
    assert f"{cell.ISR.mean:.2f} [{cell.ISR.low:.2f}, {cell.ISR.high:.2f}]" in row4
    assert f"{cell.CSR.mean:.2f} [{cell.CSR.low:.2f}, {cell.CSR.high:.2f}]" in row4
    assert f"{cell.EL.mean:.2f} ± {cell.EL.half:.2f}" in row4
    assert "24.73" in body[1] and "0.75" in body[1]  # the paper's A* row, 4 agents
    assert "Wilson" in text and "Table 1" in text


def test_long_labels_widen_their_group():
    label = "subgoal_mamcts_plus:iterations=200,reuse_tree=false,c_p=1.5"
    text = report.format_table(build_report(fake_records(algos=(label, "random"))))
    head, cols = text.splitlines()[:2]
    assert label in head

    def bars(line):
        return [i for i in range(len(line)) if line.startswith(" | ", i)]

    assert bars(head) == bars(cols) and len(bars(head)) == 2  # the groups stay aligned


def test_paper_value_outside_interval_is_starred():
    ours = Interval(0.5, 0.4, 0.6)
    assert report.format_paper_value("ISR", 0.55, ours) == "0.55"
    assert report.format_paper_value("ISR", 0.84, ours) == "0.84*"
    assert report.format_paper_value("EL", 18.8, None) == "18.8"
    assert report.format_paper_value("CSR", 1.0, None) == "1.0"  # as printed in the paper


def test_paper_numbers_only_for_exact_names():
    records = fake_records(algos=("astar", "astar:foo=1", "pibt"), agents=(4,))
    rep = build_report(records, paper=paper_tables.TABLE_2)
    assert rep.paper_cell("astar", 4) == paper_tables.PaperCell(0.9, 0.79, 22.41)
    assert rep.paper_cell("astar:foo=1", 4) is None and rep.paper_cell("pibt", 4) is None
    rows = list(csv.DictReader(io.StringIO(report.to_csv(rep))))
    assert [r["paper_EL"] for r in rows] == ["22.41", "", ""]


def test_same_records_same_tables_timings_apart():
    a, b = fake_records(), fake_records()
    for r in b:
        r["decision_time"]["per_step"] = [t * 3 for t in r["decision_time"]["per_step"]]
        r["wall_time"] *= 3
    ra, rb = build_report(a, paper=paper_tables.TABLE_1), build_report(b, paper=paper_tables.TABLE_1)
    assert report.format_table(ra) == report.format_table(rb)
    assert report.format_timing_table(ra) != report.format_timing_table(rb)

    def no_timing(text):
        return [
            {k: v for k, v in row.items() if k not in report.TIMING_COLUMNS}
            for row in csv.DictReader(io.StringIO(text))
        ]

    assert no_timing(report.to_csv(ra)) == no_timing(report.to_csv(rb))


def test_csv_markdown_png(tmp_path):
    rep = build_report(fake_records(), paper=paper_tables.TABLE_1, command="mapf-hybrid eval --suite x")
    paths = report.write_report(rep, tmp_path)
    rows = list(csv.DictReader(paths["csv"].open()))
    assert list(rows[0]) == list(report.CSV_COLUMNS)
    assert [(r["algo"], r["agents"]) for r in rows] == [
        ("astar", "4"),
        ("astar", "8"),
        ("random", "4"),
        ("random", "8"),
    ]
    cell = rep.cell("random", 8)
    assert float(rows[3]["CSR_high"]) == pytest.approx(cell.CSR.high)
    assert float(rows[3]["EL_half"]) == pytest.approx(cell.EL.half)
    md = paths["markdown"].read_text()
    assert "mapf-hybrid eval --suite x" in md
    assert "| Agents | astar ISR | astar CSR | astar EL | random ISR |" in md
    assert "| 4 paper |" in md and "Decision time per step" in md
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_captions_print_as_plain_text():
    """The paper's captions are TeX (`$100$ labmaze maps of size $15\\times15$`); the terminal and results.md get
    plain text, the data keeps the TeX verbatim."""
    rep = build_report(fake_records(), suite="labmaze-15x15", paper=paper_tables.TABLE_2)
    for text in (report.format_table(rep), report.to_markdown(rep)):
        flat = " ".join(text.split())
        assert "100 labmaze maps of size 15×15." in flat
        assert "$" not in text and "\\" not in text
    assert "$15\\times15$" in paper_tables.TABLE_2.caption
    assert paper_tables.TABLE_1.text_caption == paper_tables.TABLE_1.caption.strip()


@given(st.text(alphabet="ab 1$\\{}~%,\n", max_size=30))
def test_tex_to_text_leaves_no_markup(tex):
    text = paper_tables.tex_to_text(tex)
    assert "\\" not in text
    for markup in "$~{}":  # only where the TeX escapes it (`\\$`) as the character itself
        assert markup not in text or "\\" + markup in tex
    assert text == text.strip() and "  " not in text


def test_plot_dodges_equal_values_apart():
    """Each algorithm gets its own marker and a small horizontal shift: equal lines (PIBT's on A*'s) stay visible."""
    offsets = report.dodge_offsets((4, 8, 16), 3)
    assert len(set(offsets)) == 3 and offsets.sum() == pytest.approx(0.0)
    assert offsets.max() - offsets.min() == pytest.approx(0.16 * 4)  # 8% of the closest gap per step
    assert np.ptp(report.dodge_offsets((4, 8), 12)) == pytest.approx(0.3 * 4)  # never more than 30% in all
    assert list(report.dodge_offsets((8,), 1)) == [0.0]
    assert len(set(report.MARKERS)) == len(report.MARKERS)


def test_timing_format():
    assert report.format_seconds(0.00042) == "420 µs"
    assert report.format_seconds(0.0123) == "12.3 ms"
    assert report.format_seconds(4.2) == "4.2 s"
    rep = build_report(fake_records(algos=("astar",)), paper=paper_tables.TABLE_1)
    assert "paper, 16 agents, mean over both suites: astar 0.02 s" in report.format_timing_table(rep)


def test_build_report_needs_records():
    with pytest.raises(ValueError, match="no episode records"):
        build_report([])


# --- the paper's tables ---------------------------------------------------------------------------


def _tex_table(tex: str, label: str) -> tuple[str, dict[int, list[float]]]:
    start = tex.index(f"\\label{{{label}}}")
    block = tex[tex.rindex("\\begin{table}", 0, start) : tex.index("\\end{table}", start)]
    caption = re.search(r"\\caption\{(.*)\}\s*\n\s*\\label", block, re.S).group(1)
    rows = {}
    for line in block.splitlines():
        cells = [c.strip() for c in line.split("\\\\")[0].split("&")]
        if len(cells) == 13 and cells[0].isdigit():
            rows[int(cells[0])] = [float(re.sub(r"\\textbf\{(.*)\}", r"\1", c)) for c in cells[1:]]
    return caption, rows


@pytest.mark.skipif(not PAPER_TEX.exists(), reason="the paper's TeX source is not at hand")
@pytest.mark.parametrize("table", [paper_tables.TABLE_1, paper_tables.TABLE_2])
def test_paper_tables_match_tex(table):
    caption, rows = _tex_table(PAPER_TEX.read_text(), table.label)
    assert table.caption == caption
    assert sorted(rows) == list(paper_tables.PAPER_AGENTS)
    for k, values in rows.items():
        for j, algo in enumerate(paper_tables.PAPER_ALGORITHMS):
            assert table.get(algo, k) == paper_tables.PaperCell(*values[3 * j : 3 * j + 3]), (algo, k)
    assert table.get("pibt", 4) is None


def test_paper_table_lookup():
    assert paper_tables.paper_table("cooperative-16x16") is paper_tables.TABLE_1
    assert paper_tables.paper_table("labmaze-15x15") is paper_tables.TABLE_2
    assert paper_tables.paper_table("tiny") is None
    assert paper_tables.TABLE_1.get("subgoal_mamcts", 16) == paper_tables.PaperCell(0.9, 0.21, 30.14)

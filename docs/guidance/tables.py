"""The tables of docs/guidance.md from the comparison's episode logs (docs/guidance/compare.sh).

    python docs/guidance/tables.py results/guidance/cooperative-16x16-16 results/guidance/cooperative-16x16-4-8 ...

Each argument is an `mapf-hybrid eval --out` folder (episodes.jsonl or episodes.jsonl.gz); the
folders of one suite are merged. Prints one Markdown table per suite: a row per algorithm, for each
agent count ISR and CSR (mean over episodes; the 95% interval is in each folder's results.md) and the
mean decision time, with the number of maps played.
"""

from __future__ import annotations

import sys

from hybrid.eval.paired import read_folders
from hybrid.eval.report import build_report

ORDER = (
    "pibt",
    "learned",
    "subgoal_mamcts_plus",
    "nn_prior_mamcts",
    "dagger_mamcts",
    "guided_mamcts",
    "nn_rollout_mamcts",
)


def row_key(label: str) -> tuple:
    """Rows by algorithm (ORDER), then by iterations (the presets' 1000 when not overridden)."""
    name, _, options = label.partition(":")
    overrides = dict(item.split("=", 1) for item in options.split(",") if "=" in item)
    rank = ORDER.index(name) if name in ORDER else len(ORDER)
    return rank, "time_budget" in overrides, int(overrides.get("iterations", 1000)), label


def main(folders: list[str]) -> None:
    by_suite: dict[str, list[dict]] = {}
    for record in read_folders(folders):
        by_suite.setdefault(record["suite"], []).append(record)
    for suite, records in by_suite.items():
        report = build_report(records)
        header = ["algorithm"] + [f"{k} agents: ISR / CSR (ms)" for k in report.agents]
        print(f"\n{suite}\n\n| " + " | ".join(header) + " |\n|" + "---|" * len(header))
        for algo in sorted(report.algos, key=row_key):
            cells = []
            for k in report.agents:
                cell = report.cell(algo, k)
                cells.append(
                    "-"
                    if cell is None
                    else f"{cell.ISR.mean:.3f} / {cell.CSR.mean:.2f} ({cell.decision_mean * 1e3:.1f}) [{cell.episodes}]"
                )
            print(f"| {algo} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])

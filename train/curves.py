"""The learning curve of a shared PPO run (train.ppo --shared) as a PNG: CSR and ISR of each evaluated set
against the timesteps, read from the run's eval.csv; redrawn after every evaluation, so the picture is
always up to date while the run goes on.

    python -m train.curves runs/shared                 # writes runs/shared/curve.png
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path


def plot_eval(eval_csv: Path, png: Path, title: str = "") -> Path:
    """Draw CSR and ISR per set of `eval_csv` (columns timesteps, set, CSR, ISR) into `png`."""
    from matplotlib.figure import Figure  # no pyplot: no global backend, nothing left open

    series: dict[str, list[tuple[int, float, float]]] = defaultdict(list)
    with open(eval_csv, newline="") as f:
        for row in csv.DictReader(f):
            series[row["set"]].append((int(row["timesteps"]), float(row["CSR"]), float(row["ISR"])))
    figure = Figure(figsize=(10, 4), dpi=100)
    axes = figure.subplots(1, 2, sharex=True)
    for name, points in series.items():
        points.sort()
        steps = [p[0] / 1e6 for p in points]
        axes[0].plot(steps, [p[1] for p in points], marker=".", label=name)
        axes[1].plot(steps, [p[2] for p in points], marker=".", label=name)
    for ax, metric in zip(axes, ("CSR (every agent on its goal)", "ISR (agents on their goals)"), strict=True):
        ax.set_xlabel("timesteps (millions of agent-steps)")
        ax.set_title(metric)
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[1].legend(loc="lower right", fontsize=8)
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    figure.savefig(png)
    return png


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not (Path(args[0]) / "eval.csv").is_file():
        print(
            "usage: python -m train.curves RUN_DIR   (a train.ppo --shared run folder with eval.csv)", file=sys.stderr
        )
        return 2
    print(plot_eval(Path(args[0]) / "eval.csv", Path(args[0]) / "curve.png", title=Path(args[0]).name))
    return 0


if __name__ == "__main__":
    sys.exit(main())

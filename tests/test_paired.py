"""hybrid.eval.paired: episodes matched across algorithms, the per-pair differences and their intervals."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

from hybrid.eval.evaluate import EvaluationError
from hybrid.eval.paired import format_paired, paired_cells, read_folders
from hybrid.eval.report import t_interval


def record(
    algo: str,
    map_index: int,
    isr: float,
    csr: float = 0.0,
    el: float = 10.0,
    agents: int = 4,
    seed: int | None = None,
    suite: str = "s",
    collision: str = "random_priority",
) -> dict:
    return {
        "suite": suite,
        "map": map_index,
        "agents": agents,
        "algo": algo,
        "seed": map_index * 1000 + agents if seed is None else seed,
        "collision": collision,
        "on_target": "finish",
        "max_steps": 64,
        "ISR": isr,
        "CSR": csr,
        "EL": el,
    }


def test_differences_are_per_pair_with_t_intervals():
    a = [record("a", m, isr) for m, isr in enumerate([0.5, 0.75, 1.0, 0.25])]
    b = [record("b", m, isr) for m, isr in enumerate([0.75, 0.75, 1.0, 0.75])]
    (cell,) = paired_cells(a + b + [record("c", 0, 0.0)], "a", "b")
    assert (cell.suite, cell.agents, cell.pairs) == ("s", 4, 4)
    assert cell.mean_a["ISR"] == pytest.approx(0.625) and cell.mean_b["ISR"] == pytest.approx(0.8125)
    assert cell.difference["ISR"] == t_interval([0.25, 0.0, 0.0, 0.5])
    assert cell.difference["EL"].mean == 0.0
    # the pairing matters: the unpaired spread of A alone is wider than that of the differences
    assert cell.difference["ISR"].half < t_interval([0.5, 0.75, 1.0, 0.25]).half


def test_only_matching_episodes_pair_and_cells_split_by_suite_and_agents():
    a = [
        record("a", 0, 1.0),
        record("a", 1, 1.0),
        record("a", 0, 1.0, agents=8),
        record("a", 0, 1.0, suite="t"),
        record("a", 2, 1.0, collision="priority"),
    ]
    b = [
        record("b", 0, 0.5),
        record("b", 1, 0.5),
        record("b", 0, 0.5, agents=8),
        record("b", 0, 0.5, suite="t"),
        record("b", 2, 0.5),  # other env settings: no pair
        record("b", 1, 0.5, seed=5),
    ]  # another seed: no pair
    cells = paired_cells(a + b, "a", "b")
    assert [(c.suite, c.agents, c.pairs) for c in cells] == [("s", 4, 2), ("s", 8, 1), ("t", 4, 1)]
    assert all(c.difference["ISR"].mean == -0.5 for c in cells)
    assert np.isnan(cells[1].difference["ISR"].low)  # one pair: no interval
    text = format_paired(cells, "a", "b")
    assert "A = a" in text and "| s | 4 | 2 | 1.000 -> 0.500, -0.500" in text and "[n/a]" in text


@pytest.mark.parametrize(
    "records, message",
    [
        ([record("a", 0, 1.0)], "no episode of 'b'"),
        ([record("a", 0, 1.0), record("b", 1, 1.0)], "played no episode in common"),
        ([record("a", 0, 1.0), record("a", 0, 1.0), record("b", 0, 1.0)], "appears twice"),
    ],
)
def test_refusals(records, message):
    with pytest.raises(EvaluationError, match=message):
        paired_cells(records, "a", "b")
    with pytest.raises(EvaluationError, match="two different algorithms"):
        paired_cells(records, "a", "a")


def test_read_folders_takes_plain_and_gzipped_logs(tmp_path):
    (tmp_path / "plain").mkdir()
    (tmp_path / "packed").mkdir()
    full = [{**record("a", 0, 1.0), "makespan": 1, "SoC": 1, "steps": 1, "decision_time": {}, "wall_time": 0.1}]
    (tmp_path / "plain" / "episodes.jsonl").write_text(json.dumps(full[0]) + "\n")
    with gzip.open(tmp_path / "packed" / "episodes.jsonl.gz", "wt") as handle:
        handle.write(json.dumps({**full[0], "algo": "b"}) + "\n")
    records = read_folders([tmp_path / "plain", tmp_path / "packed"])
    assert [r["algo"] for r in records] == ["a", "b"]
    with pytest.raises(EvaluationError, match="holds no episodes"):
        read_folders([tmp_path])

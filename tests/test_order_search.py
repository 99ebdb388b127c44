"""train.order_search: the cross-entropy search for LaCAM's candidate order keeps the best vector (never worse
than the distance order on its training instances), is deterministic, writes a checkpoint LaCAM takes, and
refuses bad flags in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from policies.linear_policy import load_linear
from train import order_search

TINY = [
    "--instances",
    "6",
    "--heldout",
    "3",
    "--generations",
    "2",
    "--population",
    "4",
    "--elite",
    "2",
    "--max-size",
    "18",
    "--max-agents",
    "24",
    "--no-progress",
]


def test_a_small_search_is_deterministic_and_never_worse_than_the_distance_order(tmp_path, capsys):
    runs = []
    for k, workers in enumerate(("1", "2")):
        out = tmp_path / f"run{k}"
        assert order_search.main(["--out", str(out), "--workers", workers, *TINY]) == 0
        runs.append((load_linear(out), json.loads((out / "model.json").read_text())["meta"], out))
    (w1, meta1, out1), (w2, meta2, _) = runs
    assert np.array_equal(w1, w2) and meta1["train_cost_ratio"] == meta2["train_cost_ratio"]  # any worker count
    assert meta1["train_cost_ratio"] <= 1.0  # the distance order is where it starts, and the best is kept
    rows = (out1 / "log.csv").read_text().splitlines()
    assert rows[0].startswith("generation,best_train") and len(rows) == 3
    assert "held out" in capsys.readouterr().out
    import envs
    from policies import lacam_search

    sc = envs.pogema_scenario(size=12, density=0.2, num_agents=10, seed=1)
    assert lacam_search(sc.grid.free, sc.goals, sc.starts, weights=w1).solved


def test_the_score_of_the_distance_order_is_one():
    import envs

    scenarios = [envs.pogema_scenario(size=14, density=0.2, num_agents=12, seed=s) for s in range(3)]
    instances = order_search.Instances(scenarios, node_limit=1000)
    assert instances.left_out == 0 and instances.score(order_search.distance_weights()) == 1.0


def test_bad_flags_are_one_line_errors(tmp_path, capsys):
    for flags, message in (
        (["--elite", "5", "--population", "4"], "--elite"),
        (["--seed-start", "5"], "seed"),
        (["--labmaze-fraction", "2"], "labmaze"),
        (["--start", str(tmp_path / "no-checkpoint")], "--start: cannot read"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            order_search.main(["--out", str(tmp_path / "x"), *flags])
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1


def test_the_order_benchmark_compares_the_orders_on_the_same_instances(capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks/lacam_order.py"
    spec = importlib.util.spec_from_file_location("lacam_order", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(["--generated", "3", "--size", "10", "--agents", "6", "--orders", "distance", "learned"])
    out = capsys.readouterr().out
    assert "6 agents, 3 instances, 3 solved by every order" in out
    distance = next(line for line in out.splitlines() if line.startswith("| distance"))
    learned = next(line for line in out.splitlines() if line.startswith("| learned"))
    assert distance.split("|")[2].strip() == "3/3" and "%" in learned.split("|")[7]


QUICK = ["--instances", "1", "--heldout", "1", "--max-size", "18", "--max-agents", "8", "--no-progress"]


def _stub_search(monkeypatch, interrupt: bool) -> None:
    """No LaCAM: the instances are stubs and the search writes one log row, then stops (Ctrl-C) or returns."""
    from types import SimpleNamespace

    monkeypatch.setattr(order_search, "Instances", lambda scenarios, node_limit: SimpleNamespace(left_out=0))

    def search(train, heldout, start, *args):
        args[-2].write({"generation": 1, "best_train": "0.9"})
        if interrupt:
            raise KeyboardInterrupt
        return start * 2, 0.9, 0.95

    monkeypatch.setattr(order_search, "cross_entropy", search)


def _old_run(out):
    from policies.linear_policy import save_linear

    save_linear(out, order_search.distance_weights(), {"trained_by": "an older run"})
    (out / "log.csv").write_text("generation,best_train\n1,0.5\n2,0.4\n")


def test_an_existing_model_is_refused_without_force(tmp_path, capsys):
    _old_run(tmp_path)
    before = (tmp_path / "model.json").read_text()
    with pytest.raises(SystemExit) as exit_info:
        order_search.main(["--out", str(tmp_path), *QUICK])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and len(err.strip().splitlines()) == 1 and "--force" in err
    assert (tmp_path / "model.json").read_text() == before


def test_force_replaces_the_model_at_the_end(tmp_path, monkeypatch):
    _old_run(tmp_path)
    _stub_search(monkeypatch, interrupt=False)
    assert order_search.main(["--out", str(tmp_path), "--force", *QUICK]) == 0
    assert np.array_equal(load_linear(tmp_path), 2 * order_search.distance_weights())
    assert json.loads((tmp_path / "model.json").read_text())["meta"]["train_cost_ratio"] == 0.9
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv", "model.json"]


def test_an_interrupted_run_leaves_its_log_and_no_stale_model(tmp_path, monkeypatch, capsys):
    """Ctrl-C in the search: exit 130, the new run's log, and no model (not the old one beside the new log)."""
    _old_run(tmp_path)
    _stub_search(monkeypatch, interrupt=True)
    assert order_search.main(["--out", str(tmp_path), "--force", *QUICK]) == 130
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv"]
    assert (tmp_path / "log.csv").read_text().splitlines()[1].startswith("1,0.9")
    assert "no model written" in capsys.readouterr().err


@pytest.mark.parametrize("body", [" " * (5 * 2**20) + "{}", "[" * 100_000])
def test_a_start_checkpoint_too_large_or_too_deep_is_a_one_line_error(tmp_path, capsys, body):
    """load_linear checks the file's size before it reads it, and a nesting too deep for the parser is an error."""
    (tmp_path / "start").mkdir()
    (tmp_path / "start" / "model.json").write_text(body)
    with pytest.raises(SystemExit) as exit_info:
        order_search.main(["--out", str(tmp_path / "x"), "--start", str(tmp_path / "start"), *QUICK])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and len(err.strip().splitlines()) == 1 and "--start" in err

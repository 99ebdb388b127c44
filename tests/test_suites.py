"""The evaluation suites: shipped files are valid, match the documented construction, and regenerate bit for bit."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import envs
from envs import suites
from envs.generators import bottleneck_pairs, cooperative_scenario, shortest_path_lengths
from envs.generators.cooperative import COOPERATIVE_SEEDS, cooperative_candidate
from envs.grid import connected_components
from envs.grid_tables import UNREACHABLE
from envs.suites import COOPERATIVE, LABMAZE, PAPER_SUITE_NAMES, SUITE_NAMES, SuiteError, load_suite

DOCS = Path(__file__).resolve().parents[1] / "docs" / "suites.md"
SHAPES = {COOPERATIVE: (16, 16), LABMAZE: (15, 15)}
SEED_RANGES = {COOPERATIVE: COOPERATIVE_SEEDS, LABMAZE: suites.LABMAZE_SEEDS}


def _file(name: str) -> dict:
    return json.loads(suites.suite_path(name).read_text())


def test_names_are_exported() -> None:
    assert PAPER_SUITE_NAMES == ("cooperative-16x16", "labmaze-15x15")
    assert (
        envs.SUITE_NAMES
        == SUITE_NAMES
        == PAPER_SUITE_NAMES
        + (
            "pogema-random",
            "pogema-mazes",
            "pogema-warehouse",
            "pogema-movingai",
            "pogema-puzzles",
            "movingai-random-32-32-10",
            "movingai-random-32-32-20",
            "movingai-room-32-32-4",
            "movingai-maze-32-32-2",
            "movingai-warehouse-10-20-10-2-1",
            "movingai-den520d",
            "pogema-lifelong-random",
            "pogema-lifelong-mazes",
            "pogema-lifelong-warehouse",
            "pogema-lifelong-movingai",
            "pogema-lifelong-puzzles",
        )
    )
    assert envs.load_suite is load_suite


@pytest.mark.parametrize("name", PAPER_SUITE_NAMES)
def test_suite_is_100_valid_scenarios_of_16_agents(name: str) -> None:
    suite = load_suite(name)
    assert isinstance(suite, envs.Suite) and len(suite) == 100 and suite.name == name
    assert suite.settings == envs.PAPER_SETTINGS and suite.agent_counts == (4, 8, 16) and suite.placement == "first"
    assert len(set(suite.seeds)) == 100 and all(seed in SEED_RANGES[name] for seed in suite.seeds)
    for index, (sc, seed) in enumerate(zip(suite, suite.seeds)):
        assert isinstance(sc, envs.Scenario) and sc.num_agents == 16
        assert sc.grid.shape == SHAPES[name]
        assert sc.name == f"{name}/{index:03d} (seed {seed})"
        lengths = shortest_path_lengths(sc)
        assert ((0 < lengths) & (lengths < UNREACHABLE)).all()
        for k in (4, 8, 16):
            assert sc.first(k).num_agents == k
            assert suite.instance(index, k) == sc.first(k) and suite.instance(index, k).name == sc.name


@pytest.mark.parametrize("name", PAPER_SUITE_NAMES)
def test_no_small_empty_component_is_left(name: str) -> None:
    min_size = 5 if name == COOPERATIVE else 4
    for sc in load_suite(name):
        labels = connected_components(sc.grid.free)
        agent_labels = {int(labels[r, c]) for r, c in np.concatenate([sc.starts, sc.goals])}
        sizes = np.bincount(labels[labels >= 0])
        assert all(size >= min_size or label in agent_labels for label, size in enumerate(sizes)), sc.name


def test_cooperative_filling_only_blocks_empty_small_components() -> None:
    filled_any = False
    for sc, seed in zip(load_suite(COOPERATIVE)[:30], load_suite(COOPERATIVE).seeds[:30]):
        raw = cooperative_candidate(seed)
        assert np.array_equal(raw.starts, sc.starts) and np.array_equal(raw.goals, sc.goals)
        assert not (sc.grid.free & ~raw.grid.free).any()
        removed = raw.grid.free & ~sc.grid.free
        labels = connected_components(raw.grid.free)
        for label in np.unique(labels[removed]):
            component = labels == label
            assert component.sum() < 5 and removed[component].all()
        filled_any |= bool(removed.any())
    assert filled_any


def test_cooperative_scores_are_the_top_of_the_ranking() -> None:
    data = _file(COOPERATIVE)
    scores = [entry["score"] for entry in data["scenarios"]]
    keys = [(-entry["score"], entry["seed"]) for entry in data["scenarios"]]
    assert keys == sorted(keys)
    assert data["generator"]["score_range"] == [scores[-1], scores[0]]
    for entry in data["scenarios"][:10]:
        assert bottleneck_pairs(cooperative_candidate(entry["seed"])) == entry["score"]


def test_unknown_suite_lists_the_known_ones() -> None:
    with pytest.raises(
        SuiteError, match=r"unknown suite 'random-8x8'; known suites: cooperative-16x16, labmaze-15x15, pogema-random"
    ):
        load_suite("random-8x8")


def test_missing_or_foreign_file_is_reported(tmp_path: Path) -> None:
    with pytest.raises(SuiteError, match=r"suite file missing; rebuild it with `python -m envs.suites regenerate"):
        load_suite(COOPERATIVE, data_dir=tmp_path)
    (tmp_path / f"{LABMAZE}.json").write_text(suites.suite_path(COOPERATIVE).read_text())
    with pytest.raises(SuiteError, match=r"expected suite 'labmaze-15x15'"):
        load_suite(LABMAZE, data_dir=tmp_path)


def test_suite_is_an_immutable_sequence() -> None:
    suite = load_suite(COOPERATIVE)
    head = suite[:3]
    assert isinstance(head, envs.Suite) and len(head) == 3 and head.seeds == suite.seeds[:3]
    assert (head.settings, head.agent_counts, head.placement) == (suite.settings, suite.agent_counts, "first")
    assert list(head) == list(suite.scenarios[:3])
    with pytest.raises(AttributeError):
        suite.name = "other"  # type: ignore[misc]
    with pytest.raises(TypeError):
        suite.info["date"] = "x"  # type: ignore[index]


# --- regeneration -------------------------------------------------------------------------------


def test_first_cooperative_entries_regenerate_from_their_seeds() -> None:
    data = _file(COOPERATIVE)
    suite = load_suite(COOPERATIVE)
    for index in range(5):
        seed = data["scenarios"][index]["seed"]
        entry, scenario = suites.cooperative_entry(index, seed)
        assert entry == data["scenarios"][index]
        assert scenario == suite[index] == cooperative_scenario(seed)


def test_cooperative_suite_regenerates_bit_for_bit() -> None:
    # Scores all 2000 seeds: about 4 s on one core.
    assert suites.regenerate(COOPERATIVE) == suites.suite_path(COOPERATIVE).read_text()


def test_labmaze_suite_regenerates_bit_for_bit() -> None:
    pytest.importorskip("labmaze")
    assert suites.regenerate(LABMAZE) == suites.suite_path(LABMAZE).read_text()


def test_cli_writes_and_checks(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("labmaze")
    assert suites.main(["regenerate", "--suite", LABMAZE, "--out", str(tmp_path), "--quiet"]) == 0
    written = tmp_path / f"{LABMAZE}.json"
    assert written.read_text() == suites.suite_path(LABMAZE).read_text()
    assert suites.main(["regenerate", "--suite", LABMAZE, "--out", str(tmp_path), "--check", "--quiet"]) == 0
    written.write_text(written.read_text().replace('"seed": 7,', '"seed": 8,', 1))
    assert suites.main(["regenerate", "--suite", LABMAZE, "--out", str(tmp_path), "--check", "--quiet"]) == 1
    assert "DIFFERS" in capsys.readouterr().out


def test_cli_help_runs_as_a_module() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "envs.suites", "regenerate", "--help"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0
    for flag in ("--suite", "--out", "--check", "--quiet"):
        assert flag in result.stdout
    assert "RuntimeWarning" not in result.stderr


def test_cli_rejects_unknown_suite(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        suites.main(["regenerate", "--suite", "nope"])
    assert "invalid choice: 'nope'" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # the benchmark's suites are imported, not built from seeds
        suites.main(["regenerate", "--suite", "pogema-random"])
    with pytest.raises(SuiteError, match="only the paper's suites are built from seeds"):
        suites.regenerate("pogema-random")


def test_cli_lists_every_suite(capsys: pytest.CaptureFixture[str]) -> None:
    assert suites.main(["list"]) == 0
    out = capsys.readouterr().out
    assert "cooperative-16x16: 100 scenarios, 4 8 16 agents, 16x16; POGEMA 1.4.0 random maps" in out
    assert "pogema-warehouse: 128 scenarios, 32 64 96 128 160 192 agents, 33x46; the 33x46 warehouse" in out
    assert "pogema-random: 128 scenarios, 8 16 24 32 48 64 agents, 17x17 to 21x21" in out


# --- statistics and docs ------------------------------------------------------------------------


@pytest.mark.parametrize("name", PAPER_SUITE_NAMES)
def test_stats_in_file_match_the_scenarios(name: str) -> None:
    assert _file(name)["stats"] == suites.suite_stats(list(load_suite(name)))


def test_mean_path_lengths_fit_the_papers_episode_lengths() -> None:
    # An agent cannot arrive before its shortest-path length, so a suite's mean length of the first 4 agents
    # is a lower bound on any EL with all 4 arriving: the paper's Subgoal MAMCTS had ISR 1.0 and EL 18.8
    # (cooperative) and 17.17 (labmaze) there.
    assert _file(COOPERATIVE)["stats"]["mean_shortest_path"]["4"] <= 18.8
    assert _file(LABMAZE)["stats"]["mean_shortest_path"]["4"] <= 17.17


def test_docs_report_the_files_statistics_and_seeds() -> None:
    text = DOCS.read_text()
    for name in PAPER_SUITE_NAMES:
        stats = _file(name)["stats"]["mean_shortest_path"]
        row = re.search(rf"^\| `{re.escape(name)}` \|(.*)$", text, flags=re.MULTILINE)
        assert row, f"docs/suites.md has no table row for {name}"
        cells = [cell.strip() for cell in row.group(1).split("|")]
        assert cells[:3] == [f"{stats[k]:.2f}" for k in ("4", "8", "16")], name
    assert "python -m envs.suites regenerate" in text and "2026-12-12" in text
    assert "0..1999" in text and "0..99" in text


@pytest.mark.parametrize("seeds", [range(1990, 2010), [5000, 1], range(50, 60), (99,)])
def test_training_seeds_must_clear_every_suite(seeds):
    with pytest.raises(suites.SeedOverlapError, match="overlaps the .* suite's seeds"):
        suites.check_training_seeds(seeds)


@pytest.mark.parametrize("seeds", [range(2000, 10**9), [2000, 10**6], range(suites.TRAINING_SEED_START, 2 * 10**6), ()])
def test_training_seeds_clear_of_the_suites_pass(seeds):
    suites.check_training_seeds(seeds)
    assert suites.FIRST_TRAINING_SEED == 2000


def _damaged(data: dict, how: str) -> dict:
    """`data` (a suite file's object) damaged one way: a key gone, or a value of the wrong type."""
    data = json.loads(json.dumps(data))
    listed = next(k for k in ("scenarios", "entries") if k in data)
    if how == "key":
        entry = data[listed][0]
        entry.pop("starts") if isinstance(entry, dict) else data.pop("agent_counts")  # a key every loader reads
    elif how == "type":
        data[listed] = 7
    elif how == "entry":
        data[listed][0] = "not an entry"
    return data


@pytest.mark.parametrize("name", ["cooperative-16x16", "pogema-puzzles", "movingai-maze-32-32-2"])
@pytest.mark.parametrize("how", ["key", "type", "entry"])
def test_a_damaged_suite_file_is_one_suite_error_line(name, how, tmp_path) -> None:
    source = suites.suite_path(name)
    (tmp_path / source.name).write_text(json.dumps(_damaged(json.loads(source.read_text()), how)))
    with pytest.raises(SuiteError) as info:
        load_suite(name, data_dir=tmp_path)
    message = str(info.value)
    assert "\n" not in message and str(tmp_path) in message and "rebuild it with" in message

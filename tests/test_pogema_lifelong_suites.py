"""The POGEMA benchmark's lifelong suites: sizes and rules as the benchmark's, stored goal sequences against POGEMA
1.4.0's rule (our plain-numpy regeneration), the small-component instances, the recorded results, the summary, and
the importer (round trip, malformed repositories, damaged files)."""

from __future__ import annotations

import gzip
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

import envs
from envs.suites import SuiteError, load_suite
from envs.suites import pogema_lifelong as pl
from envs.suites import pogema_lifelong_import as pli
from tests.hostile_files import POSIX

MIRROR = Path(os.environ.get("POGEMA_BENCHMARK_REPO", "/work/.mirror/Cognitive-AI-Systems+pogema-benchmark/repo"))

# name: (entries, agent counts, max_episode_steps, map shape or None when shapes vary)
EXPECTED = {
    "pogema-lifelong-random": (128, (8, 16, 24, 32, 48, 64), 256, None),
    "pogema-lifelong-mazes": (128, (8, 16, 24, 32, 48, 64), 128, None),
    "pogema-lifelong-warehouse": (128, (32, 64, 96, 128, 160, 192), 256, (33, 46)),
    "pogema-lifelong-movingai": (128, (64, 128, 192, 256), 256, (64, 64)),
    "pogema-lifelong-puzzles": (160, (2, 3, 4), 256, (5, 5)),
}


# --- the suites ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", pl.SUITE_NAMES)
def test_suite_has_the_benchmarks_entries_counts_and_rules(name: str) -> None:
    entries, counts, steps, shape = EXPECTED[name]
    suite = load_suite(name)
    assert isinstance(suite, envs.Suite) and suite.name == name and len(suite) == entries
    assert suite.agent_counts == counts and suite.placement == envs.suites.FIRST_AGENTS
    assert suite.settings == envs.EnvSettings(
        collision="soft", on_target="restart", max_episode_steps=steps, obs_radius=5
    )
    for m, scenario in enumerate(suite):
        assert scenario.num_agents == max(counts) and scenario.goal_seed == suite.seeds[m]
        assert shape is None or scenario.grid.shape == shape
        assert scenario.goal_sequences is not None and len(scenario.goal_sequences) == scenario.num_agents
        assert all(np.array_equal(seq[0], goal) for seq, goal in zip(scenario.goal_sequences, scenario.goals))
    small = suite.instance(3, counts[0])
    assert small.num_agents == counts[0] and small.goal_sequences is not None
    assert all(np.array_equal(a, b) for a, b in zip(small.goal_sequences, suite[3].goal_sequences))


def test_entries_follow_the_benchmarks_configs() -> None:
    random = load_suite("pogema-lifelong-random")
    assert random.map_names[:2] == ("validation-random-seed-000", "validation-random-seed-001")
    assert set(random.seeds) == {0}
    warehouse = load_suite("pogema-lifelong-warehouse")
    assert warehouse.seeds == tuple(range(128)) and set(warehouse.map_names) == {"wfi_warehouse"}
    puzzles = load_suite("pogema-lifelong-puzzles")
    assert puzzles.seeds == tuple(s for s in range(10) for _ in range(16))  # seed-major
    assert puzzles.map_names[:17] == (*(f"puzzle-{i:02d}" for i in range(16)), "puzzle-00")
    movingai = load_suite("pogema-lifelong-movingai")
    assert movingai.map_names[0] == "Berlin_1_256_00" and movingai.map_names[-1] == "Paris_2_256_15"
    assert {s.info["source"]["commit"] for s in (random, warehouse)} == {pli.COMMIT}
    assert warehouse.info["source"]["maps"] == "algorithms/experiments/03-warehouse/maps.yaml"


def test_unknown_names_are_one_line_errors() -> None:
    with pytest.raises(SuiteError, match="unknown POGEMA lifelong suite 'pogema-lifelong-x'"):
        pl.load_lifelong_suite("pogema-lifelong-x")
    with pytest.raises(SuiteError, match="no recorded lifelong results for 'LaCAM'"):
        pl.recorded_lifelong_results("pogema-lifelong-random", "LaCAM")
    assert set(pl.SUITE_NAMES) <= set(envs.suites.SUITE_NAMES)


# --- the stored sequences against POGEMA 1.4.0's rule ----------------------------------------------


def sample(name: str, count: int = 4) -> list[int]:
    """`count` entries spread over the suite (the first and the last among them)."""
    return sorted({round(i * (len(load_suite(name)) - 1) / (count - 1)) for i in range(count)})


@pytest.mark.parametrize("name", pl.SUITE_NAMES)
def test_sampled_sequences_equal_a_regeneration_by_pogemas_rule(name: str) -> None:
    suite = load_suite(name)
    for m in sample(name):
        scenario = suite[m]
        regenerated = pl.pogema_goal_sequences(
            scenario.grid, scenario.starts, scenario.goals, suite.seeds[m], suite.settings.max_episode_steps
        )
        assert scenario.goal_sequences is not None
        for i, (ours, theirs) in enumerate(zip(regenerated, scenario.goal_sequences)):
            assert np.array_equal(ours, theirs), f"{scenario.name}: agent {i}"


def test_pogema_130s_rule_gives_other_sequences_on_random_maps() -> None:
    """POGEMA 1.3.0 kept a drawn goal equal to the agent's cell: another sequence whenever that happened."""
    suite = load_suite("pogema-lifelong-random")
    differ = repeats = 0
    for m in sample("pogema-lifelong-random", 6):
        scenario = suite[m]
        old = pl.pogema_goal_sequences(scenario.grid, scenario.starts, scenario.goals, 0, 256, rule="1.3.0")
        assert scenario.goal_sequences is not None
        differ += sum(not np.array_equal(a, b) for a, b in zip(old, scenario.goal_sequences))
        repeats += sum(int(np.all(seq[1:] == seq[:-1], axis=1).sum()) for seq in old)
    assert differ > 0 and repeats > 0  # 1.3.0's sequences hold a goal twice in a row, the stored ones never
    with pytest.raises(ValueError, match="rule must be one of"):
        pl.pogema_goal_sequences(suite[0].grid, suite[0].starts, suite[0].goals, 0, 256, rule="1.2")


@pytest.mark.parametrize("name", [n for n in pl.SUITE_NAMES if n != "pogema-lifelong-warehouse"])
def test_no_stored_goal_repeats_the_one_before_it(name: str) -> None:
    """POGEMA 1.4.0 redraws a component goal equal to the current one: no sequence holds a goal twice in a row."""
    for scenario in load_suite(name):
        assert scenario.goal_sequences is not None
        assert not any(np.all(seq[1:] == seq[:-1], axis=1).any() for seq in scenario.goal_sequences), scenario.name


def test_warehouse_cells_follow_its_encoding_and_pogemas_shuffled_lists() -> None:
    """'@' (the side blocks) hold the starts, '$' (beside the shelves) the goals, '!' neither; POGEMA shuffles both
    lists with the seed and then draws every goal from the shuffled goal list."""
    suite = load_suite("pogema-lifelong-warehouse")
    grid = suite[0].grid
    assert grid.possible_starts is not None and grid.possible_goals is not None
    assert (len(grid.possible_starts), len(grid.possible_goals)) == (192, 480)
    goals = {tuple(c) for c in grid.possible_goals.tolist()}
    for m in (0, 77, 127):
        scenario = suite[m]
        starts, goals_drawn = pl.possible_cell_orders(grid, m)
        assert np.array_equal(scenario.starts, starts[:192]) and np.array_equal(scenario.goals, goals_drawn[:192])
        assert scenario.goal_sequences is not None
        assert {tuple(c) for seq in scenario.goal_sequences for c in seq.tolist()} <= goals
    assert [tuple(c) for c in pl.possible_cell_orders(grid, 0)[1].tolist()] != sorted(goals)  # not row-major


@pytest.mark.parametrize("m", [0, 127])
def test_published_warehouse_scenarios_are_pogemas_on_the_other_text(m: int) -> None:
    """The benchmark's own warehouse scenarios equal POGEMA 1.4.0's on raw_data_LMAPF's text ('.' start or goal,
    '@' start, '$' goal), and the recorded results are impossible on them: RHCR's 32-agent throughput passes
    what the agents could reach alone. On the suite's instances no recorded result passes that bound."""
    published, suite = pl.load_published_warehouse(), load_suite("pogema-lifelong-warehouse")
    scenario = published[m]
    assert published.seeds[m] == suite.seeds[m] == m and scenario.goal_sequences is not None
    assert scenario.grid.free.tolist() == suite[m].grid.free.tolist() and scenario.grid != suite[m].grid
    again = pl.pogema_goal_sequences(scenario.grid, scenario.starts, scenario.goals, m, 256)
    assert all(np.array_equal(a, b) for a, b in zip(again, scenario.goal_sequences))
    rhcr = pl.recorded_lifelong_results("pogema-lifelong-warehouse", "RHCR")[(m, 32)].avg_throughput
    assert rhcr > pl.arrival_upper_bound(scenario, 256)[:32].sum() / 256
    assert rhcr <= pl.arrival_upper_bound(suite[m], 256)[:32].sum() / 256


@pytest.mark.parametrize("name", ["pogema-lifelong-random", "pogema-lifelong-movingai", "pogema-lifelong-puzzles"])
def test_no_recorded_result_passes_the_single_agent_bound(name: str) -> None:
    suite = load_suite(name)
    steps = suite.settings.max_episode_steps
    for m in sample(name, 8):
        bound = pl.arrival_upper_bound(suite[m], steps)
        for algorithm in pl.RECORDED_ALGORITHMS:
            for k in suite.agent_counts:
                result = pl.recorded_lifelong_results(name, algorithm).get((m, k))
                assert result is None or result.avg_throughput <= bound[:k].sum() / steps, (algorithm, m, k)


def test_some_recorded_maze_results_pass_the_bound_of_our_instances() -> None:
    """Found, not understood: on mazes 17 MATS-LP and 7 Follower rows at 8 agents pass the single-agent bound of
    these instances (under 1.3.0's sequences as well). Pinned here so that a change shows; docs/suites.md."""
    suite = load_suite("pogema-lifelong-mazes")
    over = {a: 0 for a in ("MATS-LP", "Follower", "RHCR")}
    for m, scenario in enumerate(suite):
        limit = pl.arrival_upper_bound(scenario, 128)[:8].sum() / 128
        for a in over:
            over[a] += pl.recorded_lifelong_results("pogema-lifelong-mazes", a)[(m, 8)].avg_throughput > limit
    assert over == {"MATS-LP": 17, "Follower": 7, "RHCR": 0}


def test_the_warehouse_quirk_is_kept_a_goal_may_repeat() -> None:
    """Under the quirk an agent may draw its own cell: the stored warehouse sequences hold such repeats, and the
    regeneration without the shift (a plain redraw) would give other sequences."""
    suite = load_suite("pogema-lifelong-warehouse")
    repeats = sum(
        int(np.all(seq[1:] == seq[:-1], axis=1).sum()) for sc in suite[:16] for seq in sc.goal_sequences or ()
    )
    assert repeats > 0
    scenario = suite[0]
    shifted = pl.pogema_goal_sequences(scenario.grid, scenario.starts, scenario.goals, 0, 256, obs_radius=0)
    assert any(not np.array_equal(a, b) for a, b in zip(shifted, scenario.goal_sequences or ()))


def test_one_cell_component_is_refused_where_pogema_would_draw_forever() -> None:
    grid = envs.Grid.from_string(".#.\n##.\n...")
    for rule in pl.GOAL_RULES:
        with pytest.raises(ValueError, match="one cell; POGEMA would draw its goals forever"):
            pl.pogema_goal_sequences(grid, np.array([[0, 0]]), np.array([[0, 0]]), 0, 16, rule=rule)
    two = pl.pogema_goal_sequences(grid, np.array([[0, 2]]), np.array([[1, 2]]), 0, 16)[0]
    assert len(two) > 1 and {tuple(c) for c in two.tolist()} <= {(0, 2), (1, 2), (2, 0), (2, 1), (2, 2)}


# --- small components -----------------------------------------------------------------------------


def test_small_component_instances_are_counted_as_the_issue_states() -> None:
    random = load_suite("pogema-lifelong-random")
    counts = [len(pl.small_component_instances(random, k)) for k in random.agent_counts]
    assert counts == [14, 25, 28, 31, 38, 42]  # 42 of 128 at 64 agents
    assert pl.small_component_instances(load_suite("pogema-lifelong-mazes"), 64) == ()
    flagged = pl.small_component_instances(random, 64)
    m = flagged[0]
    agents = pl.small_component_agents(random[m])
    labels = random[m].grid.components()
    for i in agents:
        r, c = random[m].starts[i]
        assert (labels == labels[r, c]).sum() <= pl.SMALL_COMPONENT_CELLS
    assert set(pl.small_component_instances(random, 8)) <= set(flagged)


# --- recorded results -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", pl.SUITE_NAMES)
def test_recorded_results_join_every_instance_mats_lp_part_of_them(name: str) -> None:
    suite = load_suite(name)
    everything = {(m, k) for m in range(len(suite)) for k in suite.agent_counts}
    for algorithm in pl.RECORDED_ALGORITHMS:
        results = pl.recorded_lifelong_results(name, algorithm)
        if algorithm == "MATS-LP" and name == "pogema-lifelong-warehouse":
            assert {suite.seeds[m] for m, _ in results} == set(range(50)) and len(results) == 50 * 6
        elif algorithm == "MATS-LP" and name == "pogema-lifelong-movingai":
            assert {suite.map_names[m][-2:] for m, _ in results} == {f"{i:02d}" for i in range(8)}
            assert len(results) == 64 * 4
        else:
            assert set(results) == everything, algorithm
        assert all(r.avg_throughput >= 0 and r.runtime > 0 for r in results.values())


def test_recorded_results_hold_the_benchmarks_numbers() -> None:
    rhcr = pl.recorded_lifelong_results("pogema-lifelong-random", "RHCR")[(0, 8)]
    assert rhcr.map_name == "validation-random-seed-000" and rhcr.seed == 0 and rhcr.num_agents == 8
    assert rhcr.avg_throughput == 0.5390625 and rhcr.runtime == pytest.approx(0.13362942618550733)
    warehouse = load_suite("pogema-lifelong-warehouse")
    mats = pl.recorded_lifelong_results("pogema-lifelong-warehouse", "MATS-LP")[(warehouse.seeds.index(25), 32)]
    assert mats.avg_throughput == 1.16796875 and mats.runtime == pytest.approx(183.64626035827678)


def test_summary_table_and_command(capsys: pytest.CaptureFixture[str]) -> None:
    rows = pl.recorded_summary()
    assert len(rows) == sum(len(EXPECTED[n][1]) for n in pl.SUITE_NAMES)
    random64 = next(r for r in rows if r.suite == "pogema-lifelong-random" and r.num_agents == 64)
    assert random64.small == 42 and random64.covered["MATS-LP"] == 128
    assert random64.means["RHCR"] > random64.means["Follower"]
    assert envs.suites.main(["lifelong-recorded"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == len(rows) + 2 and "| warehouse | 192 | 128 | 0 |" in out and "(50)" in out


# --- the importer: a small repository of one set, then the real one --------------------------------

_CONFIG = (
    "environment:\n  on_target: 'restart'\n  max_episode_steps: 16\n  collision_system: 'soft'\n"
    "  seed:\n    grid_search: [0, 1]\n  num_agents:\n    grid_search: [ 1, 2 ]\n  map_name: tiny\n"
)
_INSTANCES = (
    "algorithms:\n  RHCR:\n    name: RHCR\nenvironment:\n  collision_system: soft\n  max_episode_steps: 16\n"
    "  num_agents:\n    grid_search: [1, 2]\n  on_target: restart\nscenarios:\n"
    "  Scenario-000:\n    agents_xy: [[0, 0], [3,\n        3]]\n    map_name: tiny\n    seed: 0\n"
    "    targets_xy: [[[0, 1], [2, 2], [0,\n          0]], [[3, 2]]]\n"
    "  Scenario-001:\n    agents_xy: [[1, 0], [0, 3]]\n    map_name: tiny\n    seed: 1\n"
    "    targets_xy: [[[2, 0]], [[0, 2], [3, 3]]]\n"
)
_SPEC = pl.LifelongSet("pogema-lifelong-puzzles", "05-puzzles", "a tiny set")


def _fake_repo(root: Path) -> Path:
    """A checkout-shaped folder holding one small lifelong set: config, a 4x4 map, instances, results, LICENSE."""
    for path, text in (
        (_SPEC.config_path, _CONFIG),
        (_SPEC.maps_path, "tiny: |-\n  ....\n  .#..\n  ....\n  ....\n"),
        (_SPEC.instances_path, _INSTANCES),
        ("LICENSE", "the licence\n"),
    ):
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_text(text)
    for algorithm in pl.RECORDED_ALGORITHMS:
        records = [
            {"algorithm": algorithm, "env_grid_search": {"num_agents": k, "seed": s}, "metrics": _metrics(k)}
            for s in (0, 1)
            for k in (1, 2)
        ]
        (root / _SPEC.results_path(algorithm)).write_text(json.dumps(records))
    return root


def _metrics(k: int) -> dict[str, float]:
    return {"avg_throughput": 0.25 * k, "runtime": 0.5, "avg_agents_density": 0.1}


def test_import_round_trip_of_a_small_repository(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(pli, "SETS", {_SPEC.suite: _SPEC})
    repo, out = _fake_repo(tmp_path / "repo"), tmp_path / "out"
    argv = ["import-pogema-lifelong", "--repo", str(repo), "--out", str(out)]
    assert envs.suites.main(argv) == 0
    suite = pl.load_lifelong_suite(_SPEC.suite, out)
    assert len(suite) == 2 and suite.agent_counts == (1, 2) and suite.seeds == (0, 1)
    assert suite.settings.max_episode_steps == 16 and suite.settings.on_target == "restart"
    assert suite[0].starts.tolist() == [[0, 0], [3, 3]]
    assert [s.tolist() for s in suite[0].goal_sequences or ()] == [[[0, 1], [2, 2], [0, 0]], [[3, 2]]]
    assert suite.instance(1, 1).goal_sequences is not None and suite.instance(1, 1).goals.tolist() == [[2, 0]]
    results = pl.recorded_lifelong_results(_SPEC.suite, "Follower", out)
    assert results[(1, 2)].avg_throughput == 0.5 and results[(1, 2)].runtime == 0.5 and len(results) == 4
    assert (out / "LICENSE").read_text() == "the licence\n" and "Apache" in (out / "NOTICE").read_text()
    capsys.readouterr()
    assert envs.suites.main([*argv, "--check"]) == 0 and "DIFFERS" not in capsys.readouterr().out
    (repo / _SPEC.maps_path).write_text("tiny: |-\n  ....\n  ....\n  ....\n  ....\n")
    assert envs.suites.main([*argv, "--check"]) == 1 and "DIFFERS" in capsys.readouterr().out


BAD_REPOS = {
    "start-on-a-wall": ("instances", lambda t: t.replace("[[1, 0], [0, 3]]", "[[1, 1], [0, 3]]"), "on an obstacle"),
    "a-scenario-missing": ("instances", lambda t: t.split("  Scenario-001")[0], "not one per \\(map, seed\\)"),
    "a-field-missing": ("instances", lambda t: t.replace("    seed: 1\n", ""), "no field 'seed'"),
    "cells-not-pairs": ("instances", lambda t: t.replace("[[2, 0]]", "[[2, 0, 1]]"), "\\[row, col\\] pairs"),
    "too-few-agents": ("instances", lambda t: t.replace("[[1, 0], [0, 3]]", "[[1, 0]]"), "expected 2"),
    "not-a-scenario-line": ("instances", lambda t: t.replace("seed: 1\n", "seed: 1\n   junk\n"), "not a scenario"),
    "rules-disagree": ("instances", lambda t: t.replace("max_episode_steps: 16", "max_episode_steps: 8"), "says '16'"),
    "no-scenarios": ("instances", lambda t: t.replace("scenarios:", "other:"), "no top-level 'scenarios:'"),
    "results-not-a-list": ("results", lambda t: "{}", "expected a JSON list of result records"),
    "record-twice": ("results", lambda t: t.replace('"seed": 1}', '"seed": 0}'), "a second record"),
    "record-lacks-runtime": ("results", lambda t: t.replace('"runtime"', '"other"'), "KeyError: 'runtime'"),
    "throughput-not-a-number": ("results", lambda t: t.replace("0.5,", '"x",'), "finite non-negative numbers"),
    "unknown-rule": ("config", lambda t: t.replace("'restart'", "'again'"), "unknown on_target mode 'again'"),
}


@pytest.mark.parametrize("case", BAD_REPOS)
def test_import_of_a_malformed_repository_answers_in_one_line(tmp_path: Path, monkeypatch, capsys, case: str) -> None:
    monkeypatch.setattr(pli, "SETS", {_SPEC.suite: _SPEC})
    repo = _fake_repo(tmp_path / "repo")
    which, edit, message = BAD_REPOS[case]
    path = (
        repo
        / {"instances": _SPEC.instances_path, "results": _SPEC.results_path("MAMBA"), "config": _SPEC.config_path}[
            which
        ]
    )
    path.write_text(edit(path.read_text()))
    code = envs.suites.main(["import-pogema-lifelong", "--repo", str(repo), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith("python -m envs.suites import-pogema-lifelong: ")
    assert re.search(message, err), err


@pytest.mark.slow
@pytest.mark.skipif(not MIRROR.exists(), reason="no copy of the POGEMA benchmark repository (POGEMA_BENCHMARK_REPO)")
def test_committed_files_equal_an_import_from_the_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    assert pli.import_lifelong(MIRROR, check=True) == 0
    assert "DIFFERS" not in capsys.readouterr().out


def test_committed_folder_stays_small() -> None:
    assert sum(p.stat().st_size for p in pl.DATA_DIR.iterdir()) < 3 * 2**20


# --- damaged files: one SuiteError line each ----------------------------------------------------------


def _copy(tmp_path: Path) -> Path:
    """A copy of the committed puzzles file and results in `tmp_path`."""
    for name in (pl.set_path("pogema-lifelong-puzzles").name, pl.RESULTS_FILE):
        (tmp_path / name).write_bytes((pl.DATA_DIR / name).read_bytes())
    return pl.set_path("pogema-lifelong-puzzles", tmp_path)


def _rewritten(edit):
    """A damage that rewrites the decompressed document with `edit`."""

    def damage(path: Path) -> None:
        document = json.loads(gzip.decompress(path.read_bytes()))
        path.write_bytes(pl.gzip_text(json.dumps(edit(document))))

    return damage


def _bad_cell(document: dict) -> dict:
    document["entries"][0]["goals"][0][1] = 10_000
    return document


DAMAGES = {
    "missing": (lambda p: p.unlink(), "lifelong suite file missing; rebuild it with"),
    "not-gzip": (lambda p: p.write_text("{}"), "not a gzip file"),
    "truncated": (lambda p: p.write_bytes(p.read_bytes()[:-40]), "a truncated gzip file"),
    "trailing-data": (lambda p: p.write_bytes(p.read_bytes() + b"junk"), "followed by other data"),
    "not-json": (lambda p: p.write_bytes(pl.gzip_text("{not json")), "not valid JSON"),
    "binary": (lambda p: p.write_bytes(gzip.compress(b"\x00{}")), "a binary file"),
    "a-list": (lambda p: p.write_bytes(pl.gzip_text("[]")), "expected a lifelong suite file"),
    "other-format": (_rewritten(lambda d: {**d, "format": 99}), "of format 1"),
    "other-suite": (_rewritten(lambda d: {**d, "suite": "pogema-lifelong-random"}), "expected suite"),
    "lacks-entries": (_rewritten(lambda d: {k: v for k, v in d.items() if k != "entries"}), "malformed \\(KeyError"),
    "cell-off-the-map": (_rewritten(_bad_cell), "entry pogema-lifelong-puzzles/000 .*off the map"),
    "bad-map": (
        _rewritten(lambda d: {**d, "maps": {k: ["x" * len(v[0])] * len(v) for k, v in d["maps"].items()}}),
        "map 'puzzle-00': .*unknown character 'x'",
    ),
}


@pytest.mark.parametrize("case", DAMAGES)
def test_a_damaged_suite_file_is_one_error_line(tmp_path: Path, case: str) -> None:
    path = _copy(tmp_path)
    damage, message = DAMAGES[case]
    damage(path)
    with pytest.raises(SuiteError) as caught:
        pl.load_lifelong_suite("pogema-lifelong-puzzles", tmp_path)
    assert "\n" not in str(caught.value) and re.search(message, str(caught.value)), str(caught.value)


def test_a_file_inflating_past_the_bound_is_refused(tmp_path: Path, monkeypatch) -> None:
    path = _copy(tmp_path)
    monkeypatch.setattr(pl, "MAX_JSON_BYTES", 1000)
    with pytest.raises(SuiteError, match="decompresses to more than 1000 bytes; refused"):
        pl.read_gzip_json(path, "lifelong suite file")


def test_damaged_results_are_one_error_line(tmp_path: Path) -> None:
    _copy(tmp_path)
    results = tmp_path / pl.RESULTS_FILE
    document = json.loads(gzip.decompress(results.read_bytes()))
    document["results"]["pogema-lifelong-puzzles"]["RHCR"]["puzzle-00@99"] = [[2, 0.5, 1.0]]
    results.write_bytes(pl.gzip_text(json.dumps(document)))
    with pytest.raises(SuiteError, match="'puzzle-00@99' matches no entry"):
        pl.recorded_lifelong_results("pogema-lifelong-puzzles", "RHCR", tmp_path)
    del document["results"]["pogema-lifelong-puzzles"]["QMIX"]
    results.write_bytes(pl.gzip_text(json.dumps(document)))
    with pytest.raises(SuiteError, match="malformed \\(KeyError: 'QMIX'\\)"):
        pl.recorded_lifelong_results("pogema-lifelong-puzzles", "QMIX", tmp_path)


@pytest.mark.skipif(not POSIX, reason="needs FIFOs (POSIX)")
@pytest.mark.parametrize("kind, message", [("fifo", "a FIFO, not a regular file"), ("folder", "a folder")])
def test_something_other_than_a_file_is_refused_unopened(tmp_path: Path, kind: str, message: str) -> None:
    path = _copy(tmp_path)
    path.unlink()
    os.mkfifo(path) if kind == "fifo" else path.mkdir()
    with pytest.raises(SuiteError, match=message):
        pl.load_lifelong_suite("pogema-lifelong-puzzles", tmp_path)


@pytest.mark.parametrize("name, m", [("pogema-lifelong-random", 3), ("pogema-lifelong-mazes", 5), (pl.WAREHOUSE, 2)])
def test_the_env_draws_the_stored_sequences_from_the_entrys_seed(name, m):
    """The env's compiled draws (`MAPFEnv.upcoming_goals`, from the entry's goal_seed, without the stored lists)
    give the stored sequences: two implementations of POGEMA's rule, and the data, agree."""
    suite = load_suite(name)
    stored = suite[m]
    assert stored.goal_seed is not None and stored.goal_sequences is not None
    drawn = envs.Scenario(stored.grid, stored.starts, stored.goals, goal_seed=stored.goal_seed)
    env = envs.MAPFEnv(drawn, settings=suite.settings)
    env.reset(seed=0)
    ahead = env.upcoming_goals(8)
    for i in range(0, stored.num_agents, 7):
        sequence = stored.goal_sequences[i][1:9]
        assert np.array_equal(ahead[i, : len(sequence)], sequence)

"""The POGEMA benchmark's classic-MAPF suites: their files, their instances against real POGEMA 1.4.0, the
recorded LaCAM/SCRIMP results joined to them, the warehouse encoding, and the import from the benchmark."""

from __future__ import annotations

import hashlib
import json
import os
import re
from functools import cache
from pathlib import Path

import numpy as np
import pytest

import envs
from envs.generators import shortest_path_lengths
from envs.suites import SuiteError, load_suite
from envs.suites import pogema_benchmark as pb
from tests.hostile_files import POSIX, unblocked_fifo

INSTANCES_PATH = Path(__file__).parent / "data" / "pogema_benchmark_instances.json"
MIRROR = Path(os.environ.get("POGEMA_BENCHMARK_REPO", "/work/.mirror/Cognitive-AI-Systems+pogema-benchmark/repo"))

# name: (entries, agent counts, max_episode_steps, map shape or None when shapes vary, instances)
EXPECTED = {
    "pogema-random": (128, (8, 16, 24, 32, 48, 64), 128, None, 768),
    "pogema-mazes": (128, (8, 16, 24, 32, 48, 64), 128, None, 768),
    "pogema-warehouse": (128, (32, 64, 96, 128, 160, 192), 128, (33, 46), 768),
    "pogema-movingai": (128, (64, 128, 192, 256), 256, (64, 64), 512),
    "pogema-puzzles": (160, (2, 3, 4), 128, (5, 5), 480),
}


@cache
def recorded() -> dict:
    return json.loads(INSTANCES_PATH.read_text())


def instance_hash(scenario: envs.Scenario) -> str:
    """As tests/data/record_pogema_benchmark.py hashes POGEMA's instances."""
    text = json.dumps({"starts": scenario.starts.tolist(), "goals": scenario.goals.tolist()}, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def other_warehouse() -> envs.Grid:
    """The warehouse text of raw_data_MAPF/03-warehouse/maps.yaml, which the suite does not use."""
    data = json.loads(pb.set_path("pogema-warehouse").read_text())
    return envs.Grid.from_string("\n".join(data["other_encoding"]["map"]), name="wfi_warehouse (raw_data_MAPF)")


# --- the suites ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", pb.SUITE_NAMES)
def test_suite_has_the_benchmarks_entries_counts_and_rules(name: str) -> None:
    entries, counts, steps, shape, instances = EXPECTED[name]
    suite = load_suite(name)
    assert isinstance(suite, envs.Suite) and suite.name == name and len(suite) == entries
    assert suite.agent_counts == counts and len(suite) * len(counts) == instances
    assert suite.settings == envs.EnvSettings(
        collision="soft", on_target="nothing", max_episode_steps=steps, obs_radius=5
    )
    assert suite.placement == "pogema" and len(suite.map_names) == len(suite.seeds) == entries
    assert suite.info["source"]["commit"] == pb.COMMIT and suite.info["source"]["license"] == "Apache-2.0"
    for index, (sc, seed, map_name) in enumerate(zip(suite, suite.seeds, suite.map_names)):
        assert sc.num_agents == max(counts) and sc.grid.name == map_name
        assert sc.name == f"{name}/{index:03d} {map_name} (seed {seed})"
        assert shape is None or sc.grid.shape == shape
    # a slice keeps the rules and the counts
    head = suite[:3]
    assert (head.settings, head.agent_counts, head.placement) == (suite.settings, counts, "pogema")
    assert head.map_names == suite.map_names[:3]


def test_entries_follow_the_benchmarks_configs() -> None:
    random = load_suite("pogema-random")
    assert random.map_names == tuple(f"validation-random-seed-{i:03d}" for i in range(128))
    assert set(random.seeds) == {0}
    warehouse = load_suite("pogema-warehouse")
    assert set(warehouse.map_names) == {"wfi_warehouse"} and warehouse.seeds == tuple(range(128))
    puzzles = load_suite("pogema-puzzles")  # seed-major: the 16 maps of seed 0, then of seed 1, ...
    assert puzzles.map_names[:17] == tuple(f"puzzle-{i:02d}" for i in range(16)) + ("puzzle-00",)
    assert puzzles.seeds == tuple(s for s in range(10) for _ in range(16))
    movingai = load_suite("pogema-movingai")
    assert movingai.map_names[0] == "Berlin_1_256_00" and movingai.map_names[-1] == "Paris_2_256_15"


def test_warehouse_starts_on_the_side_cells_and_goals_beside_the_shelves() -> None:
    grid = load_suite("pogema-warehouse")[0].grid
    assert grid.has_possible_cells and len(grid.possible_starts) == 192 and len(grid.possible_goals) == 480
    text = grid.to_string().splitlines()
    assert text[1] == "!@@!@@!$$$$$$$$$$!$$$$$$$$$$!$$$$$$$$$$!@@!@@!" and set(text[0]) == {"!"}
    sc = load_suite("pogema-warehouse").instance(5, 32)
    starts, goals = {tuple(c) for c in grid.possible_starts.tolist()}, {tuple(c) for c in grid.possible_goals.tolist()}
    assert all(tuple(c) in starts for c in sc.starts.tolist()) and all(tuple(c) in goals for c in sc.goals.tolist())


def test_instance_is_pogemas_own_placement_for_that_count() -> None:
    suite = load_suite("pogema-mazes")
    sc = suite.instance(3, 16)
    assert sc == envs.pogema_scenario(grid=suite[3].grid, num_agents=16, seed=suite.seeds[3])
    assert sc.name == f"{suite[3].name}, 16 agents"
    # POGEMA's placement of k agents is the first k of a larger run (checked against POGEMA below)
    assert sc == suite[3].first(16)
    with pytest.raises(envs.ScenarioError, match="num_agents must be in 1..64"):
        suite.instance(3, 65)


def test_unknown_benchmark_names_and_missing_files() -> None:
    with pytest.raises(SuiteError, match="unknown POGEMA benchmark suite 'pogema-nope'"):
        pb.set_path("pogema-nope")
    with pytest.raises(SuiteError, match="benchmark suite file missing; rebuild it with"):
        load_suite("pogema-random", data_dir="/nonexistent")
    with pytest.raises(SuiteError, match="no recorded results for 'PRIMAL'"):
        pb.recorded_results("pogema-random", "PRIMAL")
    with pytest.raises(SuiteError, match="a suite's name, got a Suite"):
        pb.recorded_results(load_suite("pogema-random"), "DCC")  # type: ignore[arg-type]


# --- against real POGEMA 1.4.0 (tests/data/pogema_benchmark_instances.json) -----------------------


def test_recorded_data_covers_every_instance_of_every_set() -> None:
    data = recorded()
    assert data["info"]["pogema"] == "1.4.0" and set(data["sets"]) == set(pb.SUITE_NAMES)
    for name, (entries, counts, *_, instances) in EXPECTED.items():
        record = data["sets"][name]
        assert tuple(record["agent_counts"]) == counts and len(record["hashes"]) == entries
        assert sum(len(row) for row in record["hashes"]) == instances
        assert [tuple(e) for e in record["entries"]] == list(zip(load_suite(name).map_names, load_suite(name).seeds))


@pytest.mark.parametrize("name", pb.SUITE_NAMES)
def test_sampled_instances_equal_pogemas_cell_for_cell(name: str) -> None:
    suite = load_suite(name)
    samples = recorded()["sets"][name]["samples"]
    assert len(samples) >= 20
    for sample in samples:
        sc = suite.instance(sample["index"], sample["num_agents"])
        assert sc.starts.tolist() == sample["starts"] and sc.goals.tolist() == sample["goals"], sc.name


@pytest.mark.parametrize("name", pb.SUITE_NAMES)
def test_pogemas_smaller_counts_are_the_first_agents_of_its_larger_ones(name: str) -> None:
    # The issue expected otherwise; POGEMA 1.4.0 itself shows it: each count is placed separately, and
    # the k-agent instance is still the first k agents of the largest one.
    by_entry: dict[int, dict[int, dict]] = {}
    for sample in recorded()["sets"][name]["samples"]:
        by_entry.setdefault(sample["index"], {})[sample["num_agents"]] = sample
    for runs in by_entry.values():
        small, large = runs[min(runs)], runs[max(runs)]
        k = small["num_agents"]
        assert large["starts"][:k] == small["starts"] and large["goals"][:k] == small["goals"]


@pytest.mark.parametrize("name", pb.SUITE_NAMES)
def test_every_13th_entry_equals_pogema_at_every_count(name: str) -> None:
    suite = load_suite(name)
    record = recorded()["sets"][name]
    for index in range(0, len(suite), 13):
        for k, expected in zip(record["agent_counts"], record["hashes"][index]):
            assert instance_hash(suite.instance(index, k)) == expected, (index, k)


@pytest.mark.slow
@pytest.mark.parametrize("name", pb.SUITE_NAMES)
def test_every_instance_equals_pogema(name: str) -> None:
    suite = load_suite(name)
    record = recorded()["sets"][name]
    mismatched = [
        (index, k)
        for index, row in enumerate(record["hashes"])
        for k, expected in zip(record["agent_counts"], row)
        if instance_hash(suite.instance(index, k)) != expected
    ]
    assert not mismatched


def test_the_other_warehouse_encoding_also_equals_pogema_but_gives_other_instances() -> None:
    grid, suite = other_warehouse(), load_suite("pogema-warehouse")
    record = recorded()["sets"]["pogema-warehouse"]
    for index in range(0, len(suite), 13):
        for k, expected, used in zip(
            record["agent_counts"], record["other_encoding"]["hashes"][index], record["hashes"][index]
        ):
            sc = envs.pogema_scenario(grid=grid, num_agents=k, seed=suite.seeds[index])
            assert instance_hash(sc) == expected and expected != used


# --- the recorded results -----------------------------------------------------------------------


@pytest.mark.parametrize("name", pb.SUITE_NAMES)
@pytest.mark.parametrize("algorithm", pb.RECORDED_ALGORITHMS)
def test_recorded_results_join_every_instance(name: str, algorithm: str) -> None:
    suite = load_suite(name)
    results = pb.recorded_results(name, algorithm)
    assert set(results) == {(m, k) for m in range(len(suite)) for k in suite.agent_counts}
    for (m, k), result in results.items():
        assert (result.index, result.num_agents, result.algorithm, result.suite) == (m, k, algorithm, name)
        assert (result.map_name, result.seed) == (suite.map_names[m], suite.seeds[m])
        assert result.CSR in (0.0, 1.0) and 0.0 <= result.ISR <= 1.0 and (result.CSR == 1.0) <= (result.ISR == 1.0)
        assert result.SoC >= k and 1 <= result.makespan <= suite.settings.max_episode_steps
        assert set(result.metrics()) == {"CSR", "ISR", "SoC", "makespan", "ep_length"}


def test_recorded_results_hold_the_benchmarks_numbers() -> None:
    # raw_data_MAPF/01-random/LaCAM.json's first record and 03-warehouse/SCRIMP.json's, as written there
    first = pb.recorded_results("pogema-random", "LaCAM")[(0, 8)]
    assert (first.CSR, first.ISR, first.SoC, first.makespan, first.ep_length) == (1.0, 1.0, 82, 22, 21)
    lacam = pb.recorded_results("pogema-warehouse", "LaCAM")[(0, 32)]
    assert (lacam.SoC, lacam.makespan) == (1002, 50)
    # the summary: LaCAM's CSR 1.00 on random 64 agents, 0.91 on mazes 64, 1.00 on warehouse 192
    for name, k, csr in (("pogema-random", 64, 1.0), ("pogema-mazes", 64, 0.91), ("pogema-warehouse", 192, 1.0)):
        values = [r.CSR for (m, kk), r in pb.recorded_results(name, "LaCAM").items() if kk == k]
        assert round(float(np.mean(values)), 2) == csr


def _bound_violations(instances, results) -> tuple[int, int, int]:
    """(solved, SoC below the sum of shortest paths, makespan below the longest) over the recorded results.

    POGEMA counts an agent's cost as the steps until it last reached its goal, at least 1 (SoC adds one
    per agent), so a solved instance's SoC >= sum(max(d_i, 1)) and makespan >= max(d_i).
    """
    solved = soc_below = makespan_below = 0
    lengths: dict[int, np.ndarray] = {}
    for (m, k), result in results.items():
        if result.CSR != 1.0:
            continue
        if m not in lengths:
            lengths[m] = shortest_path_lengths(instances(m))
        d = lengths[m][:k]
        solved += 1
        soc_below += result.SoC < int(np.maximum(d, 1).sum())
        makespan_below += result.makespan < int(d.max())
    return solved, soc_below, makespan_below


@pytest.mark.slow
@pytest.mark.parametrize("name", pb.SUITE_NAMES)
def test_recorded_results_respect_the_lower_bounds_of_our_instances(name: str) -> None:
    suite = load_suite(name)
    for algorithm in pb.RECORDED_ALGORITHMS:
        solved, soc_below, makespan_below = _bound_violations(lambda m: suite[m], pb.recorded_results(name, algorithm))
        assert solved > 0 and soc_below == makespan_below == 0, (algorithm, soc_below, makespan_below)


def test_warehouse_results_were_made_on_the_encoding_the_suite_uses() -> None:
    # On raw_data_MAPF's text ('.', '$', '@') the recorded LaCAM runs would beat the shortest paths
    # 56 times in SoC and 478 times in makespan: impossible. On the experiments' text ('!', '@', '$'),
    # which the suite uses, never.
    suite, other = load_suite("pogema-warehouse"), other_warehouse()
    results = pb.recorded_results("pogema-warehouse", "LaCAM")
    assert _bound_violations(lambda m: suite[m], results) == (768, 0, 0)
    wrong = _bound_violations(lambda m: envs.pogema_scenario(grid=other, num_agents=192, seed=suite.seeds[m]), results)
    assert wrong == (768, 56, 478)


# --- the import from the benchmark repository ---------------------------------------------------


def test_maps_yaml_and_config_parsing() -> None:
    text = '"a": |-\n  ..#\n  .@$\nb: |-\n  !\n'
    assert pb.parse_maps_yaml(text, "maps.yaml") == {"a": ["..#", ".@$"], "b": ["!"]}
    with pytest.raises(SuiteError, match="maps.yaml:2: not a map header"):
        pb.parse_maps_yaml('"a": |-\nxx\n', "maps.yaml")
    config = (
        "environment:\n  on_target: 'nothing'\n  seed: 0\n  num_agents:\n    grid_search: [ 8, 16,\n 24 ]\n"
        "  map_name: wfi_warehouse\n"
    )
    assert pb._config_value(config, "on_target", "c") == "nothing"
    assert pb._config_value(config, "seed", "c") == 0
    assert pb._config_value(config, "num_agents", "c") == [8, 16, 24]
    assert pb._config_value(config, "map_name", "c") == "wfi_warehouse"
    with pytest.raises(SuiteError, match="no environment key 'collision_system'"):
        pb._config_value(config, "collision_system", "c")


@pytest.mark.skipif(not MIRROR.exists(), reason="no copy of the POGEMA benchmark repository (POGEMA_BENCHMARK_REPO)")
def test_committed_files_equal_an_import_from_the_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    assert pb.import_benchmark(MIRROR, check=True) == 0
    assert "DIFFERS" not in capsys.readouterr().out


# --- a malformed or hostile benchmark repository: one line, exit 2 (issue 24, item 3) ------------------------------

_CONFIG = (
    "environment:\n  collision_system: soft\n  on_target: nothing\n  max_episode_steps: 128\n"
    "  seed:\n    grid_search: [0, 1]\n  num_agents:\n    grid_search: [2, 3]\n  map_name: tiny\n"
)
_RECORD = {
    "env_grid_search": {"num_agents": 2, "seed": 0},
    "metrics": {"CSR": 1.0, "ISR": 1.0, "SoC": 6, "makespan": 3, "ep_length": 3},
}


def _fake_benchmark(root: Path) -> pb.BenchmarkSet:
    """A checkout-shaped folder holding one small set: its config, a 4x4 map and LaCAM and SCRIMP results."""
    spec = pb.BenchmarkSet("pogema-puzzles", "05-puzzles", "raw_data_MAPF/05-puzzles/maps.yaml", "a tiny set")
    folder = root / "raw_data_MAPF" / spec.folder
    folder.mkdir(parents=True)
    (root / spec.config_path).write_text(_CONFIG)
    (root / spec.maps_path).write_text("tiny: |-\n  ....\n  .#..\n  ....\n  ....\n")
    for algorithm in pb.RECORDED_ALGORITHMS:
        (root / spec.results_path(algorithm)).write_text(json.dumps([{"algorithm": algorithm, **_RECORD}]))
    return spec


BAD_BENCHMARKS = {
    "sound": (None, None, None),
    "results-not-json": ("results", lambda text: text[:-3], r"LaCAM.json: not valid JSON"),
    "results-not-a-list": ("results", lambda text: "{}", "expected a JSON list of result records, got dict"),
    "record-not-a-dict": ("results", lambda text: "[3]", r"record 0: not a benchmark result record \(TypeError"),
    "record-lacks-metrics": (
        "results",
        lambda text: text.replace('"metrics"', '"other"'),
        r"record 0: not a benchmark result record \(KeyError: 'metrics'\)",
    ),
    "record-of-another-algorithm": ("results", lambda text: text.replace("LaCAM", "Other"), "a record of 'Other'"),
    "record-metric-not-a-number": ("results", lambda text: text.replace("6", '"six"'), "must be finite numbers"),
    "record-seed-a-bool": ("results", lambda text: text.replace('"seed": 0', '"seed": true'), "seed and num_agents"),
    "config-counts-not-integers": ("config", lambda text: text.replace("[2, 3]", "[two]"), "num_agents must be"),
    "config-unknown-rule": ("config", lambda text: text.replace("soft", "nope"), "unknown collision rule 'nope'"),
    "config-lacks-a-key": ("config", lambda text: text.replace("on_target", "other"), "no environment key 'on_target'"),
    "map-missing": ("maps", lambda text: text.replace("tiny", "other"), "no map 'tiny'"),
    "map-bad-cell": ("maps", lambda text: text.replace(".#..", ".x.."), "unknown character 'x' at row 1, column 1"),
    "maps-not-yaml": ("maps", lambda text: text + "junk\n", r"maps.yaml:6: not a map header"),
    "config-binary": ("config", lambda text: "\x00" + text, "a binary file"),
}


@pytest.mark.parametrize("case", BAD_BENCHMARKS)
def test_import_of_a_malformed_benchmark_answers_in_one_line(tmp_path: Path, monkeypatch, capsys, case: str) -> None:
    spec = _fake_benchmark(tmp_path / "repo")
    monkeypatch.setattr(pb, "SETS", {spec.suite: spec})
    which, edit, message = BAD_BENCHMARKS[case]
    if which is not None:
        paths = {"results": spec.results_path("LaCAM"), "config": spec.config_path, "maps": spec.maps_path}
        path = tmp_path / "repo" / paths[which]
        path.write_text(edit(path.read_text()))
    argv = ["import-pogema-benchmark", "--repo", str(tmp_path / "repo"), "--out", str(tmp_path / "out")]
    code = envs.suites.main(argv)
    out, err = capsys.readouterr()
    if message is None:
        assert code == 0 and not err and pb.load_benchmark_suite(spec.suite, tmp_path / "out").agent_counts == (2, 3)
        return
    assert code == 2 and err.count("\n") == 1 and err.startswith("python -m envs.suites import-pogema-benchmark: ")
    assert re.search(message, err), err


@pytest.mark.skipif(not POSIX, reason="needs FIFOs and symbolic links (POSIX)")
@pytest.mark.parametrize(
    "kind, message",
    [("symlink-out", "outside the repository"), ("fifo", "a FIFO, not a regular file"), ("folder", "a folder")],
)
def test_import_reads_only_the_benchmarks_own_regular_files(
    tmp_path: Path, monkeypatch, capsys, kind: str, message: str
) -> None:
    spec = _fake_benchmark(tmp_path / "repo")
    monkeypatch.setattr(pb, "SETS", {spec.suite: spec})
    results = tmp_path / "repo" / spec.results_path("SCRIMP")
    results.unlink()
    if kind == "symlink-out":
        (tmp_path / "SCRIMP.json").write_text(json.dumps([{"algorithm": "SCRIMP", **_RECORD}]))
        results.symlink_to(tmp_path / "SCRIMP.json")
    elif kind == "fifo":
        os.mkfifo(results)  # never opened: a reader would block here
    else:
        results.mkdir()
    with unblocked_fifo(results) as fired:
        code = envs.suites.main(["import-pogema-benchmark", "--repo", str(tmp_path / "repo"), "--check"])
    assert not fired, "the importer blocked on a FIFO"
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err and "SCRIMP.json" in err, err

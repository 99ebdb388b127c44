"""envs.suites.user_files: a user's MovingAI files as a suite (its rules' step limit from the map's longest path,
its name, and the copy an eval folder keeps). The command line's side is in tests/test_cli.py."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from envs.grid import Grid
from envs.grid_tables import UNREACHABLE, reference_distance_tables
from envs.suites import user_files as uf
from envs.suites.movingai_benchmark import step_limit
from envs.suites.suite import SuiteError

MAP = "type octile\nheight 4\nwidth 5\nmap\n.....\n.@@..\n.....\n..T..\n"
SCEN = "version 1\n" + "".join(
    f"0\ttiny.map\t5\t4\t{sx}\t{sy}\t{gx}\t{gy}\t0\n" for sx, sy, gx, gy in ((0, 0, 4, 3), (4, 0, 0, 3), (0, 2, 4, 2))
)


def true_longest_path(free: np.ndarray) -> int:
    """The longest shortest path between two connected free cells, from a BFS out of every free cell."""
    cells = np.argwhere(free)
    dist = reference_distance_tables(free, cells)
    return int(dist[dist < UNREACHABLE].max())


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 8), st.integers(1, 8), st.data())
def test_the_longest_path_is_between_half_the_true_one_and_the_true_one(rows, cols, data):
    free = np.array(data.draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols))).reshape(rows, cols)
    assume(free.any())
    found, true = uf.longest_path(Grid(free)), true_longest_path(free)
    assert true / 2 <= found <= true


TREES = {
    "corridor": ".......\n######.\n.......\n.######\n.......",
    "plus": "####.####\n####.####\n.........\n####.####",  # row-major first cell: not an end of the longest
    "two parts": "..#.........\n..#####.####\n#######.####",  # the second part holds the longest path
    "one cell": "#.#",
}


@pytest.mark.parametrize("text", TREES.values(), ids=TREES.keys())
def test_the_longest_path_is_exact_on_trees_whatever_cell_comes_first(text):
    grid = Grid.from_string(text)
    assert uf.longest_path(grid) == true_longest_path(grid.free)


def test_the_step_limit_is_the_movingai_rule_on_the_maps_longest_path_and_bounded(monkeypatch):
    grid = Grid.from_movingai_text(MAP)
    rules = uf.user_settings(grid)
    assert (rules.collision, rules.on_target) == ("soft", "nothing")
    assert rules.max_episode_steps == step_limit(uf.longest_path(grid)) == 64
    monkeypatch.setattr(uf, "longest_path", lambda grid: 10**9)
    assert uf.user_settings(grid).max_episode_steps == uf.MAX_DEFAULT_STEPS


def files_in(tmp_path, scen: str | None = SCEN) -> uf.UserFiles:
    (tmp_path / "tiny.map").write_text(MAP)
    scens = []
    if scen is not None:
        (tmp_path / "tiny.scen").write_text(scen)
        scens = [tmp_path / "tiny.scen"]
    return uf.read_user_files(tmp_path / "tiny.map", scens)


def test_the_name_changes_with_any_byte_of_the_files_and_the_kind_of_placement(tmp_path):
    base = files_in(tmp_path)
    assert base.label == files_in(tmp_path).label and base.label.startswith("file:tiny@")
    others = {
        uf.UserFiles(base.map_source, base.map_text + "\n", base.scens).label,
        uf.UserFiles(base.map_source, base.map_text, ((base.scens[0][0], base.scens[0][1] + " "),)).label,
        uf.UserFiles(base.map_source, base.map_text).label,  # POGEMA's placement on the same map
        uf.UserFiles(base.map_source, base.map_text, base.scens * 2).label,
    }
    assert len(others) == 4 and base.label not in others
    moved = uf.UserFiles("/elsewhere/tiny.map", base.map_text, (("/x/renamed.scen", base.scens[0][1]),))
    assert moved.label == base.label  # where the files lie does not matter, their contents do


@pytest.mark.parametrize("scen", [SCEN, None], ids=["scen", "pogema"])
def test_the_folder_copy_gives_the_same_instances_and_keeps_the_largest_counts(tmp_path, scen):
    files = files_in(tmp_path, scen)
    uf.remember_in_folder(tmp_path / "out", files, agents=2, maps=1)
    uf.remember_in_folder(tmp_path / "out", files, agents=3, maps=2 if scen is None else 1)
    uf.remember_in_folder(tmp_path / "out", files, agents=1, maps=1)  # smaller: the larger ones are kept
    kept = uf.load_from_folder(files.label, tmp_path / "out")
    fresh = uf.user_suite(files, 3, len(kept))
    assert len(kept) == (2 if scen is None else 1) and kept.settings == fresh.settings
    for m in range(len(kept)):
        for k in (1, 3):
            assert kept.instance(m, k).starts.tolist() == fresh.instance(m, k).starts.tolist()
            assert kept.instance(m, k).goals.tolist() == fresh.instance(m, k).goals.tolist()


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda d: {**d, "map": {**d["map"], "text": d["map"]["text"].replace("..T..", "..@..")}}, "its files make"),
        (lambda d: {**d, "format": 2}, "not a user-files.json of mapf-hybrid eval (format must be 1)"),
        (lambda d: {**d, "agents": True}, "agents must be an integer >= 1"),
        (lambda d: {**d, "maps": 10**6}, "maps one in 1..1000"),
        (lambda d: {**d, "scens": [{"file": 3, "text": ""}]}, "each file must be an object"),
        (lambda d: [d], "format must be 1"),
        (lambda d: {k: v for k, v in d.items() if k != "map"}, "not a user-files.json of mapf-hybrid eval ('map')"),
    ],
)
def test_a_damaged_folder_copy_is_one_line(tmp_path, damage, message):
    files = files_in(tmp_path)
    uf.remember_in_folder(tmp_path, files, agents=3, maps=1)
    path = uf.folder_file(tmp_path)
    path.write_text(json.dumps(damage(json.loads(path.read_text()))))
    with pytest.raises(SuiteError) as caught:
        uf.load_from_folder(files.label, tmp_path)
    assert message in str(caught.value) and "\n" not in str(caught.value)
    path.write_text("{not json")
    with pytest.raises(SuiteError, match="not valid JSON"):
        uf.load_from_folder(files.label, tmp_path)

"""Grids and scenarios: parsing, round trips, MovingAI files, and an actionable error for every bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from envs.grid import read_text
from tests.hostile_files import POSIX, make_hostile, unblocked_fifo

try:
    import resource
except ImportError:  # not on Windows
    resource = None  # type: ignore[assignment]

MAP = "..#.\n....\n#..."


def test_text_round_trip_and_free_array():
    grid = envs.Grid.from_string(MAP)
    assert grid.shape == (3, 4) and grid.num_free == 10
    assert grid.free.dtype == bool and not grid.free[0, 2] and grid.free[0, 3]
    assert envs.Grid.from_string(grid.to_string()) == grid
    with pytest.raises(ValueError):
        grid.free[0, 0] = False  # read-only


@given(st.integers(1, 8), st.integers(1, 8), st.data())
def test_any_grid_round_trips_through_text(rows, cols, data):
    cells = data.draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols))
    grid = envs.Grid(np.array(cells, dtype=bool).reshape(rows, cols))
    assert envs.Grid.from_string(grid.to_string()) == grid


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "empty"),
        ("...\n..\n...", r"ragged rows: row 1 has 2 cells, row 0 has 3"),
        ("..x\n...", r"unknown character 'x' at row 0, column 2"),
    ],
)
def test_bad_map_text_is_refused(text, message):
    with pytest.raises(envs.GridError, match=message):
        envs.Grid.from_string(text)


def test_movingai_map_and_scen(tmp_path):
    (tmp_path / "m.map").write_text("type octile\nheight 3\nwidth 4\nmap\n..@.\n.T..\nG..S\n")
    scen = "version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\t5\n0\tm.map\t4\t3\t3\t0\t0\t2\t5\n"
    (tmp_path / "m.scen").write_text(scen)
    sc = envs.Scenario.from_movingai(tmp_path / "m.map", tmp_path / "m.scen")
    assert sc.grid.to_string() == "..#.\n.#..\n...."
    assert sc.starts.tolist() == [[0, 0], [0, 3]] and sc.goals.tolist() == [[2, 3], [2, 0]]
    assert envs.Scenario.from_movingai(tmp_path / "m.map", tmp_path / "m.scen", num_agents=1).num_agents == 1
    with pytest.raises(envs.ScenarioError, match="asked for 3 agents, the file has 2"):
        envs.Scenario.from_movingai(tmp_path / "m.map", tmp_path / "m.scen", num_agents=3)


@pytest.mark.parametrize(
    "text, message",
    [
        ("type octile\nheight 2\nwidth 2\n..\n..\n", "no 'map' line"),
        ("type octile\nheight x\nwidth 2\nmap\n..\n..\n", "integer 'height' and 'width'"),
        ("type octile\nheight 3\nwidth 2\nmap\n..\n..\n", "height 3, the map has 2 rows"),
        ("type octile\nheight 2\nwidth 3\nmap\n..\n..\n", "width 3, the map rows have 2"),
        ("type octile\nheight 2\nwidth 2\nmap\n.#\n..\n", r"unknown character '#' at row 0, column 1"),
    ],
)
def test_bad_movingai_maps_are_refused(tmp_path, text, message):
    path = tmp_path / "bad.map"
    path.write_text(text)
    with pytest.raises(envs.GridError, match=message):
        envs.Grid.from_movingai(path)


def test_bad_scen_lines_are_refused(tmp_path):
    (tmp_path / "m.map").write_text("type octile\nheight 2\nwidth 2\nmap\n..\n..\n")
    (tmp_path / "short.scen").write_text("version 1\n0 m.map 2 2 0 0\n")
    with pytest.raises(envs.ScenarioError, match=r"short.scen:2: expected 9 fields"):
        envs.Scenario.from_movingai(tmp_path / "m.map", tmp_path / "short.scen")
    (tmp_path / "size.scen").write_text("version 1\n0 m.map 3 2 0 0 1 1 2\n")
    with pytest.raises(envs.ScenarioError, match=r"size.scen:2: scenario is for a 2x3 map"):
        envs.Scenario.from_movingai(tmp_path / "m.map", tmp_path / "size.scen")


GRID = envs.Grid.from_string("..#.\n..#.\n....\n##..")


@pytest.mark.parametrize(
    "starts, goals, message",
    [
        ([(0, 0)], [(0, 1), (1, 1)], "starts and goals differ in length: 1 starts, 2 goals"),
        ([], [], "at least one agent"),
        ([(5, 0)], [(0, 1)], r"agent 0: start \(5, 0\) is off the 4x4 grid"),
        ([(0, 0)], [(0, -1)], r"agent 0: goal \(0, -1\) is off the 4x4 grid"),
        ([(0, 2)], [(0, 1)], r"agent 0: start \(0, 2\) is on an obstacle"),
        ([(0, 0)], [(3, 0)], r"agent 0: goal \(3, 0\) is on an obstacle"),
        ([(0, 0), (0, 0)], [(0, 1), (1, 1)], r"agents 0 and 1 share the start cell \(0, 0\)"),
        ([(0, 0), (1, 0)], [(0, 1), (0, 1)], r"agents 0 and 1 share the goal cell \(0, 1\)"),
        ([(0, 0)], [[1, 2, 3]], r"pairs"),
    ],
)
def test_bad_scenarios_are_refused(starts, goals, message):
    with pytest.raises(envs.ScenarioError, match=message):
        envs.Scenario(GRID, starts, goals)


def test_unreachable_goal_and_too_many_agents():
    split = envs.Grid.from_string("..#..")
    with pytest.raises(envs.ScenarioError, match=r"agent 0: goal \(0, 4\) is unreachable from start \(0, 0\)"):
        envs.Scenario(split, [(0, 0)], [(0, 4)])
    tiny = envs.Grid.from_string(".#.")
    with pytest.raises(envs.ScenarioError, match="3 agents but the grid has only 2 free cells"):
        envs.Scenario(tiny, [(0, 0), (0, 2), (0, 1)], [(0, 0), (0, 2), (0, 1)])


def test_first_k_and_dict_round_trip():
    sc = envs.Scenario(GRID, [(0, 0), (1, 0), (2, 0)], [(2, 3), (0, 3), (2, 2)], name="demo")
    assert sc.first(2).num_agents == 2 and sc.first(2).starts.tolist() == [[0, 0], [1, 0]]
    assert envs.Scenario.from_dict(sc.to_dict()) == sc
    with pytest.raises(envs.ScenarioError, match=r"1 <= k <= 3, got 4"):
        sc.first(4)


# --- POGEMA's special cells ---------------------------------------------------------------------

SPECIAL = ".@$!\n#..@\n$#!."


def test_special_cells_are_free_and_list_possible_starts_and_goals():
    grid = envs.Grid.from_string(SPECIAL)
    assert grid.free.tolist() == [[True] * 4, [False, True, True, True], [True, False, True, True]]
    # POGEMA 1.4's str_map_to_list: '.' and '@' may be starts, '.' and '$' goals, row by row; '!' neither
    assert grid.possible_starts.tolist() == [[0, 0], [0, 1], [1, 1], [1, 2], [1, 3], [2, 3]]
    assert grid.possible_goals.tolist() == [[0, 0], [0, 2], [1, 1], [1, 2], [2, 0], [2, 3]]
    assert grid.has_possible_cells
    assert grid.possible_starts.dtype == np.int64 and not grid.possible_starts.flags.writeable
    assert grid.to_string() == SPECIAL and envs.Grid.from_string(grid.to_string()) == grid
    assert "6 possible starts, 6 possible goals" in repr(grid)


def test_a_map_without_special_cells_has_no_lists_and_is_unchanged():
    grid = envs.Grid.from_string(MAP)
    assert grid.possible_starts is None and grid.possible_goals is None and not grid.has_possible_cells
    assert grid == envs.Grid(grid.free) and hash(grid) == hash(envs.Grid(grid.free))
    assert grid.to_string() == MAP


def test_possible_cells_take_part_in_equality():
    plain = envs.Grid.from_string("....\n....")
    restricted = envs.Grid.from_string("@..$\n....")
    assert np.array_equal(plain.free, restricted.free) and plain != restricted
    assert envs.Grid.from_string("@..$\n....") == restricted
    assert hash(envs.Grid.from_string("@..$\n....")) == hash(restricted)
    assert restricted != envs.Grid.from_string("$..@\n....")


@given(st.integers(1, 6), st.integers(1, 6), st.data())
def test_any_special_map_round_trips_through_text(rows, cols, data):
    text = "\n".join(
        "".join(data.draw(st.lists(st.sampled_from(".#@$!"), min_size=cols, max_size=cols))) for _ in range(rows)
    )
    grid = envs.Grid.from_string(text)
    special = any(ch in "@$!" for ch in text)
    assert grid.has_possible_cells == special
    assert grid.to_string() == (text if special else text.replace("@", ".").replace("$", ".").replace("!", "."))
    assert envs.Grid.from_string(grid.to_string()) == grid


@pytest.mark.parametrize(
    "starts, goals, message",
    [
        ([(0, 0)], None, "both possible_starts and possible_goals"),
        ([(0, 5)], [(0, 0)], r"possible_starts: cell \(0, 5\) is off the 2x2 grid"),
        ([(0, 0)], [(1, 1)], r"possible_goals: cell \(1, 1\) is blocked"),
        ([(0, 0), (0, 0)], [(0, 1)], r"possible_starts: cell \(0, 0\) is listed twice"),
        ([[0, 0, 0]], [(0, 1)], "pairs"),
    ],
)
def test_bad_possible_cells_are_refused(starts, goals, message):
    free = np.array([[True, True], [True, False]])
    with pytest.raises(envs.GridError, match=message):
        envs.Grid(free, possible_starts=starts, possible_goals=goals)


def test_pogema_letters_are_refused_with_a_hint():
    with pytest.raises(envs.GridError, match="unknown character 'a' at row 0, column 1.*letters"):
        envs.Grid.from_string(".a.\n.A.")


@settings(deadline=None)
@given(st.integers(1, 12), st.integers(1, 12), st.data())
def test_compiled_components_equal_the_reference(rows, cols, data):
    from envs.grid import connected_components, reference_connected_components

    cells = data.draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols))
    free = np.array(cells, dtype=bool).reshape(rows, cols)
    assert np.array_equal(connected_components(free), reference_connected_components(free))


# --- bad input to the parsers: one-line errors of the documented types (issue 11, items 8 and 9) -----------


def test_parser_inputs_that_used_to_crash_or_pass_silently(tmp_path):
    grid = envs.Grid.from_string("...\n...")
    with pytest.raises(envs.GridError, match="map text must be a str"):
        envs.Grid.from_string(None)
    with pytest.raises(envs.GridError, match="must be bool .* or 0/1, got <U1"):
        envs.Grid(np.array([["#", "."]]))  # was read as all free
    with pytest.raises(envs.ScenarioError, match="must be integer cells"):
        envs.Scenario(grid, [(0.7, 1.2)], [(1, 1)])  # was truncated to (0, 1)
    with pytest.raises(envs.ScenarioError, match="pairs of integers"):
        envs.Scenario(grid, [(0, 2**63)], [(1, 1)])  # was an OverflowError
    with pytest.raises(envs.ScenarioError, match="pairs of integers"):
        envs.Scenario(grid, [("0", "1")], [(1, 1)])
    mine = np.array([[0, 0]])
    envs.Scenario(grid, mine, [(1, 1)])
    mine[0, 0] = 1  # the caller's array stays the caller's (it was made read-only)
    (tmp_path / "m.map").write_bytes(b"type octile\nheight 1\nwidth 2\nmap\n.\xff\n")
    with pytest.raises(envs.GridError, match="not UTF-8"):
        envs.Grid.from_movingai(tmp_path / "m.map")
    (tmp_path / "m.map").write_text("type octile\nheight 1\nwidth 3\nmap\n...\n")
    (tmp_path / "m.scen").write_text("version 1\n0\tother.map\t3\t1\t0\t0\t2\t0\t2\n")
    with pytest.raises(envs.ScenarioError, match="names map 'other.map', not 'm.map'"):
        envs.Scenario.from_movingai(tmp_path / "m.map", tmp_path / "m.scen")
    for bad in (0, -1, "2", True):
        with pytest.raises(envs.ScenarioError, match="num_agents must be None or an integer >= 1"):
            envs.Scenario.from_movingai(tmp_path / "m.map", tmp_path / "m.scen", num_agents=bad)
    for data, message in [
        ({"starts": [], "goals": []}, "lacks map"),
        ([1, 2], "a mapping"),
        ({"map": 5, "starts": [[0, 0]], "goals": [[0, 1]]}, "map text must be a str"),
        ({"map": "..", "starts": [[0, 0]], "goals": [[0, 1]], "name": 3}, "name must be a str"),
    ]:
        with pytest.raises((envs.ScenarioError, envs.GridError), match=message):
            envs.Scenario.from_dict(data)


@settings(deadline=None)  # the first example compiles (or loads) numba kernels
@given(st.text(alphabet=".#@$!x \n\t", max_size=60))
def test_fuzz_map_text_only_raises_grid_errors(text):
    try:
        envs.Grid.from_string(text)
    except envs.GridError:
        pass


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(alphabet=".#@ab\n", max_size=12),
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(st.sampled_from(["map", "starts", "goals", "name", "x"]), inner, max_size=5)
    ),
    max_leaves=20,
)


@settings(deadline=None)  # the first example compiles (or loads) numba kernels
@given(_JSON)
def test_fuzz_scenario_dicts_only_raise_envs_errors(data):
    try:
        envs.Scenario.from_dict(data)
    except envs.EnvsError:
        pass


@settings(deadline=None)  # the first example compiles (or loads) numba kernels
@given(
    st.dictionaries(st.sampled_from(["map", "starts", "goals", "name"]), _JSON, max_size=4).map(
        lambda d: {"map": "...\n.#.\n...", "starts": [[0, 0]], "goals": [[2, 2]], **d}
    )
)
def test_fuzz_scenario_fields_only_raise_envs_errors(data):
    try:
        envs.Scenario.from_dict(data)
    except envs.EnvsError:
        pass


@settings(deadline=None)  # the first example compiles (or loads) numba kernels
@given(st.binary(max_size=120), st.binary(max_size=120))
def test_fuzz_movingai_files_only_raise_envs_errors(tmp_path_factory, map_bytes, scen_bytes):
    folder = tmp_path_factory.mktemp("fuzz")
    header = b"type octile\nheight 2\nwidth 3\nmap\n"
    for body in (map_bytes, header + map_bytes):
        (folder / "m.map").write_bytes(body)
        (folder / "m.scen").write_bytes(b"version 1\n" + scen_bytes)
        try:
            envs.Scenario.from_movingai(folder / "m.map", folder / "m.scen")
        except envs.EnvsError:
            pass


# --- hostile files and values: one-line errors of the project's own types (issue 24, items 3 and 5) --------------


def _one_line_error(error: type[Exception], call, match: str) -> str:
    """Run `call`, which must raise `error` with a one-line message matching `match`; the message."""
    with pytest.raises(error, match=match) as caught:
        call()
    message = str(caught.value)
    assert message and "\n" not in message and "\r" not in message
    return message


FILE_KINDS = {
    "symlink-inside": None,  # any link is followed: containment is the importers' business
    "symlink-loop": r"cannot read it \(Too many levels of symbolic links\)",
    "fifo": "a FIFO, not a regular file",
    "huge-sparse": r"larger than 16777216 bytes \(envs.grid.MAX_FILE_BYTES\)",
    "folder": "a folder, not a regular file",
    "missing": r"cannot read it \(No such file or directory\)",
    "binary": "a binary file",
    "not-utf8": "not UTF-8 text",
}


@pytest.mark.skipif(not POSIX, reason="needs FIFOs, symbolic links and /dev/zero (POSIX)")
@pytest.mark.parametrize("which", ["map", "scen"])
@pytest.mark.parametrize("kind", FILE_KINDS)
def test_file_loaders_refuse_what_is_not_a_small_text_file_in_one_line(tmp_path, kind, which):
    (tmp_path / "m.map").write_text("type octile\nheight 1\nwidth 2\nmap\n..\n")
    (tmp_path / "m.scen").write_text("version 1\n0\tm.map\t2\t1\t0\t0\t1\t0\t1\n")
    (tmp_path / "outside").mkdir()
    make_hostile(tmp_path / f"m.{which}", kind, tmp_path / "outside")
    with unblocked_fifo(tmp_path / f"m.{which}") as fired:
        load = lambda: envs.Scenario.from_movingai(tmp_path / "m.map", tmp_path / "m.scen")  # noqa: E731
        if FILE_KINDS[kind] is None:
            assert load().num_agents == 1
        else:
            _one_line_error(envs.GridError if which == "map" else envs.ScenarioError, load, FILE_KINDS[kind])
    assert not fired, "the loader blocked on a FIFO"


@pytest.mark.skipif(not POSIX or resource is None, reason="needs /dev/zero and resource limits (POSIX)")
def test_dev_zero_is_refused_unread():
    """In a process of at most 4 GiB, so that a loader reading /dev/zero fails this test, not the machine."""
    code = (
        "import envs\ntry:\n    envs.Grid.from_movingai('/dev/zero')\nexcept envs.GridError as exc:\n    print(exc)\n"
    )
    cap = 4 * 2**30
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parent.parent,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (cap, cap)),
    )
    assert (
        done.returncode == 0
        and done.stdout == "/dev/zero: a character device, not a regular file; give the path of a file\n"
    )


def test_a_file_path_is_named_on_one_line(tmp_path):
    path = tmp_path / "no\nsuch.map"
    _one_line_error(envs.GridError, lambda: envs.Grid.from_movingai(path), r"no\\nsuch.map: cannot read it")


def test_read_text_reads_at_most_the_limit(tmp_path):
    path = tmp_path / "m.map"
    path.write_text("x" * 11)
    assert read_text(path, envs.GridError, limit=11) == "x" * 11
    _one_line_error(envs.GridError, lambda: read_text(path, envs.GridError, limit=10), "larger than 10 bytes")
    path.write_text("type octile\nheight 1\nwidth 2\nmap\n..\n")
    for bad in (None, 3, b"m.map", ["m.map"], "a\0b"):
        _one_line_error(envs.GridError, lambda bad=bad: envs.Grid.from_movingai(bad), "file path")
        _one_line_error(envs.ScenarioError, lambda bad=bad: envs.Scenario.from_movingai(path, bad), "file path")


@pytest.mark.parametrize(
    "starts, message",
    [
        ([[2**70, 0]], "under 2..62 in size"),
        ([[-(2**63), 0]], "under 2..62 in size"),
        (np.array([[-(2**63), 0]]), "under 2..62 in size"),
        (np.array([[2**63, 0]], dtype=np.uint64), "under 2..62 in size"),
        ([[float("nan"), 0]], "integer cells"),
        ([[float("inf"), 0]], "integer cells"),
        ([[0.5, 0]], "integer cells"),
        ([[True, 0]], "got a bool"),
        (np.array([[True, False]]), "got bool values"),
        ([["0", "1"]], "got <U1 values"),
        ([[b"0", 1]], "got |S21 values"),
        ([[0, 1], [2]], "pairs of integers"),
        ([[[0, 1]]], r"shape \(1, 1, 2\)"),
        ([[1j, 0]], "complex128"),
        ("01", r"shape \(\)"),
        ({"a": 1}, r"shape \(\)"),
    ],
)
def test_cells_of_every_wrong_kind_are_refused_by_grids_and_scenarios(starts, message):
    free = np.ones((2, 2), dtype=bool)
    _one_line_error(envs.GridError, lambda: envs.Grid(free, possible_starts=starts, possible_goals=[[0, 0]]), message)
    _one_line_error(envs.ScenarioError, lambda: envs.Scenario(envs.Grid(free), starts, [[0, 0]]), message)


def test_integral_floats_stay_accepted_as_cells():
    grid = envs.Grid(np.ones((2, 2), dtype=bool), possible_starts=[[1.0, 0.0]], possible_goals=np.array([[0, 1]]))
    assert grid.possible_starts.tolist() == [[1, 0]]
    assert envs.Scenario(grid, [[0.0, 1.0]], [[1, 1]]).starts.tolist() == [[0, 1]]


def test_scen_coordinates_of_any_size_name_their_line():
    grid = envs.Grid.from_string("...\n...")
    for value in ("9" * 20, "-1", "3"):
        _one_line_error(
            envs.ScenarioError,
            lambda value=value: envs.Scenario.from_movingai_text(grid, "m.map", f"0 m.map 3 2 {value} 0 1 1 1"),
            rf"text:1: start x {value}, y 0 is off the 3x2 map",
        )
    _one_line_error(
        envs.ScenarioError,
        lambda: envs.Scenario.from_movingai_text(grid, "m.map", "0 m.map 3 2 0 0 1 " + "9" * 5000 + " 1"),
        "non-integer size or coordinates",  # past Python's 4300-digit limit of int()
    )


_ANY = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(-(2**80), 2**80)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=8)
    | st.complex_numbers(),
    lambda inner: st.lists(inner, max_size=4) | st.tuples(inner, inner) | st.dictionaries(st.text(max_size=2), inner),
    max_leaves=12,
)
_SCEN_TOKENS = st.sampled_from(["0", "1", "2", "3", "m.map", "x.map", "9" * 20, "-1", "1.5", "version", "", "\x00"])
_SCEN_TEXT = st.lists(st.lists(_SCEN_TOKENS, max_size=10).map("\t".join), max_size=4).map("\n".join)
_GRID = envs.Grid.from_string("...\n.#.")


def _only_envs_errors(call) -> None:
    """`call` either works or raises an `envs` error whose message is one line."""
    try:
        call()
    except envs.EnvsError as exc:
        assert "\n" not in str(exc) and "\r" not in str(exc), str(exc)


@settings(deadline=None, max_examples=200)  # the first example compiles (or loads) numba kernels
@given(_ANY, _ANY, _ANY)
def test_fuzz_grid_constructors_take_any_value(a, b, c):
    free = np.ones((2, 3), dtype=bool)
    _only_envs_errors(lambda: envs.Grid(a))
    _only_envs_errors(lambda: envs.Grid(free, name=c, possible_starts=a, possible_goals=b))
    _only_envs_errors(lambda: envs.Grid.from_string(a, name=b))
    _only_envs_errors(lambda: envs.Grid.from_movingai_text(a, name=b, source=c))
    _only_envs_errors(lambda: envs.Grid.from_obstacles(a))
    _only_envs_errors(lambda: envs.Grid.from_movingai(a))  # a str: a path, read only if a small regular file


@settings(deadline=None, max_examples=200)
@given(_ANY, _ANY, _ANY, st.one_of(_ANY, _SCEN_TEXT))
def test_fuzz_scenario_constructors_take_any_value(a, b, c, text):
    _only_envs_errors(lambda: envs.Scenario(_GRID, a, b, name=c))
    _only_envs_errors(lambda: envs.Scenario(a, [[0, 0]], [[0, 2]]))
    _only_envs_errors(lambda: envs.Scenario.from_movingai_text(_GRID, "m.map", text, a))
    _only_envs_errors(lambda: envs.Scenario.from_movingai_text(c, a, text, None, b, c))
    _only_envs_errors(lambda: envs.Scenario(_GRID, [[0, 0]], [[0, 2]]).first(a))
    _only_envs_errors(lambda: envs.Scenario.from_dict({"map": "...", "starts": a, "goals": b, "name": c}))

"""Generators: POGEMA's maps and placement against recorded POGEMA 1.4.0 output, the cooperative measure, labmaze."""

from __future__ import annotations

import ast
import json
import sys
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import envs
from envs.errors import GridError, ScenarioError
from envs.generators import (
    bottleneck_pairs,
    fill_empty_small_components,
    fill_small_components,
    forced_cells,
    grid_from_labmaze_text,
    max_placeable_agents,
    pogema_placement,
    pogema_possible_placement,
    pogema_scenario,
    shortest_path_lengths,
)
from envs.grid import Grid, connected_components
from envs.grid_tables import UNREACHABLE
from envs.scenario import Scenario

CASES_PATH = Path(__file__).parent / "data" / "pogema_cases.json"


def _distinct_cases() -> list[dict]:
    seen: dict[str, dict] = {}
    for case in json.loads(CASES_PATH.read_text()):
        seen.setdefault(json.dumps(case["config"], sort_keys=True), case)
    return list(seen.values())


CASES = _distinct_cases()


def _bfs(free: np.ndarray, source: tuple[int, int]) -> dict[tuple[int, int], int]:
    """Plain BFS as a dict of reached cells, an oracle independent of envs.grid_tables."""
    dist = {source: 0}
    queue = deque([source])
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            nxt = (r + dr, c + dc)
            if 0 <= nxt[0] < free.shape[0] and 0 <= nxt[1] < free.shape[1] and free[nxt] and nxt not in dist:
                dist[nxt] = dist[(r, c)] + 1
                queue.append(nxt)
    return dist


small_maps = arrays(bool, st.tuples(st.integers(2, 7), st.integers(2, 7)), elements=st.booleans())


# --- POGEMA: the recorded oracle ----------------------------------------------------------------


def test_oracle_has_thirty_distinct_configs() -> None:
    assert len(CASES) == 30


@pytest.mark.parametrize(
    "case", CASES, ids=lambda c: "size{size}-d{density}-a{num_agents}-s{seed}".format(**c["config"])
)
def test_random_map_matches_pogema(case: dict) -> None:
    sc = pogema_scenario(**case["config"])
    assert np.array_equal((~sc.grid.free).astype(int), np.array(case["obstacles"]))
    assert sc.starts.tolist() == case["starts"]
    assert sc.goals.tolist() == case["goals"]


@pytest.mark.parametrize("case", CASES[:10], ids=lambda c: f"seed{c['config']['seed']}")
def test_placement_on_given_map_matches_pogema(case: dict) -> None:
    # POGEMA's GridConfig(map=...) runs the same placement on the given obstacles with the same seed.
    grid = Grid.from_obstacles(np.array(case["obstacles"]))
    cfg = case["config"]
    sc = pogema_scenario(grid=grid, num_agents=cfg["num_agents"], seed=cfg["seed"])
    assert sc.grid == grid
    assert sc.starts.tolist() == case["starts"] and sc.goals.tolist() == case["goals"]


def test_defaults_are_the_papers_cooperative_setting() -> None:
    sc = envs.pogema_scenario()
    assert sc == pogema_scenario(size=16, density=0.3, num_agents=16, seed=0)
    assert sc.grid.shape == (16, 16) and sc.num_agents == 16


@settings(max_examples=100, deadline=None)
@given(free=small_maps, k=st.integers(1, 6), extra=st.integers(0, 6), seed=st.integers(0, 2**32))
def test_fewer_agents_are_the_first_agents_of_a_larger_run(free: np.ndarray, k: int, extra: int, seed: int) -> None:
    # A new start only goes into a component with no agent waiting for its goal, so the first k agents'
    # starts and goals do not depend on how many more come: POGEMA's num_agents=k equals first(k).
    n = k + extra
    if max_placeable_agents(free) < n:
        return
    starts, goals = pogema_placement(free, n, seed)
    assert pogema_placement(free, k, seed) == (starts[:k], goals[:k])


def test_first_k_of_a_pogema_scenario_is_pogemas_k_agent_scenario() -> None:
    for seed in range(10):
        assert pogema_scenario(num_agents=4, seed=seed) == pogema_scenario(num_agents=16, seed=seed).first(4)


# --- POGEMA: placement from possible starts and goals (the map's '@', '$', '!') ----------------


def _pogema_possible_positions(starts: list, goals: list, num_agents: int, seed: int) -> tuple[list, list]:
    """POGEMA 1.4's generate_from_possible_positions as it reads: shuffle both lists in place, take the first n."""
    starts, goals = list(starts), list(goals)
    rng = np.random.default_rng(seed)
    rng.shuffle(starts)
    rng.shuffle(goals)
    return starts[:num_agents], goals[:num_agents]


@settings(max_examples=100, deadline=None)
@given(
    cells=st.lists(st.tuples(st.integers(0, 9), st.integers(0, 9)), min_size=1, max_size=60, unique=True),
    split=st.data(),
    seed=st.integers(0, 2**32),
)
def test_possible_placement_is_pogemas_two_shuffles(cells: list, split: st.DataObject, seed: int) -> None:
    starts = split.draw(st.lists(st.sampled_from(cells), min_size=1, unique=True))
    goals = split.draw(st.lists(st.sampled_from(cells), min_size=1, unique=True))
    n = split.draw(st.integers(1, min(len(starts), len(goals))))
    assert pogema_possible_placement(np.array(starts), np.array(goals), n, seed) == _pogema_possible_positions(
        starts, goals, n, seed
    )
    # the shuffles do not depend on n: fewer agents are the first agents of a larger run
    more = pogema_possible_placement(np.array(starts), np.array(goals), min(len(starts), len(goals)), seed)
    assert pogema_possible_placement(np.array(starts), np.array(goals), n, seed) == (more[0][:n], more[1][:n])


def test_pogema_scenario_places_from_the_maps_possible_cells() -> None:
    grid = envs.Grid.from_string("@@@@@\n!!!!!\n$$$$$\n####!\n.....")
    for seed in range(20):
        sc = pogema_scenario(grid=grid, num_agents=5, seed=seed)
        expected = _pogema_possible_positions(
            [(0, c) for c in range(5)] + [(4, c) for c in range(5)],
            [(2, c) for c in range(5)] + [(4, c) for c in range(5)],
            5,
            seed,
        )
        assert (sc.starts.tolist(), sc.goals.tolist()) == tuple([list(cell) for cell in part] for part in expected)
        assert all(r in (0, 4) for r in sc.starts[:, 0]) and all(r in (2, 4) for r in sc.goals[:, 0])


def test_possible_placement_refuses_like_pogema() -> None:
    grid = envs.Grid.from_string("@@!\n$..")  # 4 possible starts, 3 possible goals
    assert pogema_scenario(grid=grid, num_agents=3, seed=1).num_agents == 3
    with pytest.raises(ScenarioError, match="4 possible starts and 3 possible goals"):
        pogema_scenario(grid=grid, num_agents=4, seed=1)
    with pytest.raises(ScenarioError, match="is unreachable from start"):  # POGEMA ignores components
        pogema_scenario(grid=envs.Grid.from_string("$#@\n.#."), num_agents=2, seed=0)


def test_an_empty_possible_list_falls_back_to_the_component_placement() -> None:
    # POGEMA uses the lists only when both are non-empty: a map of '@' and '!' places as if all were '.'
    grid = envs.Grid.from_string("@@!\n!@@")
    assert grid.possible_goals.size == 0
    plain = envs.Grid.from_string("...\n...")
    for seed in range(5):
        ours = pogema_scenario(grid=grid, num_agents=3, seed=seed)
        ref = pogema_scenario(grid=plain, num_agents=3, seed=seed)
        assert (ours.starts.tolist(), ours.goals.tolist()) == (ref.starts.tolist(), ref.goals.tolist())


# --- POGEMA: placement properties ---------------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(free=small_maps, num_agents=st.integers(1, 12), seed=st.integers(0, 2**32))
def test_placement_properties(free: np.ndarray, num_agents: int, seed: int) -> None:
    capacity = max_placeable_agents(free)
    if num_agents > capacity:
        with pytest.raises(ScenarioError, match=f"cannot place {num_agents} agents"):
            pogema_placement(free, num_agents, seed)
        return
    starts, goals = pogema_placement(free, num_agents, seed)
    assert len(starts) == len(goals) == num_agents
    cells = starts + goals
    assert len(set(cells)) == 2 * num_agents  # every cell is used once
    labels = connected_components(free)
    assert all(free[s] and labels[s] == labels[g] for s, g in zip(starts, goals))
    assert pogema_placement(free, num_agents, seed) == (starts, goals)


def test_capacity_is_half_of_each_component() -> None:
    free = Grid.from_string("...#.\n#####\n....#").free  # components of 3, 1 and 4 cells
    assert max_placeable_agents(free) == 1 + 0 + 2
    pogema_placement(free, 3, seed=0)
    with pytest.raises(ScenarioError, match=r"cannot place 4 agents.*at most 3.*OverflowError"):
        pogema_placement(free, 4, seed=0)


def test_overfull_random_map_raises_like_pogema() -> None:
    with pytest.raises(ScenarioError, match=r"cannot place 3 agents: .* at most 2"):
        pogema_scenario(size=2, density=0.0, num_agents=3, seed=0)


def test_goal_reachable_on_every_suite_like_map() -> None:
    for seed in range(50):
        sc = pogema_scenario(size=16, density=0.3, num_agents=16, seed=seed)
        lengths = shortest_path_lengths(sc)
        assert ((0 < lengths) & (lengths < UNREACHABLE)).all()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"size": 1}, r"size must be >= 2, got 1"),
        ({"size": 5000}, r"size must be <= 4096"),
        ({"size": 8.0}, r"size must be an integer, got 8\.0"),
        ({"density": 1.0}, r"density must be in \[0, 1\), got 1\.0"),
        ({"density": -0.1}, r"density must be in \[0, 1\)"),
        ({"density": "0.3"}, r"density must be a number"),
        ({"num_agents": 0}, r"num_agents must be >= 1, got 0"),
        ({"seed": -1}, r"seed must be >= 0, got -1"),
        ({"seed": 1.5}, r"seed must be an integer, got 1\.5"),
        ({"seed": True}, r"seed must be an integer, got True"),
        ({"seed": None}, r"seed must be an integer, got None"),
    ],
)
def test_bad_arguments(kwargs: dict, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        pogema_scenario(**kwargs)


def test_grid_and_size_together_are_refused() -> None:
    grid = Grid.from_string("....\n....")
    with pytest.raises(ScenarioError, match=r"either grid= or size=/density="):
        pogema_scenario(grid=grid, size=4)
    with pytest.raises(ScenarioError, match=r"grid must be an envs.Grid, got str"):
        pogema_scenario(grid="....")  # type: ignore[arg-type]


# --- shortest paths and the cooperative measure -------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(free=small_maps, seed=st.integers(0, 1000))
def test_forced_cells_are_exactly_the_cells_every_shortest_path_needs(free: np.ndarray, seed: int) -> None:
    # Oracle: a cell other than start and goal is on every shortest path iff blocking it lengthens the path.
    if max_placeable_agents(free) < 1:
        return
    sc = pogema_scenario(grid=Grid(free), num_agents=1, seed=seed)
    start, goal = (tuple(int(v) for v in sc.starts[0]), tuple(int(v) for v in sc.goals[0]))
    length = _bfs(free, start)[goal]
    forced = forced_cells(sc)[0]
    for cell in zip(*np.nonzero(free)):
        cell = (int(cell[0]), int(cell[1]))
        if cell in (start, goal):
            assert forced[cell]
            continue
        blocked = free.copy()
        blocked[cell] = False
        needed = _bfs(blocked, start).get(goal, np.inf) > length
        assert forced[cell] == needed, cell


def test_bottleneck_pairs_on_hand_made_maps() -> None:
    corridor = Grid.from_string("..#..\n.....\n..#..")  # one gap, column 2 row 1
    # two agents crossing the gap in opposite directions: forced through it, one pair
    crossing = Scenario(corridor, [(0, 0), (2, 4)], [(2, 3), (0, 1)])
    assert bottleneck_pairs(crossing) == 1
    # two agents staying on their own sides: no forced cell shared
    apart = Scenario(corridor, [(0, 0), (0, 4)], [(2, 0), (2, 4)])
    assert bottleneck_pairs(apart) == 0
    # an open room: many shortest paths, only starts and goals forced
    room = Grid.from_string("....\n....\n....\n....")
    assert bottleneck_pairs(Scenario(room, [(0, 0), (0, 3)], [(3, 3), (3, 0)])) == 0
    assert shortest_path_lengths(crossing).tolist() == [5, 5]


def test_forced_cells_in_a_corridor_are_all_its_cells() -> None:
    sc = Scenario(Grid.from_string("....."), [(0, 0)], [(0, 4)])
    assert forced_cells(sc)[0].all()


# --- filling small components -------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(
    free=arrays(bool, st.tuples(st.integers(2, 8), st.integers(2, 8)), elements=st.booleans()),
    min_size=st.integers(1, 6),
    data=st.data(),
)
def test_fill_small_components(free: np.ndarray, min_size: int, data: st.DataObject) -> None:
    cells = [(int(r), int(c)) for r, c in zip(*np.nonzero(free))]
    keep = data.draw(st.lists(st.sampled_from(cells), max_size=4)) if cells else []
    filled = fill_small_components(Grid(free), min_size, keep=keep).free
    assert not (filled & ~free).any()  # nothing opened
    assert all(filled[cell] for cell in keep)  # agents' cells kept
    before, after = connected_components(free), connected_components(filled)
    sizes = np.bincount(after[after >= 0], minlength=1)
    for label, size in enumerate(sizes[: after.max() + 1]):
        component = after == label
        assert size >= min_size or any(component[cell] for cell in keep)
    for label in range(before.max() + 1):  # components big enough stay whole
        component = before == label
        if component.sum() >= min_size:
            assert filled[component].all()


def test_fill_empty_small_components_keeps_agents() -> None:
    grid = Grid.from_string(".#...\n##...\n.#...\n#....")
    sc = Scenario(grid, [(0, 2)], [(3, 4)])
    filled = fill_empty_small_components(sc, 5)
    assert not filled.grid.free[0, 0] and not filled.grid.free[2, 0]
    assert filled.starts.tolist() == sc.starts.tolist() and filled.goals.tolist() == sc.goals.tolist()
    with pytest.raises(ScenarioError, match="min_size must be a positive integer"):
        fill_small_components(grid, 0)


# --- labmaze ------------------------------------------------------------------------------------


def test_labmaze_text_conversion() -> None:
    text = "*****\n* H *\n*PIG*\n*****\n"
    grid = grid_from_labmaze_text(text, name="t")
    assert grid.to_string() == "#####\n#...#\n#...#\n#####"
    with pytest.raises(GridError, match="ragged rows"):
        grid_from_labmaze_text("***\n**\n")
    with pytest.raises(GridError, match="empty"):
        grid_from_labmaze_text("\n")


def test_missing_labmaze_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    from envs.generators import labmaze_grid

    monkeypatch.setitem(sys.modules, "labmaze", None)
    with pytest.raises(ImportError, match=r"pip install mapf-hybrid\[maze\]"):
        labmaze_grid(0)


def test_labmaze_maze_with_the_papers_parameters() -> None:
    pytest.importorskip("labmaze")
    from envs.generators import labmaze_grid, labmaze_scenario

    grid = labmaze_grid(3)
    assert grid.shape == (15, 15)
    assert not grid.free[0].any() and not grid.free[-1].any() and not grid.free[:, 0].any()
    assert labmaze_grid(3) == grid  # deterministic
    sc = labmaze_scenario(3, num_agents=16)
    assert sc == pogema_scenario(grid=grid, num_agents=16, seed=3)
    with pytest.raises(GridError, match=r"a labmaze seed must be an integer"):
        labmaze_grid(-1)
    with pytest.raises(GridError, match=r"unknown labmaze parameters \['rooms'\]"):
        labmaze_grid(0, rooms=3)


# --- data flows one way -------------------------------------------------------------------------


def test_generators_and_suites_import_nothing_above_envs() -> None:
    root = Path(envs.__file__).parent
    files = list((root / "generators").glob("*.py")) + list((root / "suites").glob("*.py"))
    assert files
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            for name in names:
                assert name.split(".")[0] not in {"policies", "hybrid", "train"}, f"{path.name} imports {name}"

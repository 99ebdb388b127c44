"""The compiled core against POGEMA's own recordings, the plain-Python reference, and the invariants."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.core import make_workspace, random_rollout, step_agents
from envs.random import new_rng, py_random_below, py_random_u64, random_below, random_u64
from envs.reference import reference_step
from envs.rules import FINISH, NOTHING, PRIORITY, RANDOM_PRIORITY, SOFT, collision_code, on_target_code
from envs.validate import validate_transition


def _replay(case, use_reference: bool):
    free = np.array(case["obstacles"]) == 0
    goals = np.array(case["goals"], dtype=np.int64)
    n = len(goals)
    pos, active = np.array(case["starts"], dtype=np.int64), np.ones(n, dtype=bool)
    ws, arrived, rng = make_workspace(*free.shape, n), np.zeros(n, dtype=bool), np.zeros(1, dtype=np.uint64)
    col, mode = collision_code(case["collision"]), on_target_code(case["on_target"])
    for t, joint in enumerate(case["actions"]):
        acts = np.array(joint, dtype=np.int64)
        if use_reference:
            pos, active, _ = reference_step(free, goals, pos, active, acts, col, mode, [0])
        else:
            step_agents(free, goals, pos, active, acts, col, mode, rng, ws, arrived)
        assert pos.tolist() == case["positions"][t], f"positions differ at step {t + 1}"
        assert active.tolist() == case["active"][t], f"active flags differ at step {t + 1}"


def test_core_replays_every_pogema_episode(pogema_cases):
    assert len(pogema_cases) == 90
    for case in pogema_cases:
        _replay(case, use_reference=False)


def test_reference_replays_every_pogema_episode(pogema_cases):
    for case in pogema_cases:
        _replay(case, use_reference=True)


def test_random_generator_twins_agree():
    rng = new_rng(123)
    py = [int(rng[0])]
    for k in (1, 2, 5, 16, 1000, 2**31):
        for _ in range(20):
            assert random_below(rng, k) == py_random_below(py, k)
    assert int(random_u64(rng)) == py_random_u64(py)


@st.composite
def _situations(draw):
    rows, cols = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    free = np.array(draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols)), dtype=bool)
    free = free.reshape(rows, cols)
    cells = np.argwhere(free)
    if len(cells) == 0:
        free[0, 0] = True
        cells = np.argwhere(free)
    n = draw(st.integers(1, min(len(cells), 8)))
    perm = draw(st.permutations(range(len(cells))))
    starts = cells[list(perm[:n])]
    goals = cells[list(draw(st.permutations(range(len(cells))))[:n])]
    active = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
    steps = draw(st.lists(st.lists(st.integers(0, 4), min_size=n, max_size=n), min_size=1, max_size=6))
    collision = draw(st.sampled_from([RANDOM_PRIORITY, PRIORITY, SOFT]))
    on_target = draw(st.sampled_from([FINISH, NOTHING]))
    seed = draw(st.integers(0, 2**32))
    return free, starts.astype(np.int64), goals.astype(np.int64), active, steps, collision, on_target, seed


@settings(max_examples=400, deadline=None)
@given(_situations())
def test_core_agrees_with_reference_and_keeps_invariants(situation):
    free, starts, goals, active, steps, collision, on_target, seed = situation
    if on_target == FINISH:  # an agent standing on its goal has already left the grid
        active &= ~np.all(starts == goals, axis=1)
    n = len(starts)
    pos, act = starts.copy(), active.copy()
    rpos, ract = starts.copy(), active.copy()
    rng = new_rng(seed)
    py_rng = [int(rng[0])]
    ws, arrived = make_workspace(*free.shape, n), np.zeros(n, dtype=bool)
    for t, joint in enumerate(steps):
        acts = np.array(joint, dtype=np.int64)
        before_pos, before_act = pos.copy(), act.copy()
        count = step_agents(free, goals, pos, act, acts, collision, on_target, rng, ws, arrived)
        rpos, ract, rarrived = reference_step(free, goals, rpos, ract, acts, collision, on_target, py_rng)
        assert np.array_equal(pos, rpos) and np.array_equal(act, ract) and np.array_equal(arrived, rarrived)
        assert count == int(arrived.sum())
        assert int(rng[0]) == py_rng[0]
        validate_transition(free, goals, before_pos, before_act, pos, act, on_target, step=t + 1)
        assert np.all(ws.occupant == -1) and np.all(ws.claim_count == 0), "scratch not restored"


def test_random_priority_resolves_contention_both_ways():
    """Two agents aiming at one cell: each wins in some steps, and exactly one moves each time."""
    free = np.ones((1, 3), dtype=bool)
    goals = np.array([[0, 0], [0, 2]], dtype=np.int64)  # goals they start on the other side of
    wins = {0: 0, 1: 0}
    rng = new_rng(7)
    for _ in range(200):
        pos = np.array([[0, 0], [0, 2]], dtype=np.int64)
        act = np.ones(2, dtype=bool)
        ws, arrived = make_workspace(1, 3, 2), np.zeros(2, dtype=bool)
        step_agents(free, goals + 5, pos, act, np.array([4, 3]), RANDOM_PRIORITY, FINISH, rng, ws, arrived)
        moved = [pos[0, 1] == 1, pos[1, 1] == 1]
        assert sum(moved) == 1
        wins[0 if moved[0] else 1] += 1
    assert wins[0] > 60 and wins[1] > 60


def test_priority_lets_a_follower_move_only_behind_the_leader():
    free = np.ones((1, 3), dtype=bool)
    goals = np.array([[0, 2], [0, 1]], dtype=np.int64) + 10
    ws, arrived, rng = make_workspace(1, 3, 2), np.zeros(2, dtype=bool), new_rng(0)
    leader_first = np.array([[0, 1], [0, 0]], dtype=np.int64)  # agent 0 leads at (0,1), agent 1 follows
    step_agents(free, goals, leader_first, np.ones(2, bool), np.array([4, 4]), PRIORITY, FINISH, rng, ws, arrived)
    assert leader_first.tolist() == [[0, 2], [0, 1]]
    follower_first = np.array([[0, 0], [0, 1]], dtype=np.int64)  # agent 0 follows agent 1
    step_agents(free, goals, follower_first, np.ones(2, bool), np.array([4, 4]), PRIORITY, FINISH, rng, ws, arrived)
    assert follower_first.tolist() == [[0, 0], [0, 2]]


def test_soft_moves_a_rotation_and_blocks_a_swap():
    free = np.ones((2, 2), dtype=bool)
    goals = np.full((4, 2), 9, dtype=np.int64)
    ws, arrived, rng = make_workspace(2, 2, 4), np.zeros(4, dtype=bool), new_rng(0)
    pos = np.array([[0, 0], [0, 1], [1, 1], [1, 0]], dtype=np.int64)  # a 4-cycle, clockwise
    step_agents(free, goals, pos, np.ones(4, bool), np.array([4, 2, 3, 1]), SOFT, FINISH, rng, ws, arrived)
    assert pos.tolist() == [[0, 1], [1, 1], [1, 0], [0, 0]]
    pos = np.array([[0, 0], [0, 1]], dtype=np.int64)
    step_agents(
        free,
        goals[:2],
        pos,
        np.ones(2, bool),
        np.array([4, 3]),
        SOFT,
        FINISH,
        rng,
        make_workspace(2, 2, 2),
        arrived[:2],
    )
    assert pos.tolist() == [[0, 0], [0, 1]]


def test_finished_agent_leaves_the_grid_and_blocks_no_one():
    free = np.ones((1, 3), dtype=bool)
    goals = np.array([[0, 2], [0, 1]], dtype=np.int64)
    pos, act = np.array([[0, 0], [0, 2]], dtype=np.int64), np.ones(2, dtype=bool)
    ws, arrived, rng = make_workspace(1, 3, 2), np.zeros(2, dtype=bool), new_rng(0)
    step_agents(free, goals, pos, act, np.array([0, 3]), PRIORITY, FINISH, rng, ws, arrived)
    assert act.tolist() == [True, False] and arrived.tolist() == [False, True]
    for expected in ([0, 1], [0, 2]):  # agent 0 walks through the cell where agent 1 finished
        step_agents(free, goals, pos, act, np.array([4, 4]), PRIORITY, FINISH, rng, ws, arrived)
        assert pos[0].tolist() == expected
    assert act.tolist() == [False, False] and arrived.tolist() == [True, False]


def test_an_arriving_agent_blocks_until_the_step_ends():
    """Within the step it arrives, a finishing agent still holds its cell (as in POGEMA)."""
    free = np.ones((1, 3), dtype=bool)
    goals = np.array([[0, 1], [0, 2]], dtype=np.int64)
    pos, act = np.array([[0, 0], [0, 1]], dtype=np.int64), np.ones(2, dtype=bool)
    ws, arrived, rng = make_workspace(1, 3, 2), np.zeros(2, dtype=bool), new_rng(0)
    step_agents(free, goals, pos, act, np.array([4, 4]), PRIORITY, FINISH, rng, ws, arrived)
    assert pos.tolist() == [[0, 0], [0, 2]] and act.tolist() == [True, False]


def test_random_rollout_counts_agent_steps():
    free = np.ones((8, 8), dtype=bool)
    goals = np.array([[7, 7], [0, 0]], dtype=np.int64)
    pos = np.array([[0, 0], [7, 7]], dtype=np.int64)
    act = np.ones(2, dtype=bool)
    steps = random_rollout(free, goals, pos, act, 10, RANDOM_PRIORITY, NOTHING, new_rng(1), make_workspace(8, 8, 2))
    assert steps == 20

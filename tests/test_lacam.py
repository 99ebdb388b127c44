"""LaCAM (policies.lacam): the kernel against its plain-Python twin, plans against the validator and a brute-force
search over joint states, LaCAM*'s costs against Dijkstra's, the plan played under every rule, the agent."""

from __future__ import annotations

import heapq
import itertools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import envs
import hybrid
from envs.random import new_rng
from envs.rules import FINISH, NOTHING
from envs.validate import validate_episode
from policies import LaCAMPolicy, PolicyError, lacam_search
from policies.lacam import GONE
from policies.lacam.reference import reference_lacam
from policies.linear_policy import FEATURE_NAMES, NUM_FEATURES, load_linear, save_linear
from policies.shipped import LINEAR_CLASSIC_CHECKPOINT
from tests.conftest import random_scenario
from tests.test_policies import situations

RULES = ("random_priority", "priority", "soft")


# --- an independent oracle: the joint-state graph of a tiny instance ---------------------------------


def joint_graph(free, goals, starts, finish, rotations):
    """Root, goal test, and successors with their sum-of-loss costs of the classic MAPF joint-state graph."""
    rows, cols = free.shape
    goal = [int(r) * cols + int(c) for r, c in goals]

    def moves(cell):
        r, c = divmod(cell, cols)
        out = [cell]
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            if 0 <= r + dr < rows and 0 <= c + dc < cols and free[r + dr, c + dc]:
                out.append((r + dr) * cols + c + dc)
        return out

    def successors(config):
        occupant = {cell: i for i, cell in enumerate(config) if cell != GONE}
        for nxt in itertools.product(*[[GONE] if cell == GONE else moves(cell) for cell in config]):
            on = [cell for cell in nxt if cell != GONE]
            if len(set(on)) < len(on):
                continue
            follows = {i: occupant[b] for i, b in enumerate(nxt) if b != GONE and b in occupant and occupant[b] != i}
            if any(follows.get(j) == i for i, j in follows.items()):
                continue  # a swap
            if not rotations and any(_cycle(follows, i) for i in follows):
                continue
            cost = sum(
                1 for i in range(len(config)) if config[i] != GONE and (config[i] != goal[i] or nxt[i] != goal[i])
            )
            yield (tuple(GONE if finish and nxt[i] == goal[i] else nxt[i] for i in range(len(nxt))), cost)

    root = tuple(
        GONE if finish and (int(r) * cols + int(c)) == goal[i] else int(r) * cols + int(c)
        for i, (r, c) in enumerate(starts)
    )
    done = lambda config: all(cell == GONE or cell == goal[i] for i, cell in enumerate(config))  # noqa: E731
    return root, done, successors


def _cycle(follows, start):
    seen, i = set(), start
    while i in follows and i not in seen:
        seen.add(i)
        i = follows[i]
    return i == start and i in seen


def optimal_cost(free, goals, starts, finish=False, rotations=True):
    """Least sum of loss to the goal configuration (Dijkstra), None when unreachable, and the states seen."""
    root, done, successors = joint_graph(free, goals, starts, finish, rotations)
    best = {root: 0}
    heap = [(0, root)]
    while heap:
        cost, config = heapq.heappop(heap)
        if cost > best[config]:
            continue
        if done(config):
            return cost, len(best)
        for nxt, step in successors(config):
            if cost + step < best.get(nxt, 1 << 60):
                best[nxt] = cost + step
                heapq.heappush(heap, (cost + step, nxt))
    return None, len(best)


def plan_steps(result):
    """The plan as validate_episode reads it: positions and active flags after each step."""
    return list(result.positions[1:]), list(result.active[1:])


def check_plan(free, goals, starts, result, finish):
    on_target = FINISH if finish else NOTHING
    positions, active = plan_steps(result)
    validate_episode(free, goals, starts, positions, active, on_target)
    assert np.array_equal(result.positions[0], starts)
    if result.solved:
        last = result.cells[-1]
        cols = free.shape[1]
        assert all(c == GONE or c == g for c, g in zip(last, goals[:, 0] * cols + goals[:, 1]))


# --- the kernel and its twin ---------------------------------------------------------------------------


SWITCHES = st.fixed_dictionaries({key: st.booleans() for key in ("finish", "anytime", "rotations", "swap")})


@settings(max_examples=250, deadline=None)
@given(situations(max_side=6, max_agents=8), SWITCHES, st.integers(1, 400), st.data())
def test_the_kernel_agrees_with_the_reference(situation, switches, node_limit, data):
    free, starts, goals, active, seed = situation
    priority = np.array(data.draw(st.lists(st.integers(0, 5), min_size=len(goals), max_size=len(goals))))
    options = dict(node_limit=node_limit, priority=priority, **switches)
    rng = new_rng(seed)
    got = lacam_search(free, goals, starts, active, rng=rng, **options)
    ref = reference_lacam(free, goals, starts, active, seed=seed, **options)
    fields = ("status", "solved", "nodes", "iterations", "cost")
    assert [getattr(got, f) for f in fields] == [getattr(ref, f) for f in fields]
    assert np.array_equal(got.cells, ref.cells)
    assert int(rng[0]) == ref.rng  # draw for draw
    if active.all() and got.status != "unreachable":
        check_plan(free, goals, starts, got, switches["finish"])


WEIGHTS = st.lists(st.floats(-3, 3, allow_nan=False, width=32), min_size=NUM_FEATURES, max_size=NUM_FEATURES)


@settings(max_examples=120, deadline=None)
@given(situations(max_side=6, max_agents=8), SWITCHES, st.integers(1, 300), WEIGHTS)
def test_the_learned_order_agrees_with_the_reference(situation, switches, node_limit, weights):
    free, starts, goals, active, seed = situation
    options = dict(node_limit=node_limit, weights=np.array(weights), **switches)
    rng = new_rng(seed)
    got = lacam_search(free, goals, starts, active, rng=rng, **options)
    ref = reference_lacam(free, goals, starts, active, seed=seed, **options)
    fields = ("status", "solved", "nodes", "iterations", "cost")
    assert [getattr(got, f) for f in fields] == [getattr(ref, f) for f in fields]
    assert np.array_equal(got.cells, ref.cells) and int(rng[0]) == ref.rng
    if active.all() and got.status != "unreachable":
        check_plan(free, goals, starts, got, switches["finish"])


@settings(max_examples=60, deadline=None)
@given(situations(max_side=7, max_agents=10), SWITCHES)
def test_weights_on_progress_alone_give_the_distance_order_draw_for_draw(situation, switches):
    free, starts, goals, active, seed = situation
    progress = np.zeros(NUM_FEATURES)
    progress[FEATURE_NAMES.index("progress")] = 1.0
    runs = []
    for weights in (None, progress):
        rng = new_rng(seed)
        runs.append((lacam_search(free, goals, starts, active, rng=rng, weights=weights, **switches), int(rng[0])))
    (plain, plain_rng), (learned, learned_rng) = runs
    assert np.array_equal(plain.cells, learned.cells) and plain_rng == learned_rng
    assert (plain.nodes, plain.iterations, plain.cost) == (learned.nodes, learned.iterations, learned.cost)


# --- plans: valid, complete, LaCAM* optimal ---------------------------------------------------------------


@settings(max_examples=80, deadline=None)
@given(situations(max_side=4, max_agents=3), st.booleans(), st.booleans(), st.booleans())
def test_complete_and_anytime_optimal_on_tiny_instances(situation, finish, rotations, swap):
    """Solved exactly when the joint-state graph has a path to the goals; LaCAM* exhausts it to the least cost."""
    free, starts, goals, _, seed = situation
    best, states = optimal_cost(free, goals, starts, finish, rotations)
    limit = 10 * states + 10
    options = dict(finish=finish, rotations=rotations, swap=swap, rng=seed, node_limit=limit)
    learned = lacam_search(free, goals, starts, weights=load_linear(LINEAR_CLASSIC_CHECKPOINT), **options)
    assert learned.solved == (best is not None)  # any candidate order keeps LaCAM complete
    plain = lacam_search(free, goals, starts, **options)
    assert plain.solved == (best is not None), (plain.status, best)
    if best is None:
        assert plain.status in ("no_solution", "unreachable")
    else:
        check_plan(free, goals, starts, plain, finish)
        assert plain.cost >= best
    star = lacam_search(free, goals, starts, anytime=True, **options)
    if best is not None:
        assert star.status == "optimal" and star.cost == best and star.first_cost >= best
        check_plan(free, goals, starts, star, finish)


@pytest.mark.parametrize("finish", [False, True])
def test_plans_on_random_maps_are_valid_and_solved(finish):
    rng = np.random.default_rng(7)
    for _ in range(40):
        side = int(rng.integers(6, 9))
        sc = random_scenario(rng, side, side, 0.2, int(rng.integers(2, 7)))
        result = lacam_search(
            sc.grid.free, sc.goals, sc.starts, finish=finish, rng=int(rng.integers(100)), node_limit=5000
        )
        assert result.solved, result.status
        check_plan(sc.grid.free, sc.goals, sc.starts, result, finish)


def test_a_siding_lets_one_agent_step_aside_and_a_corridor_is_refused():
    middle = envs.Grid.from_string("###.###\n.......").free
    goals, starts = np.array([[1, 6], [1, 0]]), np.array([[1, 0], [1, 6]])
    result = lacam_search(middle, goals, starts, rng=0)
    assert result.solved and result.status == "solved"
    check_plan(middle, goals, starts, result, False)
    ends = envs.Grid.from_string(".#####.\n.......").free  # the pockets are beside the goals: the one who steps
    assert lacam_search(ends, goals, starts, rng=0).status == "no_solution"  # aside is shut in, unless it
    leaving = lacam_search(ends, goals, starts, rng=0, finish=True)  # leaves the grid at its goal
    assert leaving.solved
    check_plan(ends, goals, starts, leaving, True)
    assert (
        optimal_cost(ends, goals, starts)[0] is None and optimal_cost(ends, goals, starts, finish=True)[0] is not None
    )
    corridor = envs.Grid.from_string(".....").free
    stuck = lacam_search(corridor, [[0, 4], [0, 0]], [[0, 0], [0, 4]], rng=0)
    assert not stuck.solved and stuck.status == "no_solution" and stuck.length >= 0
    walled = envs.Grid.from_string("..#..").free
    assert lacam_search(walled, [[0, 4]], [[0, 0]]).status == "unreachable"


def test_same_seed_same_plan_and_budgets_stop_the_search():
    sc = envs.pogema_scenario(size=32, density=0.2, num_agents=64, seed=0)
    args = (sc.grid.free, sc.goals, sc.starts)
    first, again = lacam_search(*args, rng=3), lacam_search(*args, rng=3)
    assert first.solved and np.array_equal(first.cells, again.cells) and first.nodes == again.nodes
    check_plan(*args, first, False)
    capped = lacam_search(*args, rng=3, node_limit=5)
    assert capped.status == "node_limit" and not capped.solved and capped.nodes == 5
    check_plan(*args, capped, False)  # the path to the configuration nearest the goals
    timed = lacam_search(*args, rng=3, time_budget=1e-9)
    assert timed.status == "time_budget" and not timed.solved
    star = lacam_search(*args, rng=3, anytime=True, node_limit=first.nodes * 20)
    assert star.solved and star.cost <= star.first_cost == first.cost
    check_plan(*args, star, False)
    extra = [lacam_search(*args, rng=3, anytime=True, extra_nodes=500, time_budget=None) for _ in range(2)]
    assert extra[0].status == "node_limit" and extra[0].solved and np.array_equal(extra[0].cells, extra[1].cells)
    assert first.nodes + 500 <= extra[0].nodes <= first.nodes + 500 + 256 * 5  # checked every 256 iterations
    assert extra[0].cost <= extra[0].first_cost == first.cost
    with pytest.raises(PolicyError, match="extra_nodes"):
        lacam_search(*args, extra_nodes=0)


def test_bad_budgets_are_refused():
    free = envs.Grid.from_string("...").free
    for kwargs in ({"node_limit": 0}, {"node_limit": 2.5}, {"time_budget": -1.0}, {"time_budget": True}):
        with pytest.raises(PolicyError):
            lacam_search(free, [[0, 2]], [[0, 0]], **kwargs)
    with pytest.raises(PolicyError):
        LaCAMPolicy(node_limit=0)
    with pytest.raises(PolicyError, match="share a cell"):
        lacam_search(free, [[0, 2], [0, 1]], [[0, 0], [0, 0]])


@pytest.mark.parametrize(
    "free, goals, positions, match",
    [
        ("...", [[0, 2]], [[0, -1]], r"position \(0, -1\) is not a free cell"),  # negative: no wrap-around
        ("...", [[0, 2]], [[1, 0]], r"position \(1, 0\) is not a free cell"),
        (".#.", [[0, 2]], [[0, 1]], r"position \(0, 1\) is not a free cell"),
        ("...", [[0, 3]], [[0, 0]], r"goal \(0, 3\) is not a free cell"),
        ("...", [[0, 2.0]], [[0, 0]], "goals must be \\(n, 2\\) integer cells"),
        ("...", [[0, 2]], [[0.5, 0]], "positions must be \\(n, 2\\) integer cells"),
        ("...", [[0, 2]], [[0, 0], [0, 1]], "do not fit 1 goals"),
        (None, [[0, 2]], [[0, 0]], "free must be a 2-D bool map"),
    ],
)
def test_direct_calls_with_bad_cells_are_refused_before_any_kernel(free, goals, positions, match):
    grid = np.array([[1, 1, 1]]) if free is None else envs.Grid.from_string(free).free
    with pytest.raises(PolicyError, match=match):
        lacam_search(grid, goals, positions)


# --- the agent in the env --------------------------------------------------------------------------------


def play(sc, agent, env_seed=0):
    """One episode; the positions and active flags after each step (validated) and the metrics."""
    env = envs.MAPFEnv(sc, **agent.settings.env_kwargs())
    env.reset(seed=env_seed)
    positions, active = [], []
    while True:
        _, _, terminated, truncated, info = env.step(agent.act(env))
        positions.append(info["positions"])
        active.append(info["active"])
        if terminated or truncated:
            validate_episode(sc.grid.free, sc.goals, sc.starts, positions, active, env.world.on_target)
            return info["metrics"]


@pytest.mark.parametrize("collision", RULES)
@pytest.mark.parametrize("on_target", ["nothing", "finish"])
def test_one_plan_solves_easy_episodes_under_every_rule(collision, on_target):
    """Played in lockstep (soft) or by the agents' own clocks (the others): the first plan is played to its end."""
    rules = envs.EnvSettings(collision=collision, on_target=on_target, max_episode_steps=128)
    for seed in range(4):
        sc = envs.pogema_scenario(size=16, density=0.2, num_agents=12, seed=seed)
        agent = LaCAMPolicy(seed=0, settings=rules)
        metrics = play(sc, agent)
        assert metrics["CSR"] == 1.0 and agent.plans == 1 and agent.last_plan_info["solved"]
        if collision == "soft":
            assert metrics["makespan"] == agent.last_plan_info["length"]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from(RULES), st.sampled_from(["nothing", "finish"]))
def test_plans_are_played_to_the_goals_on_random_maps(seed, collision, on_target):
    rng = np.random.default_rng(seed)
    side = int(rng.integers(5, 9))
    sc = random_scenario(rng, side, side, 0.25, int(rng.integers(2, 9)))
    assume(not np.array_equal(sc.starts, sc.goals))  # else the episode is over at reset
    finish, rotations = on_target == "finish", collision == "soft"
    plan = lacam_search(sc.grid.free, sc.goals, sc.starts, finish=finish, rotations=rotations, rng=0, node_limit=5000)
    rules = envs.EnvSettings(collision=collision, on_target=on_target, max_episode_steps=max(8, 4 * plan.length))
    agent = LaCAMPolicy(seed=0, settings=rules, node_limit=5000)
    metrics = play(sc, agent, env_seed=seed)
    if plan.solved:
        assert metrics["CSR"] == 1.0 and agent.plans == 1


def test_a_state_the_plan_cannot_explain_is_planned_again():
    rules = envs.EnvSettings(collision="soft", on_target="nothing", max_episode_steps=64)
    sc = envs.pogema_scenario(size=16, density=0.2, num_agents=8, seed=1)
    env = envs.MAPFEnv(sc, **rules.env_kwargs())
    env.reset(seed=0)
    agent = LaCAMPolicy(seed=0, settings=rules)
    for _ in range(3):
        env.step(agent.act(env))
    assert agent.plans == 1 and np.array_equal(agent.act(env), agent.act(env))  # asked twice: same answer
    state = env.get_state()
    env.reset(seed=0)
    env.step(np.zeros(8, dtype=np.int64))  # step 1 again, everyone on the start
    agent.act(env)
    assert agent.plans == 2 and agent.last_plan_info["step"] == 1
    env.set_state(state)
    assert play_on(env, agent)["CSR"] == 1.0


def play_on(env, agent):
    while True:
        *_, terminated, truncated, info = env.step(agent.act(env))
        if terminated or truncated:
            return info["metrics"]


def test_without_a_solution_the_agent_falls_back_to_pibt():
    rules = envs.EnvSettings(collision="soft", on_target="nothing", max_episode_steps=96)
    sc = envs.pogema_scenario(size=16, density=0.2, num_agents=24, seed=2)
    agent = LaCAMPolicy(seed=0, settings=rules, node_limit=3)
    metrics = play(sc, agent)
    assert agent.plans == 1 and agent.last_plan_info["status"] == "node_limit"
    assert agent.last_plan_info["fallback"] == "pibt" and metrics["ISR"] > 0.5


def test_the_registry_builds_lacam_with_overrides():
    rules = envs.EnvSettings(collision="soft", on_target="nothing")
    agent = hybrid.make_agent("lacam:node_limit=500,anytime=true,time_budget=none", seed=1, settings=rules)
    assert isinstance(agent, LaCAMPolicy) and agent.node_limit == 500 and agent.anytime and agent.time_budget is None
    assert agent.settings == rules


@pytest.mark.parametrize("collision, on_target", [("soft", "nothing"), ("random_priority", "finish")])
def test_the_benchmark_random_set_is_solved(collision, on_target):
    """POGEMA's random maps, 32x32 at density 0.2 with 64 agents (the benchmark records LaCAM's CSR 1.00 there):
    every one of seeds 0..9 solved with one plan."""
    rules = envs.EnvSettings(collision=collision, on_target=on_target, max_episode_steps=256)
    for seed in range(10):
        sc = envs.pogema_scenario(size=32, density=0.2, num_agents=64, seed=seed)
        agent = LaCAMPolicy(seed=0, settings=rules)
        assert play(sc, agent)["CSR"] == 1.0 and agent.plans == 1, seed


def test_the_learned_order_plays_valid_episodes_and_bad_orders_are_refused(tmp_path):
    rules = envs.EnvSettings(collision="soft", on_target="nothing", max_episode_steps=128)
    sc = envs.pogema_scenario(size=14, density=0.25, num_agents=20, seed=3)
    learned = hybrid.make_agent("lacam:order=learned", seed=0, settings=rules)
    assert learned.order == "learned" and play(sc, learned)["CSR"] == 1.0  # validated
    plain = play(sc, hybrid.make_agent("lacam", seed=0, settings=rules))
    progress = np.zeros(NUM_FEATURES)
    progress[FEATURE_NAMES.index("progress")] = 1.0
    save_linear(tmp_path / "progress", progress)
    same = play(sc, LaCAMPolicy(seed=0, settings=rules, order=str(tmp_path / "progress")))
    assert same == plain  # an order by progress alone is LaCAM's own
    for bad, match in ((3, "order must be"), ("", "order must be"), (str(tmp_path / "none"), "cannot read")):
        with pytest.raises(PolicyError, match=match):
            LaCAMPolicy(order=bad)
    with pytest.raises(PolicyError, match="finite"):
        lacam_search(sc.grid.free, sc.goals, sc.starts, weights=np.full(NUM_FEATURES, np.nan))


def test_the_default_node_limit_binds_only_where_configurations_are_expensive():
    """100,000 on every instance of every shipped suite (their plans are those of the old fixed default); far fewer
    on a packed map (a 16x16 map full of 181 agents: ~6 s per 1,000 configurations, ~10 minutes at 100,000)."""
    from envs.suites import suite_agent_counts
    from policies.lacam import DEFAULT_NODE_LIMIT, MIN_NODE_LIMIT, default_node_limit

    for name in ("cooperative-16x16", "labmaze-15x15", "pogema-random", "pogema-mazes", "pogema-warehouse"):
        suite = envs.load_suite(name)
        for scenario in suite:
            for k in suite_agent_counts(suite):
                assert default_node_limit(k, int(scenario.grid.free.sum())) == DEFAULT_NODE_LIMIT, (name, k)
    assert MIN_NODE_LIMIT <= default_node_limit(181, 181) <= 2_000
    assert default_node_limit(10_000, 10_000) == MIN_NODE_LIMIT
    assert default_node_limit(0, 0) == DEFAULT_NODE_LIMIT


def test_lacam_policy_without_a_node_limit_plans_with_the_default_one(monkeypatch):
    import policies.lacam.policy as lacam

    seen = []

    def spy(agents: int, free_cells: int) -> int:
        seen.append((agents, free_cells))
        return 2

    monkeypatch.setattr(lacam, "default_node_limit", spy)
    scenario = random_scenario(np.random.default_rng(3), rows=6, cols=6, density=0.1, num_agents=4)
    env = envs.MAPFEnv(scenario, observation_type="MAPF", on_target="nothing", collision="soft")
    obs, _ = env.reset(seed=0)
    agent = LaCAMPolicy(seed=0)
    assert agent.node_limit is None
    agent.act(obs)
    assert seen == [(4, int(scenario.grid.free.sum()))] and agent.last_plan_info["nodes"] <= 2 + 1
    assert LaCAMPolicy(seed=0, node_limit=7).node_limit == 7

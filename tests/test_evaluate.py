"""The evaluation runner: seeds, plans, one episode, the log, resume, workers (tiny hand-made suites, fast)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from envs.settings import EnvSettings
from hybrid.eval import agents, evaluate
from hybrid.eval.evaluate import (
    EpisodeFailed,
    EpisodeLog,
    EvalPlan,
    EvaluationError,
    episode_seed,
    read_episodes,
    run_episode,
    run_evaluation,
)

TINY_MAPS = [
    """
    .....
    .#.#.
    .....
    .#.#.
    .....
    """,
    """
    ..#..
    .....
    #.#.#
    .....
    ..#..
    """,
    """
    .....
    .....
    ..#..
    .....
    .....
    """,
]
TINY_STARTS = [(0, 0), (4, 4), (0, 4), (4, 0)]
TINY_GOALS = [(4, 4), (0, 0), (4, 0), (0, 4)]


def tiny_suite() -> list[envs.Scenario]:
    """Three 5x5 maps, 4 agents each crossing to the opposite corner."""
    return [
        envs.Scenario(envs.Grid.from_string(text), TINY_STARTS, TINY_GOALS, name=f"tiny/{i}")
        for i, text in enumerate(TINY_MAPS)
    ]


class GreedyPolicy:
    """A stand-in plugin that reads the MAPF observation itself (as a user's would): each active agent steps
    to a neighbour closer to its goal (BFS), ties broken by the seed."""

    def __init__(self, seed: int = 0, patience: int = 0):
        self.seed = seed
        self.patience = patience
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def act(self, obs) -> np.ndarray:
        from policies import goal_distances

        r = obs["obstacles"].shape[-1] // 2
        padded = obs["global_obstacles"]
        free = padded[r : padded.shape[0] - r, r : padded.shape[1] - r] == 0
        positions, goals = obs["global_xy"] - r, obs["global_target_xy"] - r
        dist = goal_distances(free, goals)
        rows, cols = free.shape
        out = np.zeros(len(positions), dtype=np.int64)
        for i, (row, col) in enumerate(positions):
            if not obs["active"][i]:
                continue
            best = [
                a
                for a in range(1, 5)
                if 0 <= row + envs.MOVES[a][0] < rows
                and 0 <= col + envs.MOVES[a][1] < cols
                and dist[i, row + envs.MOVES[a][0], col + envs.MOVES[a][1]] < dist[i, row, col]
            ]
            out[i] = best[int(self.rng.integers(len(best)))] if best else 0
        return out


_ENV_DEFECT = {"armed": False}  # set by TeleportingPolicy, read by the patched env step of the `tiny` fixture


class TeleportingPolicy(GreedyPolicy):
    """Stands in for an env defect (an agent acting from observations cannot break the rules): at step 2 it
    arms the `tiny` fixture's patched env step, which then moves agent 0 two cells at once."""

    def act(self, obs) -> np.ndarray:
        _ENV_DEFECT["armed"] = int(obs["step"][0]) == 2
        return super().act(obs)


def defective_env_step(monkeypatch) -> None:
    """Patch the env's step so that, once armed by TeleportingPolicy, it moves agent 0 to (2, 2)."""
    import envs.env

    real = envs.env.advance

    def advance(world, state, actions, ws, arrived):
        out = real(world, state, actions, ws, arrived)
        if _ENV_DEFECT["armed"]:
            _ENV_DEFECT["armed"] = False
            state.positions[0] = (2, 2)
        return out

    monkeypatch.setattr(envs.env, "advance", advance)


@pytest.fixture
def tiny(monkeypatch):
    """Suite "tiny" and algorithms "greedy" and "teleport" registered for the test (inherited by forked workers)."""
    defective_env_step(monkeypatch)
    evaluate.register_suite("tiny", tiny_suite)
    with agents.registered("greedy", GreedyPolicy), agents.registered("teleport", TeleportingPolicy):
        yield tiny_suite()
    evaluate.unregister_suite("tiny")


def plan(**kw) -> EvalPlan:
    base = dict(suite="tiny", maps=3, agents=(2, 4), algos=("greedy", "random"), seed=0)
    return EvalPlan(**{**base, **kw})


def strip_timings(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in ("decision_time", "wall_time")}


# --- seeds and plans ----------------------------------------------------------------------------


def test_episode_seed_formula():
    assert episode_seed(0, 0, 4) == 4
    assert episode_seed(0, 3, 8) == 3008
    assert episode_seed(2, 17, 16) == 2_017_016
    seeds = {episode_seed(b, m, k) for b in range(3) for m in range(100) for k in (4, 8, 16)}
    assert len(seeds) == 3 * 100 * 3
    for bad in [(0, 1000, 4), (0, 0, 0), (0, 0, 1000), (-1, 0, 4)]:
        with pytest.raises(EvaluationError):
            episode_seed(*bad)


def test_plan_order_and_shared_seeds(tiny):
    episodes = plan().episodes()
    assert len(episodes) == 3 * 2 * 2
    assert [(e.agents, e.map, e.algo) for e in episodes[:4]] == [
        (2, 0, "greedy"),
        (2, 0, "random"),
        (2, 1, "greedy"),
        (2, 1, "random"),
    ]
    by_cell = {}
    for e in episodes:
        by_cell.setdefault((e.map, e.agents), set()).add(e.seed)
    assert all(len(s) == 1 for s in by_cell.values())  # every algorithm gets the same seed for (m, k)


def test_a_later_first_map_plays_a_held_out_split_with_the_same_seeds(tiny):
    whole = {(e.map, e.agents, e.algo): e.seed for e in plan().episodes()}
    later = plan(maps=2, first_map=1)
    later.check(tiny)
    assert [e.map for e in later.episodes()][::2] == [1, 2, 1, 2]
    assert all(whole[(e.map, e.agents, e.algo)] == e.seed for e in later.episodes())


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(agents=(5,)), "agent count 5"),
        (dict(agents=(0,)), "agent count 0"),
        (dict(maps=4), "maps must be in 1..3"),
        (dict(maps=0), "maps must be in 1..3"),
        (dict(maps=3, first_map=1), r"maps must be in 1..2 \(suite 'tiny' has 3 maps, from map 1\)"),
        (dict(first_map=3), "the first map must be in 0..2"),
        (dict(first_map=-1), "the first map must be in 0..2"),
        (dict(algos=("nope",)), "unknown algorithm 'nope'; valid: random, astar"),
        (dict(algos=()), "no algorithms"),
    ],
)
def test_plan_check_errors(tiny, kw, match):
    with pytest.raises(ValueError, match=match):
        plan(**kw).check(tiny)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(collision="bumper"), "unknown collision rule 'bumper'"),
        (dict(on_target="vanish"), "unknown on_target mode 'vanish'"),
        (dict(max_episode_steps=0), r"max_episode_steps must be an integer in \[1, 2\*\*62\]"),
        (dict(obs_radius=-1), r"obs_radius must be an integer in \[0, 2\*\*62\]"),
        (dict(max_episode_steps=1.7), r"max_episode_steps must be an integer in \[1, 2\*\*62\], got 1.7"),
        (dict(max_episode_steps="10"), r"max_episode_steps must be an integer in \[1, 2\*\*62\], got '10'"),
        (dict(obs_radius=2.5), r"obs_radius must be an integer in \[0, 2\*\*62\], got 2.5"),
        (dict(max_episode_steps=10**24), r"max_episode_steps must be an integer in \[1, 2\*\*62\]"),
    ],
)
def test_env_settings_refuse_bad_values(kw, match):
    with pytest.raises(ValueError, match=match):
        EnvSettings(**kw)


def test_unknown_suite_lists_known():
    with pytest.raises(EvaluationError, match="unknown suite 'nope'; known suites: cooperative-16x16"):
        evaluate.load_named_suite("nope")


def test_register_suite_refuses_a_built_in_name_unless_replace(tiny):
    with pytest.raises(EvaluationError, match="'cooperative-16x16' is a built-in suite; pass replace=True"):
        evaluate.register_suite("cooperative-16x16", tiny_suite)
    assert len(evaluate.load_named_suite("cooperative-16x16")) == 100
    evaluate.register_suite("cooperative-16x16", tiny_suite, replace=True)
    try:
        assert len(evaluate.load_named_suite("cooperative-16x16")) == 3
    finally:
        evaluate.unregister_suite("cooperative-16x16")
    with pytest.raises(EvaluationError, match="must be callable"):
        evaluate.register_suite("mine", 3)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "loader, message",
    [
        (lambda: {}["key"], "the loader of suite 'broken' failed: KeyError: 'key'"),
        (lambda: open("/nonexistent/x"), "the loader of suite 'broken' failed: FileNotFoundError: "),
        (lambda: 1 / 0, "the loader of suite 'broken' failed: ZeroDivisionError: division by zero"),
        (lambda: None, "the loader of suite 'broken' must return a non-empty sequence"),
        (lambda: [], "the loader of suite 'broken' must return a non-empty sequence"),
    ],
)
def test_a_loaders_exception_is_one_line_naming_the_suite(loader, message):
    evaluate.register_suite("broken", loader)
    try:
        with pytest.raises(EvaluationError) as caught:
            evaluate.load_named_suite("broken")
    finally:
        evaluate.unregister_suite("broken")
    assert message in str(caught.value) and len(str(caught.value).splitlines()) == 1


def test_a_short_write_is_cut_back_so_the_log_holds_whole_lines(tmp_path, monkeypatch):
    import errno
    import os

    log = evaluate.EpisodeLog(tmp_path / "episodes.jsonl")
    log.append({"a": 1})
    calls = []

    def short_then_full(fd, data):
        calls.append(len(data))
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, "No space left on device")
        return os.write(fd, bytes(data[:3]))

    monkeypatch.setattr(evaluate.EpisodeLog, "_write", staticmethod(short_then_full))
    with pytest.raises(evaluate.RunStopped, match="the disk is full .ENOSPC"):
        log.append({"b": 2, "long": "x" * 100})
    log.close()
    assert (tmp_path / "episodes.jsonl").read_bytes() == b'{"a":1}\n'


# --- one episode --------------------------------------------------------------------------------


def test_run_episode_greedy_solves_and_times_each_step(tiny):
    outcome = run_episode(tiny[2], GreedyPolicy(seed=1), EnvSettings(), seed=7)
    m = outcome.metrics
    assert m["CSR"] == 1.0 and m["ISR"] == 1.0
    assert m["steps"] == m["makespan"] == len(outcome.decision_times) >= 8
    assert all(t >= 0 for t in outcome.decision_times)
    assert outcome.wall_time >= sum(outcome.decision_times)


def test_run_episode_truncates_at_max_steps(tiny):
    outcome = run_episode(tiny[0], agents.make_agent("random", seed=0), EnvSettings(max_episode_steps=3), seed=0)
    assert outcome.metrics["steps"] == len(outcome.decision_times) == 3


def test_run_episode_observer_sees_every_state(tiny):
    seen = []
    outcome = run_episode(
        tiny[0], GreedyPolicy(), EnvSettings(), seed=0, observer=lambda env: seen.append(env.state.step)
    )
    assert seen == list(range(outcome.metrics["steps"] + 1))


def test_invalid_episode_fails_loudly(tiny, tmp_path):
    with pytest.raises(EpisodeFailed, match=r"algo='teleport'.* is invalid: step 3: agent 0 jumped"):
        run_evaluation(plan(algos=("teleport",), maps=1, agents=(4,)), tmp_path, workers=1, progress=False)
    assert read_episodes(tmp_path / "episodes.jsonl") == []


# --- whole runs, the log, resume ----------------------------------------------------------------


def test_end_to_end_records(tiny, tmp_path):
    run = run_evaluation(plan(), tmp_path, workers=1, progress=False)
    assert run.ran == 12 and run.skipped == 0
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 12
    record = json.loads(lines[0])
    for field in (
        "suite",
        "map",
        "agents",
        "algo",
        "seed",
        "CSR",
        "ISR",
        "EL",
        "makespan",
        "SoC",
        "steps",
        "decision_time",
        "wall_time",
        "version",
        "collision",
        "on_target",
        "max_steps",
        "scenario",
    ):
        assert field in record, field
    assert set(record["decision_time"]) == {"mean", "p95", "max", "per_step"}
    assert len(record["decision_time"]["per_step"]) == record["steps"]
    isr = {a: np.mean([r["ISR"] for r in run.records if r["algo"] == a]) for a in ("greedy", "random")}
    assert isr["greedy"] > isr["random"]
    assert [r["algo"] for r in run.records] == [e.algo for e in run.plan.episodes()]


def test_same_plan_twice_same_results(tiny, tmp_path):
    a = run_evaluation(plan(), tmp_path / "a", progress=False)
    b = run_evaluation(plan(), tmp_path / "b", progress=False)
    assert [strip_timings(r) for r in a.records] == [strip_timings(r) for r in b.records]


def test_resume_skips_finished(tiny, tmp_path):
    first = run_evaluation(plan(), tmp_path, progress=False)
    text = (tmp_path / "episodes.jsonl").read_text()
    second = run_evaluation(plan(), tmp_path, progress=False)
    assert (second.ran, second.skipped) == (0, 12)
    assert (tmp_path / "episodes.jsonl").read_text() == text
    assert second.records == first.records
    more = run_evaluation(plan(agents=(2, 3, 4)), tmp_path, progress=False)  # one more agent count
    assert (more.ran, more.skipped) == (6, 12)
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 18


def test_resume_after_crash_with_truncated_line(tiny, tmp_path):
    full = run_evaluation(plan(), tmp_path / "full", progress=False)
    lines = (tmp_path / "full" / "episodes.jsonl").read_text().splitlines(keepends=True)
    crashed = tmp_path / "crashed"
    crashed.mkdir()
    (crashed / "episodes.jsonl").write_text("".join(lines[:5]) + lines[5][: len(lines[5]) // 2])
    assert len(read_episodes(crashed / "episodes.jsonl")) == 5
    resumed = run_evaluation(plan(), crashed, progress=False)
    assert (resumed.ran, resumed.skipped) == (7, 5)
    text = (crashed / "episodes.jsonl").read_text()
    assert text.endswith("\n") and len(text.splitlines()) == 12
    assert all(json.loads(line) for line in text.splitlines())
    assert [strip_timings(r) for r in resumed.records] == [strip_timings(r) for r in full.records]


def test_unterminated_but_complete_last_line_is_kept(tiny, tmp_path):
    run_evaluation(plan(maps=1), tmp_path, progress=False)
    path = tmp_path / "episodes.jsonl"
    path.write_text(path.read_text().rstrip("\n"))
    again = run_evaluation(plan(maps=1), tmp_path, progress=False)
    assert again.ran == 0 and path.read_text().endswith("\n")


def test_corrupt_middle_line_is_an_error(tiny, tmp_path):
    run_evaluation(plan(maps=1), tmp_path, progress=False)
    path = tmp_path / "episodes.jsonl"
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0], "{oops", *lines[1:]]) + "\n")
    with pytest.raises(EvaluationError, match="episodes.jsonl:2: not a JSON line"):
        run_evaluation(plan(maps=1), tmp_path, progress=False)


def test_foreign_json_line_is_an_error(tiny, tmp_path):
    (tmp_path / "episodes.jsonl").write_text('{"suite": "tiny"}\n')
    with pytest.raises(EvaluationError, match="episodes.jsonl:1: not an episode record .missing map, agents"):
        run_evaluation(plan(maps=1), tmp_path, progress=False)


def test_mixed_env_settings_refused(tiny, tmp_path):
    run_evaluation(plan(maps=1), tmp_path, progress=False)
    with pytest.raises(EvaluationError, match="use another --out"):
        run_evaluation(plan(maps=1, settings=EnvSettings(max_episode_steps=32)), tmp_path, progress=False)


def test_log_is_exclusive(tmp_path):
    with EpisodeLog(tmp_path / "episodes.jsonl"):
        with pytest.raises(EvaluationError, match="being written by another run"):
            EpisodeLog(tmp_path / "episodes.jsonl")


def test_workers_do_not_change_results(tiny, tmp_path):
    one = run_evaluation(plan(), tmp_path / "one", workers=1, progress=False)
    two = run_evaluation(plan(), tmp_path / "two", workers=2, progress=False)
    assert [strip_timings(r) for r in one.records] == [strip_timings(r) for r in two.records]
    assert len((tmp_path / "two" / "episodes.jsonl").read_text().splitlines()) == 12


def test_worker_failure_is_reported(tiny, tmp_path):
    with pytest.raises(EpisodeFailed, match="teleport"):
        run_evaluation(plan(algos=("greedy", "teleport")), tmp_path, workers=2, progress=False)


def test_bad_workers(tiny, tmp_path):
    with pytest.raises(EvaluationError, match="workers must be >= 1"):
        run_evaluation(plan(), tmp_path, workers=0)


# --- the registry -------------------------------------------------------------------------------


def test_registry_names_and_specs():
    names = agents.algorithm_names()
    assert names[:3] == ("random", "astar", "pibt")
    assert {"joint_mcts", "mamcts", "subgoal_mamcts", "subgoal_mamcts_plus"} <= set(names)
    spec = agents.parse_spec("subgoal_mamcts_plus:iterations=200,reuse_tree=false,c_p=1.5,tree=joint,tree_agents=none")
    assert spec.name == "subgoal_mamcts_plus"
    assert spec.label == "subgoal_mamcts_plus:iterations=200,reuse_tree=false,c_p=1.5,tree=joint,tree_agents=none"
    assert dict(spec.overrides) == {
        "iterations": 200,
        "reuse_tree": False,
        "c_p": 1.5,
        "tree": "joint",
        "tree_agents": None,
    }
    with agents.registered("anykeys", lambda seed, **kw: GreedyPolicy(seed)):  # **kw: its keys are its own
        assert dict(agents.parse_spec("anykeys:c=1.5,mode=fast").overrides) == {"c": 1.5, "mode": "fast"}


@pytest.mark.parametrize(
    "spec, match",
    [
        ("nope", "unknown algorithm 'nope'; valid: random, astar, pibt"),
        ("random:", "nothing after ':'"),
        ("random:avoid", "is not key=value"),
        ("random:a=1,a=2", "given twice"),
        ("random:seed=3", "the seed comes from --seed"),
        ("pibt:foo=1", "pibt has no option 'foo'; valid: none"),
        ("lacam:bogus=1", "lacam has no option 'bogus'; valid: time_budget, node_limit, anytime"),
        ("lacam:node_limit=1e24", "node_limit must be an integer"),
        ("lacam:anytime=1", "anytime must be true or false, got 1"),
        ("mamcts:c_p=nan", "c_p must be a finite number, got nan"),
        ("mamcts:iterations=1180591620717411303424", "iterations must be at most 1e\\+12 in size"),
    ],
)
def test_bad_specs(spec, match):
    with pytest.raises(agents.AlgorithmError, match=match):
        agents.parse_spec(spec)


def test_make_agent_overrides_and_errors():
    built = []

    def factory(seed, **kw):
        built.append((seed, kw))
        return GreedyPolicy(seed=seed)

    with agents.registered("probe", factory):
        agents.make_agent("probe:patience=3", seed=5, extra=True)
        assert built == [(5, {"patience": 3, "extra": True, "settings": None})]  # **kw takes settings too
        rules = EnvSettings(collision="soft")
        agents.make_agent("probe", seed=1, settings=rules)
        assert built[-1] == (1, {"settings": rules})
        with pytest.raises(agents.AlgorithmError, match="settings must be an envs.EnvSettings"):
            agents.make_agent("probe", seed=1, settings={"collision": "soft"})
        with pytest.raises(agents.AlgorithmError, match="already registered"):
            agents.register("probe", factory)
    assert "probe" not in agents.ALGORITHMS
    with pytest.raises(agents.AlgorithmError, match="random has no option 'bogus'; valid: avoid_obstacles"):
        agents.make_agent("random:bogus=1", seed=0)
    with pytest.raises(agents.AlgorithmError, match="node_limit must be an integer"):
        agents.make_agent("lacam", seed=0, node_limit=2.5)  # keyword overrides are checked as the spec's
    with agents.registered("broken", lambda seed: object()):
        with pytest.raises(agents.AlgorithmError, match="lacks act"):
            agents.make_agent("broken", seed=0)


def test_mcts_presets_run_through_the_registry(tiny, tmp_path):
    import hybrid

    if not hasattr(hybrid, "make_planner"):
        pytest.skip("the planners (hybrid.make_planner) are not in this tree yet")
    algos = ("subgoal_mamcts:iterations=20", "mamcts:iterations=20,reuse_tree=false")
    assert set(hybrid.PRESETS) <= set(agents.algorithm_names())
    one = run_evaluation(plan(maps=2, agents=(3,), algos=algos), tmp_path / "one", workers=1, progress=False)
    two = run_evaluation(plan(maps=2, agents=(3,), algos=algos), tmp_path / "two", workers=2, progress=False)
    assert [strip_timings(r) for r in one.records] == [strip_timings(r) for r in two.records]
    assert one.records[1]["overrides"] == {"iterations": 20, "reuse_tree": False}


# --- records that do not belong ------------------------------------------------------------------


def _finished_run(tmp_path):
    run_evaluation(plan(algos=("greedy",), maps=1, agents=(2,)), tmp_path, workers=1, progress=False)
    path = tmp_path / "episodes.jsonl"
    return path, [json.loads(line) for line in path.read_text().splitlines()]


def _rewrite(path, records):
    path.write_text("".join(json.dumps(r) + "\n" for r in records))


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda rs: rs + [rs[0]], "a second record of episode"),
        (lambda rs: [{**rs[0], "version": "0.0.1"}], "written by mapf-hybrid '0.0.1'"),
        (lambda rs: [{**rs[0], "format": 99}], "record format 99"),
        (lambda rs: [{**rs[0], "algo_name": "pibt"}], "algo_name 'pibt' is not that of its algo 'greedy'"),
        (lambda rs: [{**rs[0], "scenario": "elsewhere"}], "the record's is 'elsewhere'"),
    ],
)
def test_resume_refuses_records_of_another_run(tiny, tmp_path, change, message):
    path, records = _finished_run(tmp_path)
    _rewrite(path, change(records))
    with pytest.raises(EvaluationError, match=message) as caught:
        run_evaluation(plan(algos=("greedy",), maps=1, agents=(2,)), tmp_path, workers=1, progress=False)
    assert "episodes.jsonl:" in str(caught.value) and "--skip-foreign" in str(caught.value)
    run = run_evaluation(
        plan(algos=("greedy",), maps=1, agents=(2,)), tmp_path, workers=1, progress=False, skip_foreign=True
    )
    assert run.foreign == 1 and len(run.records) == 1


@pytest.mark.parametrize(
    "line, message",
    [
        (b'{"suite": "tiny"}', "not an episode record"),
        (b"\xff\xfe not utf-8", "not a JSON line"),
        (b"[" * 100_000 + b"]" * 100_000, "not a JSON line"),
    ],
)
def test_broken_lines_are_named_by_file_and_line(tiny, tmp_path, line, message):
    path, records = _finished_run(tmp_path)
    path.write_bytes(line + b"\n" + path.read_bytes())
    with pytest.raises(EvaluationError, match=f"episodes.jsonl:1: {message}"):
        read_episodes(path)


def test_a_field_of_the_wrong_type_is_named(tiny, tmp_path):
    path, records = _finished_run(tmp_path)
    _rewrite(path, [{**records[0], "ISR": "0.5"}])
    with pytest.raises(EvaluationError, match="episodes.jsonl:1: field 'ISR' is '0.5'"):
        read_episodes(path)
    _rewrite(path, [{**records[0], "ISR": float("nan")}])
    with pytest.raises(EvaluationError, match="field 'ISR' is nan, not a finite"):
        read_episodes(path)


def test_an_unwritable_log_is_one_line(tiny, tmp_path):
    (tmp_path / "episodes.jsonl").mkdir()
    with pytest.raises(EvaluationError, match="episodes.jsonl: cannot write it"):
        run_evaluation(plan(algos=("greedy",), maps=1, agents=(2,)), tmp_path, workers=1, progress=False)


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_fuzz_episode_lines_only_raise_evaluation_errors(tmp_path_factory, line):
    path = tmp_path_factory.mktemp("fuzz") / "episodes.jsonl"
    path.write_bytes(line + b"\n" + line)
    try:
        read_episodes(path)
    except EvaluationError:
        pass

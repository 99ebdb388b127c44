"""Lifelong MAPF (on_target "restart") through the evaluation: records with each agent's changing goals, resume,
the throughput tables (text, CSV, markdown, plot) with the benchmark's recorded rows on the same instances, the
up-front refusal of algorithms that do not plan for it, the viewer's page and render's pictures of changing goals."""

from __future__ import annotations

import copy
import csv
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import envs
from envs.settings import EnvSettings
from hybrid.eval import cli, evaluate, lifelong
from hybrid.eval import report as rep
from hybrid.eval.evaluate import EvalPlan, EvaluationError, run_evaluation
from hybrid.eval.lifelong import RecordedResult, goals_at
from hybrid.eval.pictures import HEADER, agent_colour, episode_frames, episode_svg
from hybrid.eval.records import check_record
from hybrid.eval.viewer import trace_episode

SUITE = "tiny-lifelong"
SETTINGS = EnvSettings(collision="soft", on_target="restart", max_episode_steps=24, obs_radius=5)
MAPS = [
    "......\n.#..#.\n......\n..##..\n......\n......",
    "......\n......\n.####.\n......\n......\n......",
    "..#...\n..#...\n......\n...#..\n...#..\n......",
]
STARTS = [(0, 0), (5, 5), (0, 5), (5, 0)]
GOALS = [(5, 5), (0, 0), (5, 0), (0, 5)]


def tiny_lifelong() -> envs.Suite:
    """Three 6x6 maps, 4 agents each; every next goal drawn by POGEMA's rule from goal seed m (restart rules)."""
    scenarios = tuple(
        envs.Scenario(envs.Grid.from_string(text), STARTS, GOALS, name=f"tiny-lifelong/{m}", goal_seed=m)
        for m, text in enumerate(MAPS)
    )
    return envs.Suite(SUITE, scenarios, seeds=(0, 1, 2), settings=SETTINGS, agent_counts=(2, 4))


@pytest.fixture
def suite():
    evaluate.register_suite(SUITE, tiny_lifelong)
    yield tiny_lifelong()
    evaluate.unregister_suite(SUITE)


def plan(**kw) -> EvalPlan:
    base = dict(suite=SUITE, maps=3, agents=(2, 4), algos=("pibt", "random"), settings=SETTINGS)
    return EvalPlan(**{**base, **kw})


def without_timings(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in ("decision_time", "wall_time")}


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def eval_argv(out: Path, *algos: str) -> list:
    return ["eval", "--suite", SUITE, "--agents", "2", "4", "--algos", *(algos or ("pibt", "random")), "--out", out,
            "--no-progress"]  # fmt: skip


# --- records ------------------------------------------------------------------------------------------


def test_lifelong_records_hold_throughput_and_each_step_s_goals(suite, tmp_path):
    run = run_evaluation(plan(), tmp_path, scenarios=suite)
    assert len(run.records) == 12
    for record in run.records:
        assert not {"CSR", "ISR", "EL", "makespan", "SoC"} & set(record)
        assert record["steps"] == 24 and record["avg_throughput"] == record["arrivals"] / 24
        check_record(record, "here")
    pibt = [r for r in run.records if r["algo"] == "pibt"]
    assert sum(r["arrivals"] for r in pibt) > 0
    # the recorded goals are the env's own, step by step (a fresh play of the same episode)
    record = max(pibt, key=lambda r: r["arrivals"])
    env = envs.MAPFEnv(suite.instance(record["map"], record["agents"]), observation_type="MAPF", settings=SETTINGS)
    agent = __import__("hybrid").make_agent("pibt", seed=record["seed"], settings=SETTINGS)
    observation, info = env.reset(seed=record["seed"])
    seen = [info["goals"]]
    for _ in range(24):
        observation, *_, info = env.step(agent.act(observation))
        seen.append(info["goals"])
    replayed = goals_at(record["goal_changes"], record["agents"], 24)
    np.testing.assert_array_equal(replayed, np.stack(seen))
    assert len({tuple(g.ravel()) for g in replayed}) > 1  # the goals did change
    assert len(record["goal_changes"]["step"]) == record["agents"] + record["arrivals"]


def test_an_interrupted_lifelong_eval_resumes_to_the_same_numbers(suite, tmp_path):
    whole = run_evaluation(plan(), tmp_path / "whole", scenarios=suite)
    run_evaluation(plan(agents=(2,)), tmp_path / "resumed", scenarios=suite)  # the first half, then the rest
    lines = (tmp_path / "resumed" / "episodes.jsonl").read_text().splitlines()
    (tmp_path / "resumed" / "episodes.jsonl").write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:40])  # a crash
    resumed = run_evaluation(plan(), tmp_path / "resumed", scenarios=suite, workers=2)
    assert resumed.skipped == 5 and resumed.ran == 7
    assert [without_timings(r) for r in resumed.records] == [without_timings(r) for r in whole.records]


def lifelong_record(**changes) -> dict:
    record = {
        "suite": SUITE, "map": 0, "agents": 2, "algo": "pibt", "seed": 2, "collision": "soft",
        "on_target": "restart", "max_steps": 4, "steps": 4, "avg_throughput": 0.25, "arrivals": 1,
        "goal_changes": {"step": [0, 0, 3], "agent": [0, 1, 1], "row": [5, 0, 2], "col": [5, 0, 2]},
        "decision_time": {"per_step": [0.0] * 4}, "wall_time": 0.1,
    }  # fmt: skip
    for key, value in changes.items():
        if value is None:
            record.pop(key)
        else:
            record[key] = value
    return record


def test_a_whole_lifelong_record_passes_without_the_classic_metrics():
    assert check_record(lifelong_record(), "f:1")["arrivals"] == 1
    classic = {k: v for k, v in lifelong_record(on_target="nothing").items()}
    with pytest.raises(EvaluationError, match="missing CSR, ISR, EL, makespan, SoC"):
        check_record(classic, "f:1")


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(goal_changes=None), "missing goal_changes"),
        (dict(arrivals=None), "missing arrivals"),
        (dict(avg_throughput=0.5), "avg_throughput 0.5 is not its arrivals 1 / max_steps 4"),
        (dict(avg_throughput=-0.25, arrivals=-1), "must be >= 0"),
        (dict(arrivals=9, avg_throughput=2.25), "9 arrivals is more than 2 agents can make in 4 steps"),
        (dict(goal_changes={"step": [0, 0], "agent": [0, 1], "row": [5, 0], "col": [5, 0]}), "2 entries, not"),
        (dict(goal_changes={"step": [0, 0, 3], "agent": [0, 1, 1], "row": [5, 0, 2]}), "not a dict of the lists"),
        (dict(goal_changes={"step": [0, 0, 3], "agent": [0, 1, 1], "row": [5, 0], "col": [5, 0, 2]}), "one length"),
        (dict(goal_changes={"step": [0, 0, 9], "agent": [0, 1, 1], "row": [5, 0, 2], "col": [5, 0, 2]}), "outside"),
        (dict(goal_changes={"step": [0, 0, 3], "agent": [0, 1, 7], "row": [5, 0, 2], "col": [5, 0, 2]}), "outside"),
        (dict(goal_changes={"step": [0, 0, 3], "agent": [0, 1, 1], "row": [5, 0, -2], "col": [5, 0, 2]}), "negative"),
        (dict(goal_changes={"step": [0, 3, 0], "agent": [0, 1, 1], "row": [5, 0, 2], "col": [5, 0, 2]}), "sorted"),
        (dict(goal_changes={"step": [0, 0, 3], "agent": [0, 1, 1], "row": [5, 0, 2.0], "col": [5, 0, 2]}), "integers"),
    ],
)
def test_broken_lifelong_records_are_one_line_errors(changes, message):
    with pytest.raises(EvaluationError, match=re.escape(message)) as caught:
        check_record(lifelong_record(**changes), "f:7")
    assert str(caught.value).startswith("f:7: ") and "\n" not in str(caught.value)


# --- tables -------------------------------------------------------------------------------------------


def test_the_cli_writes_throughput_tables_csv_markdown_and_plot_and_resumes_to_them(capsys, suite, tmp_path):
    code, out, err = run_cli(capsys, *eval_argv(tmp_path))
    assert code == 0, err
    table = out.split("\n\n")[0]
    header = table.splitlines()[0]
    assert [c.strip() for c in header.split("|")] == [
        "Agents",
        "Algorithm",
        "avg_throughput",
        "arrivals",
        "ms/step",
        "n",
    ]
    assert not re.search(r"\b(CSR|ISR|EL|SoC)\b", out)
    rows = list(csv.DictReader(io.StringIO((tmp_path / "results.csv").read_text())))
    assert [(r["algo"], r["agents"], r["source"]) for r in rows] == [
        ("pibt", "2", "ours"), ("pibt", "4", "ours"), ("random", "2", "ours"), ("random", "4", "ours")
    ]  # fmt: skip
    records = evaluate.read_episodes(tmp_path / "episodes.jsonl")
    pibt4 = [r["avg_throughput"] for r in records if r["algo"] == "pibt" and r["agents"] == 4]
    assert float(rows[1]["avg_throughput_mean"]) == pytest.approx(np.mean(pibt4))
    assert float(rows[1]["arrivals_mean"]) == pytest.approx(np.mean(pibt4) * 24)
    assert "| Agents | Algorithm | avg_throughput | arrivals | ms/step | n |" in (tmp_path / "results.md").read_text()
    with Image.open(tmp_path / "results.png") as png:
        assert png.format == "PNG" and png.size[0] > 600
    again, out2, err2 = run_cli(capsys, *eval_argv(tmp_path))
    assert again == 0 and "resumed: 12 of 12 episodes" in err2
    assert out2.split("\n\n")[0] == table  # the same numbers, ms per step included (they are the records')


def test_recorded_rows_come_from_exactly_the_instances_we_ran(capsys, suite, tmp_path, monkeypatch):
    run = run_evaluation(plan(maps=2), tmp_path, scenarios=suite)
    recorded = [RecordedResult("RHCR", m, k, 0.1 * (m + 1), 1.0) for m in range(3) for k in (2, 4, 8)]
    recorded += [RecordedResult("MATS-LP", 1, 4, 0.5, 9.0)]  # only part of the instances
    report = rep.build_report(run.records, recorded=recorded)
    cells = {(c.algo, c.agents): c for c in report.recorded}
    assert set(cells) == {("RHCR", 2), ("RHCR", 4), ("MATS-LP", 4)}  # no 8-agent row, no map 2: we ran neither
    assert cells[("RHCR", 2)].avg_throughput.mean == pytest.approx(0.15) and cells[("RHCR", 2)].episodes == 2
    text = rep.format_table(report)
    assert "RHCR (recorded)" in text and re.search(r"MATS-LP \(recorded\) .*\| 1 of 2\s*$", text, re.M)
    lines = rep.to_csv(report).splitlines()
    assert lines[-1].startswith(f"{SUITE},MATS-LP,recorded,4,1,0.5,") and lines[-1].endswith(",9.0")
    # the CLI reads them through the hook, with the suite's name
    asked = []
    monkeypatch.setattr(lifelong, "recorded_results", lambda name: asked.append(name) or recorded)
    assert run_cli(capsys, *eval_argv(tmp_path / "cli"))[0] == 0
    assert asked == [SUITE] and "RHCR (recorded)" in (tmp_path / "cli" / "results.md").read_text()
    # under other rules than the suite's (another step limit changes POGEMA's throughput) they are left out
    code, out, err = run_cli(capsys, *eval_argv(tmp_path / "short"), "--max-steps", "12")
    assert code == 0 and "(recorded)" not in out and "no recorded results beside ours" in err


def test_lifelong_and_classic_records_make_no_table_together(suite, tmp_path):
    records = list(run_evaluation(plan(maps=1, agents=(2,)), tmp_path, scenarios=suite).records)
    classic = {**without_timings(records[0]), "on_target": "nothing", "CSR": 1.0, "ISR": 1.0}
    with pytest.raises(ValueError, match="cannot report lifelong"):
        rep.build_report([*records, {**records[0], **classic}])


@pytest.mark.slow
def test_the_benchmark_s_lifelong_suite_puts_rhcr_follower_and_mats_lp_beside_ours(capsys, tmp_path):
    code, out, err = run_cli(capsys, "eval", "--suite", "pogema-lifelong-random", "--agents", "8", "--algos", "pibt",
                             "--maps", "1", "--out", tmp_path, "--no-progress")  # fmt: skip
    assert code == 0, err
    table = out.split("\n\n")[0]
    rows = {line.split("|")[1].strip(): line for line in table.splitlines() if line.startswith("8 ")}
    assert set(rows) == {"pibt", "RHCR (recorded)", "Follower (recorded)", "MATS-LP (recorded)"}
    assert "0.54 ± n/a" in rows["RHCR (recorded)"]  # the benchmark's RHCR on map 0 with 8 agents: 0.5390625


# --- refusing algorithms -------------------------------------------------------------------------------


def test_eval_refuses_algorithms_that_do_not_plan_for_lifelong_mapf_before_any_episode(capsys, suite, tmp_path):
    code, out, err = run_cli(capsys, *eval_argv(tmp_path, "pibt", "lacam", "mamcts:iterations=10", "astar"))
    assert code == 2 and out == "" and err.count("\n") == 1
    assert (
        "'lacam', 'mamcts:iterations=10', 'astar' cannot play lifelong MAPF" in err
        and "the algorithms that can: pibt" in err
    )
    assert not (tmp_path / "episodes.jsonl").exists()


def test_building_a_classic_agent_for_restart_rules_names_those_that_can():
    from policies.interface import LIFELONG_AGENTS, RulesError

    with pytest.raises(Exception, match="the agents that do: " + ", ".join(LIFELONG_AGENTS)) as caught:
        __import__("hybrid").make_agent("lacam", settings=SETTINGS)
    assert isinstance(caught.value.__cause__, RulesError)


# --- the viewer and render ----------------------------------------------------------------------------


def page_data(page: Path) -> dict:
    return json.loads(re.search(r'type="application/json">(.*?)</script>', page.read_text(), re.S).group(1))


def busiest(records: list[dict]) -> dict:
    return max((r for r in records if r["algo"] == "pibt"), key=lambda r: r["arrivals"])


def test_the_viewer_page_holds_the_recorded_changing_goals(capsys, suite, tmp_path):
    records = run_evaluation(plan(), tmp_path, scenarios=suite).records
    record = busiest(list(records))
    page = tmp_path / "v.html"
    argv = ["view", tmp_path, "--map", record["map"], "--agents", record["agents"], "--out", page]
    code, out, err = run_cli(capsys, *argv)
    assert code == 0, err
    assert f"pibt: avg_throughput {record['avg_throughput']:.3f}, arrivals {record['arrivals']}, 24 steps" in out
    data = page_data(page)
    assert data["lifelong"] is True
    pane = data["panes"][0]
    assert pane["goal_changes"] == record["goal_changes"] and pane["metrics"]["arrivals"] == record["arrivals"]
    assert sum(s == 3 for row in pane["status"] for s in row) == record["arrivals"]  # "arrived": reached a goal
    # a record whose goals the replay does not give is refused in one line
    tampered = copy.deepcopy(record)
    last = len(tampered["goal_changes"]["row"]) - 1
    tampered["goal_changes"]["row"][last] = (tampered["goal_changes"]["row"][last] + 1) % 6
    others = [r for r in records if r is not record]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in [*others, tampered]))
    code, _, err = run_cli(capsys, *argv[:-1], tmp_path / "w.html", "--algos", "pibt")
    assert code == 2 and "gives other goal changes than the record's" in err and err.count("\n") == 1


def moving_goal(trace) -> tuple[int, int, int, int]:
    """(t, agent, row, col): a goal change whose new cell holds no agent, trail or other goal at steps t-1 and t."""
    goals = trace.goals_at_steps()
    changes = trace.goal_changes
    for t, i, r, c in zip(changes["step"], changes["agent"], changes["row"], changes["col"]):
        if t < 2:
            continue
        near = np.abs(trace.positions[max(0, t - 5) : t + 1] - np.array([r, c])).sum(axis=2) <= 1
        if not near.any() and not (goals[t - 1] == (r, c)).all(axis=1).any():
            return t, i, r, c
    raise AssertionError("no goal change to look at")


def test_render_frames_and_the_svg_move_each_goal_as_it_changes(capsys, suite, tmp_path):
    instance = suite.instance(0, 4)
    trace = trace_episode(instance, "pibt", SETTINGS, seed=4)
    t, i, r, c = moving_goal(trace)
    cell = 32
    frames = episode_frames(trace, cell=cell)
    x, y = c * cell + cell // 5 + 1, HEADER + r * cell + cell // 2  # the left side of the goal's square
    assert frames[t].getpixel((x, y)) == agent_colour(i) and frames[t - 1].getpixel((x, y)) == (255, 255, 255)
    svg = episode_svg(trace, cell=cell)
    assert svg.count('<animate attributeName="x"') >= 2 * len(trace.goals) and "arrivals " in svg
    code, out, err = run_cli(capsys, "render", "--suite", SUITE, "--agents", "4", "--algo", "pibt",
                             "--out", tmp_path / "ep.gif")  # fmt: skip
    assert code == 0, err
    assert "avg_throughput" in out and "CSR" not in out
    with Image.open(tmp_path / "ep.gif") as gif:
        assert gif.n_frames == 25


@pytest.mark.slow
def test_in_chromium_the_viewer_draws_each_step_s_goals_and_counts_the_arrivals(suite, tmp_path):
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_viewer import browser, probe

    if browser() is None:
        pytest.skip("no headless browser: install Debian's chromium (apt-get install chromium)")
    from hybrid.eval.viewer import write_viewer

    trace = trace_episode(suite.instance(0, 4), "pibt", SETTINGS, seed=4)
    t, i, r, c = moving_goal(trace)
    page = write_viewer([trace], "lifelong", tmp_path / "v.html")
    state, log = probe(page, f"step:{t},pixel:0.{r}.{c}.10.50,step:{t - 1},pixel:0.{r}.{c}.10.50")
    assert state["errors"] == [], log[-2000:]
    pane = state["panes"][0]
    assert pane["goals"] == trace.goals_at_steps()[t - 1].ravel().tolist()  # the last command: step t - 1
    done = sum(0 < s <= t - 1 for s in trace.goal_changes["step"])
    assert pane["arrivals"] == done and pane["stepText"].startswith(f"step {t - 1}: {done} arrivals")
    at_t, before = state["pixels"]
    assert at_t[:3] != [255, 255, 255] and before[:3] == [255, 255, 255]  # the new goal's square appears at step t


def test_compare_pairs_lifelong_episodes_on_throughput(capsys, suite, tmp_path):
    run_evaluation(plan(), tmp_path, scenarios=suite)
    code, out, err = run_cli(capsys, "compare", tmp_path, "--a", "random", "--b", "pibt")
    assert code == 0, err
    assert "avg_throughput: A -> B, B - A [95% CI]" in out and "arrivals: A -> B" in out and "ISR" not in out

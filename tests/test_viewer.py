"""`mapf-hybrid view`: the viewer's data equals the played episode (no browser needed), a replay from an eval
folder is checked against its records, the page is self-contained, and in headless Chromium the controls step
the panes in lockstep to the episode's positions, with no script error (skipped only without a browser)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import envs
from envs.suites import suite_instance
from hybrid.eval import cli
from hybrid.eval.agents import make_agent
from hybrid.eval.evaluate import EvalPlan, EvaluationError, episode_seed, load_named_suite, run_evaluation
from hybrid.eval.viewer import ARRIVED, BLOCKED, trace_episode, traces_from_eval, viewer_data, viewer_html

SUITE = "labmaze-15x15"
ALGOS = ("pibt", "subgoal_mamcts_plus:iterations=50")
SETTINGS = envs.EnvSettings()  # the paper's rules, the suite's own


@pytest.fixture(scope="module")
def traces():
    scenarios = load_named_suite(SUITE)
    scenario = suite_instance(scenarios, 4, 12)
    return [trace_episode(scenario, label, SETTINGS, episode_seed(0, 4, 12)) for label in ALGOS]


def played_positions(scenario, label, seed):
    """An independent play of the same episode: the env loop by hand, the agent from its observations."""
    env = envs.MAPFEnv(scenario, observation_type="MAPF", **SETTINGS.env_kwargs())
    obs, _ = env.reset(seed=seed)
    agent = make_agent(label, seed=seed, settings=SETTINGS)
    positions = [env.get_state().positions.copy()]
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent.act(obs))
        positions.append(info["positions"].copy())
        done = terminated or truncated
    return np.stack(positions), info["metrics"]


def test_the_viewer_data_is_the_episode_step_by_step(traces):
    scenario = suite_instance(load_named_suite(SUITE), 4, 12)
    data = viewer_data(traces, "t")
    for trace, pane in zip(traces, data["panes"]):
        positions, metrics = played_positions(scenario, trace.label, trace.seed)
        assert np.array_equal(trace.positions, positions)
        assert np.array_equal(np.array(pane["positions"]).reshape(positions.shape), positions)
        assert pane["metrics"]["SoC"] == metrics["SoC"] and pane["metrics"]["CSR"] == metrics["CSR"]
        status = np.array(pane["status"])
        assert status.shape == (len(positions) - 1, 12)
        moved = np.any(positions[1:] != positions[:-1], axis=2)
        assert not moved[status == BLOCKED].any() and not moved[status == ARRIVED].any()
    assert data["map"][0] == "".join("." if c else "#" for c in scenario.grid.free[0])


def test_a_replay_from_an_eval_folder_is_checked_against_its_records(tmp_path, traces):
    plan = EvalPlan(suite=SUITE, maps=5, agents=(12,), algos=ALGOS)
    run_evaluation(plan, tmp_path, progress=False)
    replayed = traces_from_eval(tmp_path, map_index=4, agents=12)
    assert [t.label for t in replayed] == list(ALGOS)  # the folder's order, eval's --algos
    by_label = {t.label: t for t in traces}
    assert all(np.array_equal(t.positions, by_label[t.label].positions) for t in replayed)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    for r in records:
        if r["map"] == 4:
            r["SoC"] += 1  # as if another version of the code had written it
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    with pytest.raises(EvaluationError, match="the record was made by other code"):
        traces_from_eval(tmp_path, map_index=4, agents=12)
    with pytest.raises(EvaluationError, match="has no episode of map 7; it has map 0, 1, 2, 3, 4"):
        traces_from_eval(tmp_path, map_index=7, agents=12)
    with pytest.raises(EvaluationError, match=r"holds more than one episode: choose --map \(0, 1, 2, 3, 4\)$"):
        traces_from_eval(tmp_path)


def test_the_page_is_self_contained(traces):
    page = viewer_html(traces, "labmaze <map> & co")
    assert "http://" not in page and "https://" not in page and " src=" not in page
    assert "labmaze &lt;map&gt; &amp; co" in page
    data = re.search(r'<script id="episode-data" type="application/json">(.*?)</script>', page, re.S).group(1)
    assert json.loads(data)["panes"][0]["label"] == ALGOS[0]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["view", "--suite", SUITE, "--algos", "pibt", "--out", "x.gif"], "--out must end in .html"),
        (["view", "--suite", SUITE, "--out", "x.html"], "give --algos"),
        (["view", "--suite", SUITE, "--map", "100", "--algos", "pibt", "--out", "x.html"], "--map must be in 0..99"),
        (["view", "--suite", SUITE, "--from", "/nonexistent", "--out", "x.html"], "does not exist"),
        (["view", "/nonexistent", "--out", "x.html"], "/nonexistent/episodes.jsonl does not exist"),
        (["view", "a", "--from", "b", "--out", "x.html"], "give the folder once"),
        (["view", "--algos", "pibt", "--out", "x.html"], "give --suite for the episodes --algos plays now"),
        (["view", "", "--out", "x.html"], "must name a folder"),
    ],
)
def test_bad_view_flags_are_one_line_errors(capsys, tmp_path, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and not (tmp_path / "x.html").exists()


# --- in a real browser ----------------------------------------------------------------------------------


def browser() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


needs_browser = pytest.mark.skipif(
    browser() is None, reason="no headless browser: install Debian's chromium (apt-get install chromium)"
)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--virtual-time-budget=3000"]


def probe(page: Path, commands: str, size: tuple[int, int] = (1300, 760)) -> tuple[dict, str]:
    """The page's state after running `commands` (its #do= fragment) in headless Chromium, and the browser's log."""
    window = f"--window-size={size[0]},{size[1]}"
    done = subprocess.run(
        [browser(), *FLAGS, window, "--enable-logging=stderr", "--v=0", "--dump-dom", f"{page.as_uri()}#do={commands}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    found = re.search(r'<pre id="probe">(.*?)</pre>', done.stdout, re.S)
    assert found, done.stderr[-2000:]
    return json.loads(found.group(1)), done.stderr


def screenshot(page: Path, out: Path, commands: str = "step:20", size: str = "1300,760") -> Path:
    subprocess.run(
        [browser(), *FLAGS, f"--window-size={size}", f"--screenshot={out}", f"{page.as_uri()}#do={commands}"],
        capture_output=True,
        timeout=120,
        check=True,
    )
    return out


@needs_browser
@pytest.mark.slow
def test_in_chromium_the_controls_step_both_panes_in_lockstep(traces, tmp_path):
    page = tmp_path / "view.html"
    page.write_text(viewer_html(traces, "test"))
    steps = [len(t.positions) - 1 for t in traces]
    cases = [
        ("key:ArrowRight,key:ArrowRight,click:next", 3),
        ("step:10,key:ArrowLeft", 9),
        ("key:End", max(steps)),
        ("key:End,click:back,key:Home,click:next", 1),
    ]
    for commands, step in cases:
        state, log = probe(page, commands)
        assert state["step"] == step and state["errors"] == [] and not state["playing"], (commands, state)
        assert "Uncaught" not in log and "CONSOLE" not in log, log[-2000:]
        for trace, pane in zip(traces, state["panes"]):
            t = min(step, len(trace.positions) - 1)  # a pane whose episode ended holds its last step
            assert pane["step"] == t and pane["positions"] == trace.positions[t].reshape(-1).tolist()
    state, _ = probe(page, "key:Space")  # playing: the virtual clock moves it on by itself
    assert state["step"] > 0 and state["firstFrameMs"] is not None
    shot = screenshot(page, tmp_path / "view.png")
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 10_000


def test_search_records_hold_each_agents_visits_values_and_choice():
    scenario = suite_instance(load_named_suite("cooperative-16x16"), 0, 6)
    for label in ("subgoal_mamcts:iterations=60", "joint_mcts:iterations=60", "nn_prior_mamcts:iterations=30"):
        trace = trace_episode(scenario, label, SETTINGS, 5, record_search=True)
        assert len(trace.searches) == len(trace.actions)
        for record in trace.searches:
            visits, values = np.array(record["visits"]), np.array(record["values"], dtype=float)
            assert np.array_equal(visits > 0, ~np.isnan(values)) and np.nanmax(np.abs(values)) <= 1.5
        first = trace.searches[0]
        assert (first["prior"] is not None) == label.startswith("nn_prior")
    plain = trace_episode(scenario, "subgoal_mamcts:iterations=60", SETTINGS, 5)
    assert plain.searches == () and np.array_equal(
        plain.positions,
        trace_episode(scenario, "subgoal_mamcts:iterations=60", SETTINGS, 5, record_search=True).positions,
    )
    assert trace_episode(scenario, "pibt", SETTINGS, 5, record_search=True).searches[0] is None


@needs_browser
@pytest.mark.slow
def test_in_chromium_the_agent_under_the_mouse_shows_what_the_search_saw(tmp_path):
    scenario = suite_instance(load_named_suite("cooperative-16x16"), 0, 6)
    trace = trace_episode(scenario, "subgoal_mamcts:iterations=60", SETTINGS, 5, record_search=True)
    page = tmp_path / "search.html"
    page.write_text(viewer_html([trace], "search"))
    r, c = trace.positions[3, 2]
    done = subprocess.run(
        [browser(), *FLAGS, "--dump-dom", f"{page.as_uri()}#do=step:3,hover:0.{r}.{c}"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    tip = re.search(r'<div id="tip"[^>]*>(.*?)</div>', done.stdout, re.S).group(1)
    assert "agent 2:" in tip and "search (60 iterations)" in tip and "visits" in tip, tip


def test_gif_frames_show_each_agent_at_its_cell_under_a_header(traces):
    from hybrid.eval.pictures import HEADER, agent_colour, episode_frames

    trace, cell = traces[0], 32
    frames = episode_frames(trace, cell=cell)
    assert len(frames) == len(trace.positions) and frames[0].size == (15 * cell, 15 * cell + HEADER)
    for t in (0, 10, len(frames) - 1):
        pixels = np.asarray(frames[t])
        arrived = (trace.arrival >= 0) & (trace.arrival <= t)
        for i, (r, c) in enumerate(trace.positions[t]):
            if not trace.active[t, i]:
                continue
            y, x = HEADER + r * cell + cell // 2 + 9, c * cell + cell // 2  # inside the disc, below its id
            want = (187, 187, 187) if arrived[i] else agent_colour(i)
            assert tuple(pixels[y, x]) == want, (t, i)


def test_gif_frames_and_the_svg_mark_each_goal_with_its_agents_id(traces):
    import xml.etree.ElementTree as ET

    from hybrid.eval.pictures import HEADER, agent_colour, episode_frames, episode_svg

    trace, cell = traces[0], 32
    frame = np.asarray(episode_frames(trace, cell=cell)[0])
    start = {tuple(p) for p in trace.positions[0]}
    marked = 0
    for i, (r, c) in enumerate(trace.goals):
        if (r, c) in start:
            continue  # an agent's disc covers this goal at step 0
        square = frame[
            HEADER + r * cell + cell // 3 : HEADER + (r + 1) * cell - cell // 3,
            c * cell + cell // 3 : (c + 1) * cell - cell // 3,
        ]
        near = np.abs(square.astype(int) - agent_colour(i)).sum(axis=-1) < 90  # anti-aliased text
        assert near.any(), i  # the id, in the agent's colour, inside its goal (at step 0 no trail is drawn)
        marked += 1
    assert marked > 0
    root = ET.fromstring(episode_svg(trace, cell=20))
    ns = {"s": "http://www.w3.org/2000/svg"}
    ids = [
        t.text
        for t in root.findall(".//s:text", ns)
        if t.find("s:animate", ns) is None and not (t.text or "").startswith("step")
    ]
    assert ids == [str(i) for i in range(len(trace.goals))]


def test_the_svg_animates_every_agent_through_its_cells(traces):
    import xml.etree.ElementTree as ET

    from hybrid.eval.pictures import episode_svg

    trace, cell = traces[1], 20
    root = ET.fromstring(episode_svg(trace, cell=cell))
    ns = {"s": "http://www.w3.org/2000/svg"}
    circles = root.findall(".//s:circle", ns)
    assert len(circles) == len(trace.goals)
    for i, circle in enumerate(circles):
        cx = next(a for a in circle.findall("s:animate", ns) if a.get("attributeName") == "cx").get("values")
        assert [int(v) for v in cx.split(";")] == [int(c) * cell + cell // 2 for c in trace.positions[:, i, 1]]
    counters = [t for t in root.findall("s:text", ns) if (t.text or "").startswith("step ")]
    assert len(counters) == len(trace.positions)


def test_view_from_an_eval_folder_writes_the_page(capsys, tmp_path):
    out = tmp_path / "run"
    for seed in ("0", "1"):
        argv = ["eval", "--suite", SUITE, "--agents", "4", "--algos", "pibt", "random", "--maps", "2", "--seed", seed]
        assert cli.main([*argv, "--no-progress", "--out", str(out)]) == 0
    capsys.readouterr()
    page = tmp_path / "v.html"
    assert cli.main(["view", "--suite", SUITE, "--map", "1", "--agents", "4", "--from", str(out), "--seed", "1",
                     "--algos", "random", "pibt", "--out", str(page)]) == 0  # fmt: skip
    assert [p["label"] for p in page_data(page)["panes"]] == ["random", "pibt"]  # --algos order
    assert all(p["seed"] == episode_seed(1, 1, 4) for p in page_data(page)["panes"])
    # the suite, map and agents from the records when they agree; the folder's own order without --algos
    assert cli.main(["view", str(out), "--map", "1", "--seed", "1", "--out", str(page)]) == 0
    data = page_data(page)
    assert data["title"] == f"{SUITE} map 1, 4 agents" and [p["label"] for p in data["panes"]] == ["pibt", "random"]
    capsys.readouterr()
    assert cli.main(["view", str(out), "--algos", "random", "--out", str(page)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.rstrip().endswith(
        "holds more than one episode: choose --map (0, 1); --seed (0, 1)"
    )
    assert cli.main(["view", str(out), "--map", "1", "--seed", "1", "--collision", "soft", "--out", str(page)]) == 2
    assert (
        "has no episode of collision 'soft' with map 1, seed 1; it has collision 'random_priority'"
        in capsys.readouterr().err
    )


def page_data(page: Path) -> dict:
    return json.loads(re.search(r'type="application/json">(.*?)</script>', page.read_text(), re.S).group(1))


def test_fresh_panes_keep_the_algos_order(capsys, tmp_path):
    page = tmp_path / "v.html"
    argv = [
        "view",
        "--suite",
        SUITE,
        "--agents",
        "3",
        "--algos",
        "random",
        "pibt ",
        "astar",
        "pibt",
        "--out",
        str(page),
    ]
    assert cli.main(argv) == 0
    assert [p["label"] for p in page_data(page)["panes"]] == ["random", "pibt", "astar"]


@pytest.fixture(scope="module")
def four(traces):
    """Four panes of labmaze map 4 with 12 agents: the module's two, LaCAM and a random walk."""
    scenario = suite_instance(load_named_suite(SUITE), 4, 12)
    return [
        *traces,
        *(trace_episode(scenario, label, SETTINGS, episode_seed(0, 4, 12)) for label in ("lacam", "random")),
    ]


WINDOW = (1400, 900)


@needs_browser
@pytest.mark.slow
@pytest.mark.parametrize("count", [1, 4, 9, 24])
def test_in_chromium_any_number_of_panes_fits_a_1400x900_window(four, tmp_path, count):
    import dataclasses

    traces = (
        four[:count]
        if count <= 4
        else [dataclasses.replace(four[i % 4], label=f"{i}: {four[i % 4].label}") for i in range(count)]
    )
    page = tmp_path / "panes.html"
    page.write_text(viewer_html(traces, f"{SUITE} map 4, 12 agents"))
    state, _ = probe(page, "step:20", size=WINDOW)
    layout = state["layout"]
    width, height = layout["view"]
    assert width == WINDOW[0] and state["errors"] == []
    assert state["titles"] == [t.label for t in traces]  # in the order given
    boxes = layout["panes"]
    for (x, y, w, h), (cx, _, cw, ch) in zip(boxes, layout["canvases"]):
        assert 0 <= x and x + w <= width, "a pane is cut off at the side"
        assert cw == 15 * layout["cell"] and ch == 15 * layout["cell"] and x <= cx and cx + cw <= x + w  # the whole map
        assert y + h <= layout["page"][1]
    for a, b in zip(boxes, boxes[1:]):  # side by side or on the next row, never on top of each other
        assert b[0] >= a[0] + a[2] or b[1] >= a[1] + a[3]
    if count <= 9:
        assert all(y + h <= height for _, y, _, h in boxes) and layout["cell"] >= 8, layout  # all at a glance
    else:
        assert layout["cell"] >= 8 and layout["columns"] >= 4, layout  # rows of readable panes, scrolled down
    if count == 4:
        shot = screenshot(page, tmp_path / "viewer-4-panes.png", "step:24", f"{WINDOW[0]},{WINDOW[1]}")
        wanted = os.environ.get(
            "MAPF_WRITE_SCREENSHOT"
        )  # docs/images/viewer-4-panes.png: the picture in docs/viewer.md
        if wanted:
            shutil.copyfile(shot, wanted)


@needs_browser
@pytest.mark.slow
def test_in_chromium_goals_carry_their_agents_id_and_show_when_reached(traces, tmp_path):
    trace = traces[0]
    t = len(trace.positions) - 1
    occupied = {tuple(p) for p, on in zip(trace.positions[t], trace.active[t]) if on}
    shown = [i for i in range(12) if tuple(trace.goals[i]) not in occupied]  # no agent hides the goal's pixels
    reached = [i for i in shown if 0 <= trace.arrival[i] <= t][:3]
    open_ = [i for i in shown if not 0 <= trace.arrival[i] <= t][:3]
    assert reached and open_, "the episode needs agents that did and did not arrive"
    page = tmp_path / "goals.html"
    page.write_text(viewer_html([trace], "goals"))
    cells = [tuple(trace.goals[i]) for i in reached + open_]
    across = range(30, 72, 3)  # the middle row of the cell, where the id is written
    corner = ",".join(f"pixel:0.{r}.{c}.24.24" for r, c in cells)
    middle = ",".join(f"pixel:0.{r}.{c}.{x}.52" for r, c in cells for x in across)
    state, _ = probe(page, f"key:End,{corner},{middle}")
    corners, rows = state["pixels"][: len(cells)], state["pixels"][len(cells) :]
    for k, i in enumerate(reached + open_):
        assert (corners[k][:3] == [255, 255, 255]) == (i in open_), (i, corners[k])  # reached: filled; open: hollow
        row = rows[k * len(across) : (k + 1) * len(across)]
        assert min(sum(p[:3]) for p in row) < 450, (i, row)  # its id, in a dark shade of its colour
    assert state_dom(page).count("<canvas") == 6 + 1  # the legend's six symbols (drawn by the same code) and the pane


def state_dom(page: Path) -> str:
    done = subprocess.run([browser(), *FLAGS, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
    return done.stdout

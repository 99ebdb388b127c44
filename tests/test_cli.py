"""The `mapf-hybrid` command line: help, one-line usage errors (exit 2), eval end to end with resume, workers,
the paper columns, render, suites, algos, and Ctrl-C (exit 130, then resume)."""

from __future__ import annotations

import argparse
import csv
import functools
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from PIL import Image

import envs

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_evaluate import GreedyPolicy, defective_env_step, tiny_suite  # noqa: E402

from hybrid.eval import agents, cli, evaluate, report  # noqa: E402
from hybrid.eval.pictures import HEADER  # noqa: E402

PYTHON = sys.executable
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def tiny(monkeypatch):
    defective_env_step(monkeypatch)
    evaluate.register_suite("tiny", tiny_suite)
    with agents.registered("greedy", GreedyPolicy):
        yield
    evaluate.unregister_suite("tiny")


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def eval_args(out: Path, *extra) -> list:
    return [
        "eval",
        "--suite",
        "tiny",
        "--agents",
        2,
        4,
        "--algos",
        "greedy",
        "random",
        "--maps",
        3,
        "--out",
        out,
        "--no-progress",
        *extra,
    ]


def main_table(stdout: str) -> str:
    """The printed paper-layout table, without the decision-time part (timings differ run to run)."""
    return stdout.split("Decision time per step")[0]


def csv_without_timings(path: Path) -> list[dict]:
    return [
        {k: v for k, v in row.items() if k not in report.TIMING_COLUMNS}
        for row in csv.DictReader(io.StringIO(path.read_text()))
    ]


# --- help ---------------------------------------------------------------------------------------


def test_top_level_help(capsys):
    code, out, _ = run_cli(capsys, "--help")
    assert code == 0
    for name in ("eval", "render", "suites", "algos"):
        assert name in out
    assert set(cli.COMMANDS) >= {"eval", "render", "suites", "algos"}


@pytest.mark.parametrize("command", list(cli.COMMANDS))
def test_every_flag_is_explained(capsys, command):
    code, out, _ = run_cli(capsys, command, "--help")
    assert code == 0
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for action in sub.choices[command]._actions:
        assert action.help, f"{command} {action.option_strings} has no help"
        for flag in action.option_strings:
            assert flag in out


def test_eval_help_documents_seed_formula_and_overrides(capsys):
    _, out, _ = run_cli(capsys, "eval", "--help")
    flat = " ".join(out.split())
    assert "seed*1000000 + m*1000 + k" in flat
    assert "NAME:key=value" in flat and "episodes.jsonl" in flat


def test_no_command_is_a_usage_error(capsys):
    code, _, err = run_cli(capsys)
    assert code == 2 and "COMMAND" in err


def test_python_dash_m_and_console_script():
    done = subprocess.run([PYTHON, "-m", "hybrid", "--help"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert done.returncode == 0 and "eval" in done.stdout
    script = Path(PYTHON).with_name("mapf-hybrid")
    if script.exists():
        done = subprocess.run([str(script), "--version"], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and done.stdout.startswith("mapf-hybrid ")


# --- usage errors -------------------------------------------------------------------------------

COOP = ["eval", "--suite", "cooperative-16x16", "--no-progress"]


def test_first_map_plays_a_later_split(capsys, tmp_path):
    code, _, _ = run_cli(
        capsys, *COOP, "--algos", "random", "--first-map", "98", "--agents", "4", "--out", str(tmp_path)
    )
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert code == 0 and sorted(json.loads(line)["map"] for line in lines) == [98, 99]


def test_an_empty_out_is_refused(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(capsys, *COOP, "--algos", "random", "--maps", "1", "--agents", "4", "--out", "")
    assert code == 2 and "argument --out: must name a folder" in err and not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "argv, message",
    [
        (["eval", "--suite", "nope", "--algos", "random"], "unknown suite 'nope'; known suites: cooperative-16x16"),
        (COOP + ["--algos", "nope"], "unknown algorithm 'nope'; valid: random, astar, pibt"),
        (
            COOP + ["--algos", "random", "--agents", "4", "17"],
            "agent count 17 is out of range: suite 'cooperative-16x16' has 16 agents per map",
        ),
        (COOP + ["--algos", "random", "--maps", "101"], "maps must be in 1..100"),
        (COOP + ["--algos", "random", "--maps", "0"], "argument --maps: must be an integer in 1..1,000, got 0"),
        (COOP + ["--algos", "random", "--first-map", "100"], "the first map must be in 0..99"),
        (COOP + ["--algos", "random", "--first-map", "98", "--maps", "3"], "maps must be in 1..2"),
        (COOP + ["--algos", "random", "--workers", "0"], "argument --workers: must be an integer in 1..1,024, got 0"),
        (COOP + ["--algos", "random", "--agents", "x"], "argument --agents: not an integer: 'x'"),
        (COOP + ["--algos", "random", "--bogus"], "unrecognized arguments: --bogus"),
        (COOP + ["--algos", "random", "--collision", "bump"], "argument --collision: invalid choice: 'bump'"),
        (
            COOP + ["--algos", "random:bogus=1"],
            "'random:bogus=1': random has no option 'bogus'; valid: avoid_obstacles",
        ),
        (COOP + ["--algos", "random:bogus"], "is not key=value"),
        (COOP + ["--algos", "pibt:foo=1"], "pibt has no option 'foo'; valid: none"),
        (COOP + ["--algos", "lacam:node_limit=1e24"], "node_limit must be an integer"),
        (COOP + ["--algos", "random", "--max-steps", "1e24"], "argument --max-steps: not an integer: '1e24'"),
        (COOP + ["--algos", "random", "--max-steps", str(10**23)], "argument --max-steps: "),
        (COOP + ["--algos", "random", "--max-steps", "100001"], "must be an integer in 1..100,000"),
        (COOP + ["--algos", "random", "--seed", str(2**70)], "argument --seed: "),
        (COOP + ["--algos", "random", "--seed", "-1"], "argument --seed: must be an integer in 0..999,999,999"),
        (COOP + ["--algos", "random", "--agents", "1000"], "argument --agents: must be an integer in 1..999"),
        (COOP + ["--algos", "random", "--first-map", "nan"], "argument --first-map: not an integer: 'nan'"),
        (COOP + ["--algos", "random", "--workers", "inf"], "argument --workers: not an integer: 'inf'"),
        (COOP + ["--algos", "mamcts:iterations=1000000000000"], "iterations=1000000000000 reserves a tree of"),
        (
            ["render", "--suite", "cooperative-16x16", "--algo", "random", "--out", "{tmp}/x.mp4"],
            "--out must end in .gif, .png or .svg",
        ),
        (
            ["render", "--suite", "cooperative-16x16", "--algo", "random", "--map", "100", "--out", "{tmp}/x.gif"],
            "--map must be in 0..99",
        ),
        (
            ["render", "--suite", "cooperative-16x16", "--algo", "random", "--agents", "17", "--out", "{tmp}/x.gif"],
            "--agents 17 is out of range",
        ),
        (
            ["render", "--suite", "cooperative-16x16", "--algo", "random", "--scale", "100000", "--out", "{tmp}/x.gif"],
            "use a smaller --scale",
        ),
    ],
)
def test_usage_errors_are_one_line_exit_2(capsys, tmp_path, argv, message):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    out_dir = tmp_path / "out"
    if argv[0] == "eval":
        argv += ["--out", str(out_dir)]
    code, out, err = run_cli(capsys, *argv)
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out_dir.exists()


def test_missing_required_flag(capsys):
    code, _, err = run_cli(capsys, "eval", "--suite", "tiny")
    assert code == 2 and "the following arguments are required: --algos, --out" in err
    assert len(err.strip().splitlines()) == 1


# --- eval end to end ----------------------------------------------------------------------------


def test_eval_end_to_end_resume_and_determinism(capsys, tiny, tmp_path):
    code, out, err = run_cli(capsys, *eval_args(tmp_path / "a"))
    assert code == 0, err
    for name in ("episodes.jsonl", "results.csv", "results.md", "results.png"):
        assert (tmp_path / "a" / name).exists()
    assert len((tmp_path / "a" / "episodes.jsonl").read_text().splitlines()) == 12
    assert "greedy" in out and "random" in out and "Decision time per step" in out
    assert "paper" not in main_table(out)  # the paper has no table for this suite
    assert "mapf-hybrid eval --suite tiny" in (tmp_path / "a" / "results.md").read_text()

    code, again, err = run_cli(capsys, *eval_args(tmp_path / "a"))  # resume: nothing left to run
    assert code == 0 and "resumed: 12 of 12 episodes" in err
    assert len((tmp_path / "a" / "episodes.jsonl").read_text().splitlines()) == 12
    assert main_table(again) == main_table(out)

    code, fresh, _ = run_cli(capsys, *eval_args(tmp_path / "b"))  # the same command from scratch
    assert code == 0 and main_table(fresh) == main_table(out)
    assert csv_without_timings(tmp_path / "b" / "results.csv") == csv_without_timings(tmp_path / "a" / "results.csv")


def test_eval_workers_same_table(capsys, tiny, tmp_path):
    code, one, _ = run_cli(capsys, *eval_args(tmp_path / "one", "--workers", 1))
    assert code == 0
    code, two, _ = run_cli(capsys, *eval_args(tmp_path / "two", "--workers", 2))
    assert code == 0
    assert main_table(one) == main_table(two)
    assert csv_without_timings(tmp_path / "one" / "results.csv") == csv_without_timings(
        tmp_path / "two" / "results.csv"
    )


def test_eval_override_label_is_the_row(capsys, tiny, tmp_path):
    code, out, err = run_cli(
        capsys,
        "eval",
        "--suite",
        "tiny",
        "--agents",
        4,
        "--maps",
        2,
        "--no-progress",
        "--algos",
        "random",
        "random:avoid_obstacles=false",
        "--out",
        tmp_path,
    )
    assert code == 0, err
    assert "random:avoid_obstacles=false" in out
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert [r["algo"] for r in rows] == ["random", "random:avoid_obstacles=false"]


def test_compare_pairs_the_episodes_of_two_runs(capsys, tiny, tmp_path):
    """Two eval runs (other folders, other algorithms) of the same suite and seeds pair up episode by episode;
    an algorithm no run played, or an empty folder, is a one-line usage error."""
    assert run_cli(capsys, *eval_args(tmp_path / "a"))[0] == 0
    code, _, err = run_cli(
        capsys,
        "eval",
        "--suite",
        "tiny",
        "--agents",
        2,
        4,
        "--algos",
        "random:avoid_obstacles=false",
        "--maps",
        3,
        "--out",
        tmp_path / "b",
        "--no-progress",
    )
    assert code == 0, err
    code, out, err = run_cli(
        capsys, "compare", tmp_path / "a", tmp_path / "b", "--a", "greedy", "--b", "random:avoid_obstacles=false"
    )
    assert code == 0, err
    rows = [line for line in out.splitlines() if line.startswith("| tiny")]
    assert [row.split("|")[2:4] for row in rows] == [[" 2 ", " 3 "], [" 4 ", " 3 "]]
    for argv, message in (
        [(tmp_path / "a", "--a", "greedy", "--b", "astar"), "no episode of 'astar'"],
        [(tmp_path / "none", "--a", "greedy", "--b", "random"), "holds no episodes.jsonl"],
    ):
        folder, *flags = argv
        code, _, err = run_cli(capsys, "compare", folder, *flags)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1


def test_compare_paper_default_and_flags(capsys, tmp_path):
    base = ["eval", "--suite", "cooperative-16x16", "--agents", 4, "--algos", "astar", "--maps", 2, "--no-progress"]
    code, out, _ = run_cli(capsys, *base, "--out", tmp_path / "a")
    assert code == 0 and "4 paper" in out and "0.84" in out and "Table 1" in out
    code, out, _ = run_cli(capsys, *base, "--out", tmp_path / "b", "--no-compare-paper")
    assert code == 0 and "paper" not in main_table(out)
    code, out, _ = run_cli(capsys, *base, "--out", tmp_path / "c", "--max-steps", 32)  # not the paper's settings
    assert code == 0 and "paper" not in main_table(out)
    code, out, _ = run_cli(capsys, *base, "--out", tmp_path / "d", "--max-steps", 32, "--compare-paper")
    assert code == 0 and "4 paper" in out


def test_failed_episode_exits_1(capsys, tiny, tmp_path):
    from test_evaluate import TeleportingPolicy

    with agents.registered("teleport", TeleportingPolicy):
        code, _, err = run_cli(
            capsys,
            "eval",
            "--suite",
            "tiny",
            "--agents",
            4,
            "--algos",
            "teleport",
            "--maps",
            1,
            "--out",
            tmp_path,
            "--no-progress",
        )
    assert code == 1 and "is invalid" in err and "Traceback" not in err


# --- render, suites, algos ----------------------------------------------------------------------


def test_render_gif_and_png(capsys, tiny, tmp_path):
    code, out, err = run_cli(
        capsys,
        "render",
        "--suite",
        "tiny",
        "--map",
        2,
        "--agents",
        4,
        "--algo",
        "greedy",
        "--out",
        tmp_path / "ep.gif",
        "--scale",
        1,
    )
    assert code == 0, err
    steps = int(out.split(" steps;")[0].rsplit(" ", 1)[1])
    with Image.open(tmp_path / "ep.gif") as gif:
        assert gif.n_frames == steps + 1 and gif.size == (5 * 16, 5 * 16 + HEADER)
    code, _, _ = run_cli(
        capsys,
        "render",
        "--suite",
        "tiny",
        "--map",
        2,
        "--algo",
        "greedy",
        "--out",
        tmp_path / "last.png",
        "--scale",
        3,
    )
    assert code == 0
    with Image.open(tmp_path / "last.png") as png:
        assert png.size == (5 * 16 * 3, 5 * 16 * 3 + HEADER)


def test_suites_and_algos(capsys, tiny):
    code, out, _ = run_cli(capsys, "suites")
    assert code == 0
    assert (
        "cooperative-16x16: 100 maps, 16x16, agent counts 4 8 16 (the first k agents of each map's scenario); the paper's Table 1"
        in out
    )
    assert "labmaze-15x15: 100 maps, 15x15" in out and "tiny: 3 maps, 5x5, 4 agents per map" in out
    assert (
        "pogema-random: 128 maps, 17x17 to 21x21, agent counts 8 16 24 32 48 64 (each its own instance); "
        "soft collisions, on_target nothing, 128 steps" in out
    )
    for name in ("pogema-mazes", "pogema-warehouse", "pogema-puzzles"):
        assert f"{name}: " in out
    assert "pogema-movingai: 128 maps, 64x64, agent counts 64 128 192 256 (each its own instance); " in out
    assert "256 steps" in out
    code, out, _ = run_cli(capsys, "algos")
    assert code == 0
    names = [line.split(":")[0] for line in out.splitlines() if not line.startswith(" ")]
    assert names[:3] == ["random", "astar", "pibt"] and "subgoal_mamcts" in names and "greedy" in names
    assert "    options: time_budget, node_limit, anytime" in out and "default 100,000" in out


def test_eval_help_lists_every_registered_suite(capsys, tiny):
    assert cli.main(["eval", "--help"]) == 0
    text = "".join(capsys.readouterr().out.split())  # argparse may wrap a name at its hyphen
    for name in evaluate.suite_names():
        assert name in text, name


HOSTILE = ["1e24", "-1", "nan", "inf", str(2**70), "abc", "true", "2**70"]


def _one_line(exc: BaseException) -> bool:
    return len(str(exc).splitlines()) == 1


@pytest.mark.parametrize("name", [n for n in agents.algorithm_names() if n != "learned"])
def test_every_override_key_takes_hostile_values_at_parse_or_make_time(name):
    """Every key of every algorithm, fed 1e24, -1, nan, inf, 2**70, text and true: a one-line AlgorithmError when
    the spec is parsed or the agent built, or a built agent (a value in range, e.g. -1 for r_target); never later."""
    from hybrid.mcts.config import NETWORK_PRESETS

    options = agents.algorithm_options(name)
    for key, kind in options.items():
        if not {"int", "float", "bool"} & set(kind.replace("|", " ").split()):
            continue
        for value in HOSTILE:
            label = f"{name}:{key}={value}"
            try:
                agents.parse_spec(label)
            except agents.AlgorithmError as exc:
                assert _one_line(exc), label
                continue
            assert value in ("-1", "true"), f"{label} passed the parser"
            if name in NETWORK_PRESETS:  # built on the same SearchConfig as the other presets (a network load each)
                continue
            try:
                agents.make_agent(label)
            except agents.AlgorithmError as exc:
                assert _one_line(exc), label


@pytest.mark.parametrize("flag", ["--agents", "--maps", "--first-map", "--workers", "--max-steps", "--seed"])
def test_every_numeric_eval_flag_refuses_hostile_values_in_one_line(capsys, tiny, tmp_path, flag):
    for value in ["1e24", "-1", "nan", "inf", str(2**70), "abc", "true", "0x10", "2**70"]:
        argv = ["eval", "--suite", "tiny", "--algos", "random", flag, value, "--out", tmp_path / "x", "--no-progress"]
        code, out, err = run_cli(capsys, *argv)
        assert code == 2, (flag, value, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and f"argument {flag}" in err
        assert not (tmp_path / "x").exists()


def _full_disk_after(monkeypatch, budget: int) -> None:
    """os.write of episodes.jsonl writes `budget` bytes in all (the last write short), then raises ENOSPC."""
    import errno

    left = [budget]

    def write(fd, data):
        if left[0] <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = min(len(data), left[0])
        left[0] -= n
        return os.write(fd, bytes(data[:n]))

    monkeypatch.setattr(evaluate.EpisodeLog, "_write", staticmethod(write))


def test_a_full_disk_keeps_whole_lines_says_so_in_one_line_and_the_rerun_resumes(capsys, tiny, tmp_path, monkeypatch):
    code, clean, _ = run_cli(capsys, *eval_args(tmp_path / "clean"))
    assert code == 0
    size = (tmp_path / "clean" / evaluate.EPISODES_FILE).stat().st_size
    with monkeypatch.context() as patch:
        _full_disk_after(patch, size // 3)  # a third of the records' bytes: the last write is cut short
        code, out, err = run_cli(capsys, *eval_args(tmp_path / "full"))
    assert code == 1 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "the disk is full (ENOSPC" in err and "rerun the same command to resume" in err
    data = (tmp_path / "full" / evaluate.EPISODES_FILE).read_bytes()
    assert 0 < len(data) < size and data.endswith(b"\n")
    assert all(json.loads(line) for line in data.splitlines())
    code, out, err = run_cli(capsys, *eval_args(tmp_path / "full"))
    assert code == 0 and "resumed:" in err
    assert csv_without_timings(tmp_path / "full" / "results.csv") == csv_without_timings(
        tmp_path / "clean" / "results.csv"
    )


def test_a_full_disk_while_writing_the_tables_leaves_them_whole_or_absent(capsys, tiny, tmp_path, monkeypatch):
    import errno

    def full_plot(report_, path):
        Path(path).write_bytes(b"\x89PNG half")
        raise OSError(errno.EDQUOT, os.strerror(errno.EDQUOT), str(path))

    with monkeypatch.context() as patch:
        patch.setattr(report, "plot", full_plot)
        code, out, err = run_cli(capsys, *eval_args(tmp_path))
    assert code == 1 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "the disk is full (EDQUOT" in err and "every episode is kept" in err
    assert not (tmp_path / "results.png").exists() and not (tmp_path / "results.csv").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [evaluate.EPISODES_FILE]
    code, out, err = run_cli(capsys, *eval_args(tmp_path))
    assert code == 0 and (tmp_path / "results.png").read_bytes().startswith(b"\x89PNG\r\n")


def _records(folder: Path) -> list[dict]:
    return evaluate.read_episodes(folder / evaluate.EPISODES_FILE)


def test_eval_on_a_benchmark_suite_plays_its_rules_and_counts(capsys, tmp_path):
    argv = ["eval", "--suite", "pogema-puzzles", "--algos", "pibt", "--maps", 2, "--no-progress"]
    code, out, err = run_cli(capsys, *argv, "--out", tmp_path / "a")
    assert code == 0, err
    records = _records(tmp_path / "a")
    assert sorted({r["agents"] for r in records}) == [2, 3, 4] and len(records) == 6
    assert {(r["collision"], r["on_target"], r["max_steps"]) for r in records} == {("soft", "nothing", 128)}
    assert "soft, on_target=nothing, 128 steps" in " ".join(out.split())
    suite = envs.load_suite("pogema-puzzles")
    names = {(r["map"], r["agents"]): r["scenario"] for r in records}
    assert names[(1, 3)] == suite.instance(1, 3).name == "pogema-puzzles/001 puzzle-01 (seed 0), 3 agents"
    # a flag given overrides the suite's rule, the others stay the suite's
    code, _, err = run_cli(
        capsys, *argv, "--agents", 4, "--collision", "priority", "--max-steps", 20, "--out", tmp_path / "b"
    )
    assert code == 0, err
    assert {(r["agents"], r["collision"], r["on_target"], r["max_steps"]) for r in _records(tmp_path / "b")} == {
        (4, "priority", "nothing", 20)
    }


def test_eval_on_a_paper_suite_keeps_the_papers_rules_and_counts(capsys, tmp_path):
    argv = ["eval", "--suite", "cooperative-16x16", "--algos", "random", "--maps", 1, "--no-progress"]
    code, _, err = run_cli(capsys, *argv, "--out", tmp_path)
    assert code == 0, err
    records = _records(tmp_path)
    assert sorted(r["agents"] for r in records) == [4, 8, 16]
    assert {(r["collision"], r["on_target"], r["max_steps"]) for r in records} == {("random_priority", "finish", 64)}


def test_render_a_benchmark_instance(capsys, tmp_path):
    argv = ["render", "--suite", "pogema-puzzles", "--map", 1, "--agents", 3, "--algo", "pibt", "--scale", 1]
    code, out, err = run_cli(capsys, *argv, "--out", tmp_path / "p.png")
    assert code == 0, err
    assert out.startswith("pogema-puzzles map 1, 3 agents, pibt") and (tmp_path / "p.png").exists()


# --- Ctrl-C -------------------------------------------------------------------------------------

INTERRUPT_SCRIPT = """
import os, sys, time
sys.path.insert(0, {tests!r})
from test_evaluate import GreedyPolicy, tiny_suite
from hybrid.eval import agents, cli, evaluate

class Slow(GreedyPolicy):
    def act(self, env):
        time.sleep(float(os.environ.get("SLOW", "0")))
        return super().act(env)

evaluate.register_suite("tiny", tiny_suite)
agents.register("slow", Slow)
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_ctrl_c_saves_lines_exits_130_and_resumes(tmp_path, workers):
    script = tmp_path / "run.py"
    script.write_text(INTERRUPT_SCRIPT.format(tests=str(Path(__file__).resolve().parent)))
    out = tmp_path / "out"
    argv = [
        PYTHON,
        str(script),
        "eval",
        "--suite",
        "tiny",
        "--agents",
        "2",
        "4",
        "--algos",
        "slow",
        "--maps",
        "3",
        "--out",
        str(out),
        "--workers",
        str(workers),
        "--no-progress",
    ]
    log = out / "episodes.jsonl"
    # SIGINT at its default in the child even when pytest itself runs with it ignored (a background job of a
    # non-interactive shell: `python -m pytest &`), since Python keeps an inherited SIG_IGN and never raises
    # KeyboardInterrupt then
    proc = subprocess.Popen(
        argv,
        env={**os.environ, "SLOW": "0.5"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (log.exists() and log.read_text().count("\n") >= 1):
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "rerun the same command to resume" in err and "Traceback" not in err
    saved = log.read_text()
    assert saved.endswith("\n") and 1 <= saved.count("\n") < 6

    done = subprocess.run(argv, env={**os.environ, "SLOW": "0"}, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"resumed: {saved.count(chr(10))} of 6 episodes" in done.stderr
    assert log.read_text().startswith(saved) and log.read_text().count("\n") == 6


# --- SIGKILL --------------------------------------------------------------------------------------


def _eval_argv(script: Path, out: Path, workers: int) -> list[str]:
    return [PYTHON, str(script), "eval", "--suite", "tiny", "--agents", "2", "4", "--algos", "slow", "--maps",
            "3", "--out", str(out), "--workers", str(workers), "--no-progress"]  # fmt: skip


def _children(pid: int) -> list[int]:
    """The live processes whose parent is `pid` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _start_slow_eval(tmp_path: Path, workers: int) -> tuple[subprocess.Popen, list[str], Path]:
    script = tmp_path / "run.py"
    script.write_text(INTERRUPT_SCRIPT.format(tests=str(Path(__file__).resolve().parent)))
    argv = _eval_argv(script, tmp_path / "out", workers)
    log = tmp_path / "out" / "episodes.jsonl"
    proc = subprocess.Popen(
        argv, env={**os.environ, "SLOW": "0.3"}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (log.exists() and log.read_text().count("\n") >= 1):
        time.sleep(0.02)
    return proc, argv, log


def _table(records_path: Path) -> list[tuple]:
    from hybrid.eval.evaluate import read_episodes

    rows = [
        {k: v for k, v in r.items() if k not in ("decision_time", "wall_time")} for r in read_episodes(records_path)
    ]
    return sorted(tuple(sorted(r.items(), key=lambda kv: kv[0])) for r in rows)


@pytest.mark.slow
def test_sigkill_of_the_parent_takes_the_workers_and_the_lock_with_it(tmp_path):
    proc, argv, log = _start_slow_eval(tmp_path, workers=2)
    assert len(_children(proc.pid)) >= 2  # the parent and its two workers are running
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 10
    while _group_alive(proc.pid) and time.monotonic() < deadline:  # the workers die with their parent
        time.sleep(0.05)
    assert not _group_alive(proc.pid), "workers outlived their killed parent"
    done = subprocess.run(argv, env={**os.environ, "SLOW": "0"}, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr  # no "being written by another run": the lock died too
    clean = subprocess.run(
        [*argv[:-4], str(tmp_path / "clean"), *argv[-3:]], env={**os.environ, "SLOW": "0"}, capture_output=True,
        text=True, timeout=120,
    )  # fmt: skip
    assert clean.returncode == 0, clean.stderr
    assert _table(log) == _table(tmp_path / "clean" / "episodes.jsonl")


@pytest.mark.slow
def test_sigkill_of_a_worker_is_one_line_and_resumes(tmp_path):
    proc, argv, log = _start_slow_eval(tmp_path, workers=2)
    workers = _children(proc.pid)
    assert workers
    os.kill(workers[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert "a worker process died" in err and "rerun the same command to resume" in err and "Traceback" not in err
    kept = log.read_text()
    assert kept.count("\n") >= 1
    done = subprocess.run(argv, env={**os.environ, "SLOW": "0"}, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert log.read_text().startswith(kept) and log.read_text().count("\n") == 6


# --- eval on the user's own MovingAI files (--map-file, --scen) --------------------------------

USER_MAP = "type octile\nheight 4\nwidth 5\nmap\n.....\n.@@..\n.....\n..T..\n"  # 5 wide, 4 high, 17 free cells
USER_LINES = [(0, 0, 4, 3), (4, 0, 0, 3), (0, 2, 4, 2)]  # start x, y, goal x, y (x: the column)


def scen_text(lines=USER_LINES, map_file="tiny.map", width=5, height=4) -> str:
    rows = [f"0\t{map_file}\t{width}\t{height}\t{sx}\t{sy}\t{gx}\t{gy}\t0" for sx, sy, gx, gy in lines]
    return "version 1\n" + "\n".join(rows) + "\n"


@pytest.fixture
def user_files(tmp_path) -> tuple[Path, Path]:
    """A tiny MovingAI map and a three-agent scenario of it, written to tmp_path."""
    (tmp_path / "tiny.map").write_text(USER_MAP)
    (tmp_path / "tiny.scen").write_text(scen_text())
    return tmp_path / "tiny.map", tmp_path / "tiny.scen"


def user_eval(out: Path, map_file: Path, *extra) -> list:
    return ["eval", "--map-file", map_file, "--algos", "pibt", "astar", "--out", out, "--no-progress", *extra]


def test_a_map_and_scen_file_play_the_first_k_lines_under_classic_rules_and_resume(capsys, user_files, tmp_path):
    from envs.suites import user_files as uf

    map_file, scen = user_files
    code, out, err = run_cli(capsys, *user_eval(tmp_path / "a", map_file, "--scen", scen, scen, "--agents", 2, 3))
    assert code == 0, err
    records = _records(tmp_path / "a")
    label = uf.read_user_files(map_file, [scen, scen]).label
    assert label.startswith("file:tiny@") and {r["suite"] for r in records} == {label} and len(records) == 8
    assert {(r["map"], r["agents"]) for r in records} == {(m, k) for m in (0, 1) for k in (2, 3)}  # a file per map
    assert {(r["collision"], r["on_target"], r["max_steps"], r["scenario"]) for r in records} == {
        ("soft", "nothing", 64, "tiny")
    }
    assert label in out and "Decision time per step" in out and (tmp_path / "a" / "results.csv").exists()
    suite = evaluate.load_named_suite(label, folder=tmp_path / "a")  # what view --from replays: the kept copy
    assert suite.instance(1, 2).starts.tolist() == [[0, 0], [0, 4]]  # the first 2 lines, (row, col) = (y, x)
    assert suite.instance(0, 3).goals.tolist() == [[3, 4], [3, 0], [2, 4]]

    code, again, err = run_cli(capsys, *user_eval(tmp_path / "a", map_file, "--scen", scen, scen, "--agents", 2, 3))
    assert code == 0 and "resumed: 8 of 8 episodes" in err and main_table(again) == main_table(out)
    code, out, err = run_cli(
        capsys, "view", "--from", tmp_path / "a", "--map", 1, "--agents", 2, "--out", tmp_path / "v.html"
    )
    assert code == 0 and "pibt: CSR" in out and "astar: CSR" in out, err
    code, out, err = run_cli(capsys, "compare", tmp_path / "a", "--a", "pibt", "--b", "astar")
    assert code == 0 and label in out, err


def test_without_agents_a_scen_plays_all_its_lines_or_asks_for_agents(capsys, user_files, tmp_path):
    map_file, scen = user_files
    code, _, err = run_cli(capsys, *user_eval(tmp_path / "a", map_file, "--scen", scen))
    assert code == 0, err
    assert {r["agents"] for r in _records(tmp_path / "a")} == {3}
    big = tmp_path / "big.map"
    big.write_text("type octile\nheight 12\nwidth 12\nmap\n" + "............\n" * 12)
    cells = [(x, y) for y in range(12) for x in range(12)][: cli.MAX_DEFAULT_AGENTS + 1]
    (tmp_path / "big.scen").write_text(scen_text([(x, y, 11 - x, 11 - y) for x, y in cells], "big.map", 12, 12))
    code, _, err = run_cli(capsys, *user_eval(tmp_path / "b", big, "--scen", tmp_path / "big.scen"))
    assert code == 2 and f"over {cli.MAX_DEFAULT_AGENTS} to play at once by default: choose --agents" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "b").exists()


def test_without_scen_pogema_places_the_agents_seeded_by_the_map_index(capsys, user_files, tmp_path):
    map_file, _ = user_files
    argv = ["--agents", 2, 4, "--maps", 3, "--first-map", 1]
    code, out, err = run_cli(capsys, *user_eval(tmp_path / "a", map_file, *argv))
    assert code == 0, err
    records = _records(tmp_path / "a")
    assert {(r["map"], r["agents"]) for r in records} == {(m, k) for m in (1, 2, 3) for k in (2, 4)}
    grid = envs.Grid.from_movingai(map_file)
    label = records[0]["suite"]
    suite = evaluate.load_named_suite(label, folder=tmp_path / "a")
    for m, k in ((1, 2), (3, 4)):
        placed = envs.pogema_scenario(grid=grid, num_agents=k, seed=m)  # POGEMA's placement, seed = map index
        assert suite.instance(m, k).starts.tolist() == placed.starts.tolist()
        assert suite.instance(m, k).goals.tolist() == placed.goals.tolist()
    code, again, err = run_cli(capsys, *user_eval(tmp_path / "a", map_file, *argv))  # resume
    assert code == 0 and "resumed: 12 of 12 episodes" in err and main_table(again) == main_table(out)
    code, fresh, err = run_cli(capsys, *user_eval(tmp_path / "b", map_file, *argv))  # from scratch: the same
    assert code == 0 and main_table(fresh) == main_table(out)
    assert csv_without_timings(tmp_path / "b" / "results.csv") == csv_without_timings(tmp_path / "a" / "results.csv")
    code, out, err = run_cli(capsys, *user_eval(tmp_path / "a", map_file, "--agents", 2, "--max-steps", 30))
    assert code == 2 and "holds episodes run with" in err  # a rule flag overrides, so it is another run's


@pytest.mark.parametrize(
    "change",
    [
        lambda root: (root / "tiny.map").write_text(USER_MAP.replace("..T..", "..@..")),
        lambda root: (root / "tiny.scen").write_text(scen_text(USER_LINES[::-1])),
        lambda root: (root / "tiny.map").write_text(USER_MAP + "\n"),  # any byte: it is another file
    ],
    ids=["map", "scen", "one-byte"],
)
@pytest.mark.parametrize("kept", [True, False], ids=["kept-copy", "records-only"])
def test_a_changed_file_is_refused_in_one_line(capsys, user_files, tmp_path, change, kept):
    from envs.suites import user_files as uf

    map_file, scen = user_files
    argv = user_eval(tmp_path / "a", map_file, "--scen", scen)
    assert run_cli(capsys, *argv)[0] == 0
    if not kept:
        uf.folder_file(tmp_path / "a").unlink()
    before = (tmp_path / "a" / "episodes.jsonl").read_bytes()
    change(tmp_path)
    code, _, err = run_cli(capsys, *argv)
    assert code == 2 and "a map or scenario file changed, or these are others; use another --out" in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert (tmp_path / "a" / "episodes.jsonl").read_bytes() == before


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--map-file", "{tmp}/nope.map", "--agents", "2"], "nope.map: cannot read it (No such file or directory)"),
        (["--map-file", "{tmp}", "--agents", "2"], "a folder, not a regular file"),
        (["--map-file", "{tmp}/bad.map", "--agents", "2"], "bad.map: header says height 4, the map has 2 rows"),
        (["--map-file", "{tmp}/binary.map", "--agents", "2"], "binary.map: a binary file"),
        (["--map-file", "{map}", "--scen", "{tmp}/nope.scen"], "nope.scen: cannot read it"),
        (["--map-file", "{map}", "--scen", "{tmp}/other.scen"], "the scenario names map 'other.map', not 'tiny.map'"),
        (["--map-file", "{map}", "--scen", "{tmp}/size.scen"], "scenario is for a 4x6 map, tiny.map is 4x5"),
        (["--map-file", "{map}", "--scen", "{scen}", "--agents", "4"], "tiny.scen: asked for 4 agents, the file has 3"),
        (["--map-file", "{map}", "--scen", "{scen}", "--maps", "2"], "maps must be in 1..1"),
        (["--map-file", "{map}", "--scen", "{tmp}/empty.scen"], "empty.scen: a scenario needs at least one agent"),
        (["--map-file", "{map}", "--scen", "{tmp}/wall.scen"], "wall.scen: agent 1: start (1, 1) is on an obstacle"),
        (["--map-file", "{map}", "--scen", "{tmp}/twice.scen"], "twice.scen: agents 0 and 1 share the goal cell"),
        (["--map-file", "{map}", "--scen", "{tmp}/short.scen"], "short.scen:2: expected 9 fields, got 4"),
        (["--map-file", "{map}"], "--map-file without --scen needs --agents K"),
        (["--map-file", "{map}", "--agents", "30"], "tiny.map: cannot place 30 agents"),
        (
            ["--map-file", "{map}", "--agents", "2", "--first-map", "999", "--maps", "2"],
            "1001 placements, at most 1000",
        ),
        (["--map-file", "{map}", "--scen"], "argument --scen: expected at least one argument"),
        (["--suite", "cooperative-16x16", "--scen", "{scen}"], "--scen needs --map-file"),
        (
            ["--suite", "cooperative-16x16", "--map-file", "{map}"],
            "argument --map-file: not allowed with argument --suite",
        ),
        ([], "one of the arguments --suite --map-file is required"),
    ],
)
def test_bad_user_files_are_one_line_exit_2(capsys, user_files, tmp_path, argv, message):
    (tmp_path / "bad.map").write_text("type octile\nheight 4\nwidth 5\nmap\n.....\n.....\n")
    (tmp_path / "binary.map").write_bytes(b"type octile\0\n")
    (tmp_path / "other.scen").write_text(scen_text(map_file="other.map"))
    (tmp_path / "size.scen").write_text(scen_text(width=6))
    (tmp_path / "empty.scen").write_text("version 1\n")
    (tmp_path / "wall.scen").write_text(scen_text([(0, 0, 4, 3), (1, 1, 0, 3)]))
    (tmp_path / "twice.scen").write_text(scen_text([(0, 0, 4, 3), (4, 0, 4, 3)]))
    (tmp_path / "short.scen").write_text("version 1\n0\ttiny.map\t5\t4\n")
    paths = {"{tmp}": str(tmp_path), "{map}": str(user_files[0]), "{scen}": str(user_files[1])}
    argv = [functools.reduce(lambda a, kv: a.replace(*kv), paths.items(), arg) for arg in argv]
    out = tmp_path / "out"
    code, stdout, err = run_cli(capsys, "eval", *argv, "--algos", "pibt", "--out", out, "--no-progress")
    assert code == 2 and message in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and not stdout
    assert not out.exists()


def test_a_user_suite_needs_its_eval_folder(capsys, user_files, tmp_path):
    map_file, scen = user_files
    assert run_cli(capsys, *user_eval(tmp_path / "a", map_file, "--scen", scen))[0] == 0
    label = _records(tmp_path / "a")[0]["suite"]
    code, _, err = run_cli(capsys, "render", "--suite", label, "--algo", "pibt", "--out", tmp_path / "x.gif")
    assert code == 2 and "is a user's own map (eval --map-file): replay its episodes with view --from DIR" in err
    (tmp_path / "a" / "user-files.json").unlink()
    code, _, err = run_cli(capsys, "view", "--from", tmp_path / "a", "--algos", "pibt", "--out", tmp_path / "v.html")
    assert code == 2 and "user-files.json (written by eval --map-file) is missing" in err
    assert len(err.strip().splitlines()) == 1


# --- the docs -----------------------------------------------------------------------------------

DOC = ROOT / "docs" / "evaluation.md"


def test_doc_examples_parse_and_every_flag_is_documented():
    text = DOC.read_text()
    block = text.split("## Running")[1].split("```")[1]
    commands = [line.split() for line in block.strip().splitlines()]
    assert commands and all(c[0] == "mapf-hybrid" for c in commands)
    parser = cli.build_parser()
    for argv in commands:
        parser.parse_args(argv[1:])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for action in sub.choices["eval"]._actions:
        for flag in action.option_strings:
            assert flag in text or flag in ("-h", "--help"), flag

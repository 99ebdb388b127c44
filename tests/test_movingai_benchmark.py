"""MovingAI's MAPF benchmark suites: their maps and scenarios against the benchmark's own numbers and lines,
their rules and step limits, the text parsers, and the import from the mirror."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import envs
from envs.errors import ScenarioError
from envs.generators import shortest_path_lengths
from envs.suites import SuiteError, load_suite
from envs.suites import movingai_benchmark as mb
from envs.suites import suite as suite_module
from tests.hostile_files import POSIX, make_hostile, unblocked_fifo

MIRROR = Path(os.environ.get("MOVINGAI_MIRROR_REPO", "/work/.mirror/Chengxixu1204+MAPF-Chengxi/repo"))

# map: (shape, free cells |V| as the benchmark's papers list them, first line of <map>-random-1.scen as
# (start_x, start_y, goal_x, goal_y), first line of <map>-random-25.scen)
EXPECTED = {
    "random-32-32-10": ((32, 32), 922, (11, 6, 7, 18)),
    "random-32-32-20": ((32, 32), 819, (5, 16, 31, 24)),
    "room-32-32-4": ((32, 32), 682, (21, 14, 9, 0)),
    "maze-32-32-2": ((32, 32), 666, (15, 2, 1, 27)),
    "warehouse-10-20-10-2-1": ((63, 161), 5699, (143, 57, 10, 16)),
    "den520d": ((257, 256), 28178, (228, 115, 123, 167)),
}


@pytest.mark.parametrize("name", mb.SUITE_NAMES)
def test_suite_holds_the_maps_scenarios_and_classic_rules(name: str) -> None:
    spec = mb.MAPS[name]
    shape, free, (sx, sy, gx, gy) = EXPECTED[spec.map_name]
    suite = load_suite(name)
    assert len(suite) == mb.SCENARIOS_PER_MAP and suite.agent_counts == spec.agent_counts
    assert suite.placement == envs.suites.FIRST_AGENTS and set(suite.map_names) == {spec.map_name}
    assert [sc.name for sc in suite] == [f"{name}/{spec.map_name}-random-{i}" for i in range(1, 26)]
    grid = suite[0].grid
    assert grid.shape == shape and grid.num_free == free
    assert all(sc.grid == grid and sc.num_agents == max(spec.agent_counts) for sc in suite)
    # MovingAI's lines are x (column) first: agent 0 of random-1 is the file's first line.
    assert suite[0].starts[0].tolist() == [sy, sx] and suite[0].goals[0].tolist() == [gy, gx]
    steps = suite.settings.max_episode_steps
    assert suite.settings == envs.EnvSettings(
        collision="soft", on_target="nothing", max_episode_steps=steps, obs_radius=5
    )
    longest = max(int(shortest_path_lengths(sc).max()) for sc in suite)
    assert suite.info["longest_shortest_path"] == longest and steps == mb.step_limit(longest) >= 3 * longest
    k = spec.agent_counts[0]
    small = suite.instance(3, k)
    assert np.array_equal(small.starts, suite[3].starts[:k]) and np.array_equal(small.goals, suite[3].goals[:k])


def test_step_limit_rounds_three_times_the_longest_path_up_to_64() -> None:
    assert [mb.step_limit(n) for n in (1, 21, 22, 64, 65)] == [64, 64, 128, 192, 256]


def test_unknown_suite_and_missing_file_say_so(tmp_path: Path) -> None:
    with pytest.raises(SuiteError, match="unknown MovingAI suite"):
        mb.set_path("movingai-nowhere")
    with pytest.raises(SuiteError, match="import-movingai"):
        mb.load_movingai_suite("movingai-den520d", data_dir=tmp_path)


def test_scenario_text_parser_matches_the_file_loader(tmp_path: Path) -> None:
    map_text = "type octile\nheight 3\nwidth 4\nmap\n....\n.@T.\n....\n"
    scen_text = "version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\t5.0\n0\tm.map\t4\t3\t3\t0\t0\t2\t5.0\n"
    (tmp_path / "m.map").write_text(map_text)
    (tmp_path / "m.scen").write_text(scen_text)
    grid = envs.Grid.from_movingai_text(map_text, name="m")
    assert grid == envs.Grid.from_movingai(tmp_path / "m.map") and grid.num_free == 10
    from_text = envs.Scenario.from_movingai_text(grid, "m.map", scen_text, 2)
    from_file = envs.Scenario.from_movingai(tmp_path / "m.map", tmp_path / "m.scen")
    assert from_text.starts.tolist() == from_file.starts.tolist() == [[0, 0], [0, 3]]
    assert from_text.goals.tolist() == [[2, 3], [2, 0]]
    with pytest.raises(ScenarioError, match="names map 'm.map', not 'other.map'"):
        envs.Scenario.from_movingai_text(grid, "other.map", scen_text)
    with pytest.raises(ScenarioError, match="asked for 3 agents"):
        envs.Scenario.from_movingai_text(grid, "m.map", scen_text, 3)


def _fake_mirror(root: Path, map_name: str, agents: int) -> None:
    """A checkout-shaped folder with an open 8x8 map and 25 scenarios of `agents` lines."""
    (root / mb.MAP_DIR).mkdir(parents=True)
    (root / mb.SCEN_DIR).mkdir(parents=True)
    (root / mb.MAP_DIR / f"{map_name}.map").write_text("type octile\nheight 8\nwidth 8\nmap\n" + "........\n" * 8)
    for number in range(1, 26):
        lines = [f"0\t{map_name}.map\t8\t8\t{i}\t{number % 8}\t{7 - i}\t{(number + 3) % 8}\t1.0" for i in range(agents)]
        (root / mb.SCEN_DIR / f"{map_name}-random-{number}.scen").write_text("version 1\n" + "\n".join(lines) + "\n")


def test_import_writes_then_checks_a_suite_from_a_checkout(tmp_path: Path, monkeypatch, capsys) -> None:
    spec = mb.MovingAIMap("empty-8-8", (2, 4))
    monkeypatch.setattr(mb, "MAPS", {spec.suite: spec})
    _fake_mirror(tmp_path / "repo", "empty-8-8", 5)
    out = tmp_path / "out"
    assert mb.import_movingai(tmp_path / "repo", out) == 0
    assert mb.import_movingai(tmp_path / "repo", out, check=True) == 0
    suite = mb.load_movingai_suite(spec.suite, data_dir=out)
    assert len(suite) == 25 and suite[0].num_agents == 4 and suite.agent_counts == (2, 4)
    assert suite[1].starts.tolist() == [[2, i] for i in range(4)] and suite[1].goals[0].tolist() == [5, 7]
    assert len(suite.info["source"]["sha256"]) == 26  # the map and its 25 scenarios
    (out / f"{spec.suite}.json").write_text((out / f"{spec.suite}.json").read_text().replace('random-1"', 'random-0"'))
    assert mb.import_movingai(tmp_path / "repo", out, check=True) == 1
    assert "DIFFERS" in capsys.readouterr().out


@pytest.mark.skipif(not MIRROR.exists(), reason=f"the mirror {mb.MIRROR} is not fetched at {MIRROR}")
def test_shipped_files_equal_a_fresh_import_from_the_mirror(tmp_path: Path) -> None:
    assert mb.import_movingai(MIRROR, check=True) == 0


# --- hostile repositories: the importer reads only small regular text files inside --repo (issue 24, item 3) -------


HOSTILE = {
    "symlink-out": "leads to .*/outside/empty-8-8.*, outside the repository",
    "symlink-inside": None,  # a link to another file of the repository is read: exit 0
    "symlink-dev-zero": "leads to /dev/zero, outside the repository",
    "symlink-loop": "symbolic link|cannot read it",
    "fifo": "a FIFO, not a regular file",
    "huge-sparse": "larger than 16777216 bytes",
    "folder": "a folder, not a regular file",
    "missing": r"cannot read it \(No such file or directory\)",
    "binary": "a binary file",
    "not-utf8": "not UTF-8 text",
    "bad-text": "ragged rows: row 1 has 8 cells, row 0 has 7|start x 9{20}, y [0-9]+ is off the 8x8 map",
}


@pytest.mark.skipif(not POSIX, reason="needs FIFOs, symbolic links and /dev/zero (POSIX)")
@pytest.mark.parametrize("which", ["map", "scen"])
@pytest.mark.parametrize("kind", HOSTILE)
def test_import_refuses_what_lies_outside_or_is_no_small_text_file_in_one_line(
    tmp_path: Path, monkeypatch, capsys, kind: str, which: str
) -> None:
    spec = mb.MovingAIMap("empty-8-8", (2, 4))
    monkeypatch.setattr(mb, "MAPS", {spec.suite: spec})
    repo, outside = tmp_path / "repo", tmp_path / "outside"
    outside.mkdir()
    _fake_mirror(repo, "empty-8-8", 5)
    target = repo / (f"{mb.MAP_DIR}/empty-8-8.map" if which == "map" else f"{mb.SCEN_DIR}/empty-8-8-random-7.scen")
    if kind == "bad-text":  # a map row one cell short, or a scenario coordinate of 20 digits
        text = target.read_text()
        bad = ("........\n", ".......\n") if which == "map" else ("\t0\t", "\t" + "9" * 20 + "\t")
        target.write_text(text.replace(*bad, 1))
    else:
        make_hostile(target, kind, outside)
    with unblocked_fifo(target) as fired:
        code = envs.suites.main(["import-movingai", "--repo", str(repo), "--out", str(tmp_path / "out")])
    assert not fired, "the importer blocked on a FIFO"
    out, err = capsys.readouterr()
    if HOSTILE[kind] is None:
        assert code == 0 and not err and (tmp_path / "out" / f"{spec.suite}.json").is_file()
        return
    assert code == 2 and err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("python -m envs.suites import-movingai: error: ") and re.search(HOSTILE[kind], err), err
    assert not (tmp_path / "out").exists()  # nothing written: every file is read before any is written


@pytest.mark.skipif(not POSIX, reason="needs FIFOs (POSIX)")
@pytest.mark.parametrize("check", [False, True])
def test_import_refuses_an_out_file_that_is_not_a_regular_file(tmp_path: Path, monkeypatch, capsys, check) -> None:
    spec = mb.MovingAIMap("empty-8-8", (2, 4))
    monkeypatch.setattr(mb, "MAPS", {spec.suite: spec})
    _fake_mirror(tmp_path / "repo", "empty-8-8", 5)
    (tmp_path / "out").mkdir()
    os.mkfifo(tmp_path / "out" / f"{spec.suite}.json")  # neither written through (it would block) nor read
    argv = ["import-movingai", "--repo", str(tmp_path / "repo"), "--out", str(tmp_path / "out")]
    with unblocked_fifo(tmp_path / "out" / f"{spec.suite}.json") as fired:
        code = envs.suites.main(argv + ["--check"] * check)
    err = capsys.readouterr().err
    assert not fired and code == 2 and err.count("\n") == 1 and "json: not a regular file; remove it" in err, err


def test_the_command_answers_in_one_line_without_a_traceback(tmp_path: Path) -> None:
    (tmp_path / mb.MAP_DIR).mkdir(parents=True)
    (tmp_path / mb.MAP_DIR / f"{mb.MAPS['movingai-den520d'].map_name}.map").symlink_to("/etc/passwd")
    for repo in (tmp_path, tmp_path / "nowhere"):
        done = subprocess.run(
            [sys.executable, "-m", "envs.suites", "import-movingai", "--repo", str(repo), "--check"],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=Path(__file__).resolve().parent.parent,
        )
        assert done.returncode == 2 and done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr
    assert "neither a checkout" in done.stderr


@pytest.fixture
def git_repo(tmp_path: Path) -> tuple[Path, str]:
    """A small git repository (its .git folder and commit) holding a regular file, a binary one, a symbolic link
    out, a folder and a submodule entry: what a git directory given to --repo may hold."""
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    work = tmp_path / "work"
    (work / "folder").mkdir(parents=True)
    (work / "folder" / "inner.txt").write_text("inside\n")
    (work / "text.txt").write_text("a line\n" * 20)
    (work / "binary.bin").write_bytes(b"\x00\xff" * 10)
    (work / "link").symlink_to("/etc/passwd")

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(work), "-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false", *args],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()

    git("init", "-q")
    git("add", "-A")
    git("update-index", "--add", "--cacheinfo", f"160000,{'1' * 40},submodule")
    git("commit", "-q", "-m", "hostile")
    return work / ".git", git("rev-parse", "HEAD")


@pytest.mark.parametrize(
    "path, message",
    [
        ("text.txt", None),
        ("link", "a symbolic link, not a regular file; refused"),
        ("folder", "a folder, not a regular file; refused"),
        ("submodule", "a submodule, not a regular file; refused"),
        ("missing.txt", "no such file in the repository"),
        ("binary.bin", "not UTF-8 text"),
        ("text.txt@small-limit", r"larger than 100 bytes \(envs.grid.MAX_FILE_BYTES\)"),
    ],
)
def test_git_directory_reads_only_regular_blobs_within_the_limit(git_repo, monkeypatch, path: str, message) -> None:
    repo, commit = git_repo
    path, _, limit = path.partition("@")
    if limit:
        monkeypatch.setattr(suite_module, "MAX_FILE_BYTES", 100)
    files = suite_module.RepositoryFiles(repo, commit, "no-such-marker")
    if message is None:
        assert files.read(path) == "a line\n" * 20
        return
    with pytest.raises(SuiteError, match=message) as caught:
        files.read(path)
    assert "\n" not in str(caught.value) and f"{path} at {commit[:7]} in {repo}" in str(caught.value)


def test_a_git_directory_without_the_commit_is_refused_at_once(git_repo) -> None:
    repo, _ = git_repo
    with pytest.raises(SuiteError, match=f"{repo}: neither a checkout .* nor a git directory holding commit 6fb10c1"):
        suite_module.RepositoryFiles(repo, mb.COMMIT, mb.MAP_DIR)

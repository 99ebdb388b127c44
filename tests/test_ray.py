"""`mapf-hybrid eval --backend ray`: the same records and tables as the local backend, no episode lost or written
twice when a Ray worker is killed mid-run, Ctrl-C then resume, and a one-line error without Ray."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hybrid.eval import report as rep
from hybrid.eval.evaluate import EvalPlan, run_evaluation

ray = pytest.importorskip("ray")

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parent.parent
TIMING = ("decision_time", "wall_time")
PLAN = EvalPlan(suite="cooperative-16x16", maps=3, agents=(4, 8), algos=("pibt", "random"), seed=0)


def records(path: Path) -> dict[tuple, dict]:
    """episodes.jsonl by (map, agents, algo), timing fields left out; asserts no episode appears twice."""
    out: dict[tuple, dict] = {}
    for line in path.read_text().splitlines():
        record = json.loads(line)
        key = (record["map"], record["agents"], record["algo"])
        assert key not in out, f"episode {key} written twice"
        out[key] = {k: v for k, v in record.items() if k not in TIMING}
    return out


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray of 2 CPUs for the in-process tests (a pool joins it instead of starting its own)."""
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local")
    run_evaluation(PLAN, out, workers=1, progress=False)
    return out / "episodes.jsonl"


@pytest.mark.parametrize("workers, mode", [(1, "tasks"), (2, "tasks"), (2, "actors")])
def test_ray_gives_the_local_records_and_tables(local_ray, local_run, tmp_path, workers, mode):
    run = run_evaluation(PLAN, tmp_path, workers=workers, progress=False, backend="ray", ray_mode=mode)
    assert run.ran == 12 and records(run.path) == records(local_run)
    local = run_evaluation(PLAN, local_run.parent, progress=False)  # all found: the same records, read back
    ours, theirs = (rep.build_report(r.records, suite=PLAN.suite, maps=PLAN.maps, seed=0) for r in (run, local))
    assert rep.format_table(ours) == rep.format_table(theirs)
    again = run_evaluation(PLAN, tmp_path, workers=workers, progress=False, backend="ray", ray_mode=mode)
    assert again.ran == 0 and again.skipped == 12  # resumed: nothing to do


def _cli(out: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "hybrid",
        "eval",
        "--suite",
        "cooperative-16x16",
        "--agents",
        "8",
        "--algos",
        "subgoal_mamcts_plus:iterations=600",
        "--maps",
        "6",
        "--workers",
        "2",
        "--no-progress",
        "--out",
        str(out),
        *extra,
    ]


def _wait_for_lines(log: Path, count: int, proc: subprocess.Popen, seconds: float = 90) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and log.read_text().count("\n") >= count:
            return
        time.sleep(0.05)
    raise AssertionError(f"{log} did not reach {count} lines (exit {proc.poll()})")


def _ray_workers_running_episodes() -> list[int]:
    """PIDs of this user's Ray worker processes that are playing an episode now (their title names the task)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            title = (entry / "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        if title.startswith("ray::") and "run_task" in title:
            pids.append(int(entry.name))
    return pids


def _popen(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        argv,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """The CLI's episodes of `_cli` with the local backend."""
    out = tmp_path_factory.mktemp("reference")
    done = subprocess.run(_cli(out), cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return records(out / "episodes.jsonl")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds Ray's worker processes through /proc")
def test_a_killed_ray_worker_loses_no_episode_and_writes_none_twice(reference, tmp_path):
    proc = _popen(_cli(tmp_path, "--backend", "ray"))
    deadline = time.monotonic() + 90
    victims: list[int] = []
    while time.monotonic() < deadline and proc.poll() is None and not victims:
        victims = _ray_workers_running_episodes()
        time.sleep(0.05)
    assert victims, "no Ray worker was seen playing an episode"
    os.kill(victims[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err
    assert records(tmp_path / "episodes.jsonl") == reference


def test_ctrl_c_keeps_the_finished_episodes_and_the_rerun_resumes(reference, tmp_path):
    log = tmp_path / "episodes.jsonl"
    proc = _popen(_cli(tmp_path, "--backend", "ray"))
    _wait_for_lines(log, 1, proc)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "rerun the same command to resume" in err and "Traceback" not in err
    kept = records(log)
    assert 1 <= len(kept) < 6 and all(reference[key] == record for key, record in kept.items())
    done = subprocess.run(_cli(tmp_path, "--backend", "ray"), cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert f"resumed: {len(kept)} of 6 episodes" in done.stderr
    assert records(log) == reference


def test_without_ray_the_backend_is_a_one_line_error(tmp_path):
    code = (
        "import sys; sys.modules['ray'] = None\n"
        "from hybrid.eval.cli import main\n"
        f"sys.exit(main(['eval', '--suite', 'cooperative-16x16', '--algos', 'pibt', '--maps', '1', '--out', "
        f"{str(tmp_path)!r}, '--backend', 'ray']))"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert 'needs Ray, an optional extra: pip install -c constraints.txt -e ".[ray]"' in done.stderr


def test_the_local_backend_never_imports_ray(tmp_path):
    code = (
        "import sys\n"
        "from hybrid.eval.cli import main\n"
        f"code = main(['eval', '--suite', 'cooperative-16x16', '--algos', 'pibt', '--maps', '1', '--agents', '4', "
        f"'--workers', '2', '--no-progress', '--out', {str(tmp_path)!r}])\n"
        "assert 'ray' not in sys.modules, 'ray was imported'\n"
        "sys.exit(code)"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def _arrays(path: Path) -> dict:
    import numpy as np

    with np.load(path) as npz:
        return {k: npz[k] for k in npz.files}


def _same_arrays(a: dict, b: dict) -> bool:
    import numpy as np

    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_imitation_data_on_ray_equals_the_local_data(local_ray, tmp_path):
    pytest.importorskip("torch")
    from train import imitate

    flags = ["--scenarios", "4", "--max-size", "10", "--max-agents", "6", "--epochs", "1", "--quiet"]
    assert imitate.main(["--out", str(tmp_path / "local"), *flags]) == 0
    assert imitate.main(["--out", str(tmp_path / "ray"), *flags, "--backend", "ray", "--workers", "2"]) == 0
    local, remote = (_arrays(tmp_path / name / "dataset.npz") for name in ("local", "ray"))
    assert len(local["action"]) > 0 and _same_arrays(local, remote)


def test_search_loop_rounds_on_ray_equal_the_local_rounds(local_ray, tmp_path):
    pytest.importorskip("torch")
    from train import search_loop

    flags = ["--rounds", "1", "--scenarios", "3", "--iterations", "10", "--min-size", "8", "--max-size", "8",
             "--min-agents", "4", "--max-agents", "4", "--max-steps", "24", "--epochs", "1", "--batch-size", "64",
             "--radius", "3", "--quiet"]  # fmt: skip
    assert search_loop.main(["--out", str(tmp_path / "local"), *flags]) == 0
    assert search_loop.main(["--out", str(tmp_path / "ray"), *flags, "--backend", "ray", "--workers", "2"]) == 0
    local, remote = (_arrays(next((tmp_path / name).glob("round_01/*.npz"))) for name in ("local", "ray"))
    assert len(local["action"]) > 0 and _same_arrays(local, remote)


class _DyingRay:
    """A stand-in for the `ray` module whose local raylet dies after `lives` results (Ray's own exception
    classes; nothing is started): each task runs here, in the test's process, when its result is asked for."""

    exceptions = ray.exceptions

    def __init__(self, lives: int):
        self.lives = lives

    def is_initialized(self) -> bool:
        return True  # "joined": the pool starts nothing and shuts nothing down

    def remote(self, **options):
        return lambda function: type("Remote", (), {"remote": staticmethod(lambda *args: (function, args))})

    def wait(self, pending, num_returns=1):
        if self.lives <= 0:
            raise ray.exceptions.LocalRayletDiedError()
        self.lives -= 1
        return pending[:num_returns], pending[num_returns:]

    def get(self, ref):
        function, args = ref
        return function(*args)

    def put(self, value):
        return value

    def cancel(self, ref, force=False):
        return None

    def kill(self, actor):
        return None


def test_a_dead_local_raylet_is_one_line_and_the_rerun_resumes(tmp_path, monkeypatch, capsys):
    from hybrid.eval import cli, ray_backend

    argv = ["eval", "--suite", "cooperative-16x16", "--agents", "4", "--maps", "1", "--algos", "pibt", "random"]
    argv += ["--out", str(tmp_path), "--no-progress"]
    with monkeypatch.context() as patch:
        patch.setattr(ray_backend, "import_ray", lambda: _DyingRay(lives=1))
        code = cli.main([*argv, "--backend", "ray"])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "LocalRayletDiedError" in err and "rerun the same command to resume" in err
    assert len(records(tmp_path / "episodes.jsonl")) == 1  # the finished episode is kept
    assert cli.main(argv) == 0
    assert "resumed: 1 of 2 episodes" in capsys.readouterr().err
    assert len(records(tmp_path / "episodes.jsonl")) == 2


def test_ray_map_on_a_dead_local_raylet_is_one_run_stopped_line(monkeypatch):
    from hybrid.eval import ray_backend
    from hybrid.eval.tasks import RunStopped

    monkeypatch.setattr(ray_backend, "import_ray", lambda: _DyingRay(lives=1))
    with pytest.raises(RunStopped) as info:
        ray_backend.ray_map(pow, [(2, 3), (2, 4), (2, 5)], workers=1)
    message = str(info.value)
    assert "\n" not in message and "LocalRayletDiedError" in message and "rerun the same command" in message

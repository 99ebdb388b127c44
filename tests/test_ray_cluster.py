"""`mapf-hybrid eval --backend ray --address`: joining a cluster made by `ray start --head` (its own module: `ray
stop` ends every Ray of this user, so it runs after tests/test_ray.py's local Ray is gone)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("ray")
pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parent.parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _join_a_fresh_cluster(ray_cli: str, env: dict[str, str], out: Path) -> subprocess.CompletedProcess[str]:
    """`ray start --head` on a free port, then `eval --backend ray --address` into `out`; the cluster is left
    running for the caller to stop."""
    port = _free_port()
    head = [ray_cli, "start", "--head", "--num-cpus", "2", "--port", str(port), "--include-dashboard", "false",
            "--disable-usage-stats"]  # fmt: skip
    subprocess.run(head, env=env, capture_output=True, text=True, timeout=120, check=True)
    argv = [sys.executable, "-m", "hybrid", "eval", "--suite", "cooperative-16x16", "--agents", "4", "--algos",
            "pibt", "--maps", "3", "--no-progress", "--out", str(out), "--backend", "ray",
            "--address", f"127.0.0.1:{port}"]  # fmt: skip
    return subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=180)


def test_eval_joins_a_cluster_started_with_ray_start(tmp_path):
    ray_cli = str(Path(sys.executable).with_name("ray"))
    env = {**os.environ, "RAY_AUTH_MODE": "token"}
    try:
        done = _join_a_fresh_cluster(ray_cli, env, tmp_path / "ray")
        if done.returncode != 0 and "Failed to connect to GCS" in done.stderr:
            # Ray's own start-up, not ours: on a busy 2-core machine its GCS sometimes never answers; one fresh
            # cluster more (a failure of the join itself fails both times)
            subprocess.run([ray_cli, "stop", "--force"], env=env, capture_output=True, timeout=120)
            done = _join_a_fresh_cluster(ray_cli, env, tmp_path / "ray-again")
        assert done.returncode == 0, done.stderr
        joined = Path(done.args[done.args.index("--out") + 1])
        argv = done.args[: done.args.index("--out")]  # the same eval, on the local backend
        local = subprocess.run([*argv, "--out", str(tmp_path / "local")], cwd=ROOT, capture_output=True, text=True,
                               timeout=180)  # fmt: skip
        assert local.returncode == 0, local.stderr
        strip = lambda line: {k: v for k, v in json.loads(line).items() if k not in ("decision_time", "wall_time")}  # noqa: E731
        ours, theirs = (sorted(map(strip, (d / "episodes.jsonl").read_text().splitlines()), key=str)
                        for d in (joined, tmp_path / "local"))  # fmt: skip
        assert len(ours) == 3 and ours == theirs
    finally:
        subprocess.run([ray_cli, "stop", "--force"], env=env, capture_output=True, timeout=120)

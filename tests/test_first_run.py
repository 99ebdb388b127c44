"""A run that will compile its heaviest kernels says so (numba's first use), and one that will not stays quiet."""

from __future__ import annotations

import os
import subprocess
import sys

from hybrid.eval.first_run import _families, compile_notice

PROBE = "from hybrid.eval.first_run import to_compile; print(to_compile(['pibt', 'subgoal_mamcts_plus:iterations=5', 'lacam_lns', 'classic_mamcts', 'astar']))"


def test_algorithms_map_to_the_kernel_family_they_compile():
    assert _families("subgoal_mamcts_plus:iterations=50") == {"search"} == _families("joint_mcts")
    assert _families("lacam:anytime=true") == {"lacam"} == _families("lacam_lns")
    assert _families("classic_guided_mamcts") == {"search", "lacam"}
    assert _families("pibt") == set() == _families("astar")


def test_an_empty_numba_cache_names_the_algorithms_that_will_compile(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "['subgoal_mamcts_plus:iterations=5', 'lacam_lns', 'classic_mamcts']"


def test_no_notice_for_algorithms_without_a_heavy_kernel():
    assert compile_notice(["pibt", "astar", "random"]) is None

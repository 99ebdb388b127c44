"""A run that will compile its heaviest kernels says so (numba's first use), and one that will not stays quiet."""

from __future__ import annotations

import os
import subprocess
import sys

from hybrid.eval.first_run import LACAM, _kernels, compile_notice
from hybrid.mcts.rollouts import LINEAR, LINEAR_PIBT, PIBT, RANDOM, uses_learned
from hybrid.mcts.sim import Params

PROBE = "from hybrid.eval.first_run import to_compile; print(to_compile(['pibt', 'subgoal_mamcts_plus:iterations=5', 'lacam_lns', 'classic_mamcts', 'astar']))"


def test_algorithms_map_to_the_kernel_variant_they_compile():
    plain, learned = ("hybrid.mcts.kernels", "AGENT_ITERATIONS", 0), ("hybrid.mcts.kernels", "AGENT_ITERATIONS", 1)
    assert _kernels("subgoal_mamcts_plus:iterations=50") == {plain} == _kernels("subgoal_mamcts")
    assert _kernels("joint_mcts") == {("hybrid.mcts.kernels", "JOINT_ITERATIONS", 0)}
    assert _kernels("dagger_mamcts") == {("hybrid.mcts.batches", "AGENTS_COLLECT", 0)}  # a prior: the batched walk
    assert _kernels("linear_rollout_mamcts") == {learned} == _kernels("subgoal_mamcts_plus:rollout_policy=linear")
    assert _kernels("lacam:anytime=true") == {LACAM} == _kernels("lacam_lns")
    assert _kernels("classic_guided_mamcts") == {learned, LACAM}
    assert _kernels("pibt") == set() == _kernels("astar")


def test_a_search_runs_the_kernel_variant_of_its_policies():
    base = Params(1.0, 1.0, 1.0, 0.0, 10, RANDOM, RANDOM, 0.0, False, 1.0, 0.0, False, False, False, False, 0, 0, 64, 4)
    for rollout in range(5):
        for fill in range(5):
            p = base._replace(rollout_policy=rollout, fill_policy=fill)
            assert uses_learned(p) == bool({rollout, fill} & {LINEAR, LINEAR_PIBT})
    assert not uses_learned(base._replace(rollout_policy=PIBT, fill_policy=PIBT))


VARIANTS = """
from numba import njit

def _make(learned):
    @njit(cache=True)
    def kernel(x):
        return x + 1 if learned else x
    return kernel

PAIR = _make(False), _make(True)
"""
CHECK = (
    "import sys; sys.path.insert(0, {path!r}); import tinykernels; from hybrid.eval.first_run import is_cached; "
    "{compile}print(is_cached(('tinykernels', 'PAIR', 0)), is_cached(('tinykernels', 'PAIR', 1)))"
)


def test_a_cached_variant_does_not_count_for_the_other_nor_after_its_source_changed(tmp_path):
    """Both variants share numba's index file: the check reads the entries, not whether the file exists."""
    (tmp_path / "tinykernels.py").write_text(VARIANTS)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def probe(compile_: str = "") -> str:
        code = CHECK.format(path=str(tmp_path), compile=compile_)
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        return done.stdout.strip()

    assert probe() == "False False"
    assert probe("tinykernels.PAIR[0](1); ") == "True False"
    (tmp_path / "tinykernels.py").write_text(VARIANTS + "\n# changed\n")
    assert probe() == "False False"


def test_an_empty_numba_cache_names_the_algorithms_that_will_compile(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "['subgoal_mamcts_plus:iterations=5', 'lacam_lns', 'classic_mamcts']"


def test_no_notice_for_algorithms_without_a_heavy_kernel():
    assert compile_notice(["pibt", "astar", "random"]) is None


FIRSTS = (
    "import envs; from envs.settings import EnvSettings; from hybrid.eval.tasks import Episode, Task, first_compiles; "
    "sc = envs.load_suite('cooperative-16x16')[0].first(2); "
    "algos = ['subgoal_mamcts_plus', 'subgoal_mamcts', 'astar', 'pibt', 'subgoal_mamcts_plus', 'joint_mcts']; "
    "tasks = [Task(Episode('s', m, 2, a, 0), sc, EnvSettings()) for m, a in enumerate(algos)]; "
    "print([(t.episode.algo, t.episode.map) for t in first_compiles(tasks)])"
)


def test_a_first_run_warms_each_set_of_kernels_once_heavy_ones_first(tmp_path):
    """On an empty cache: one warm-up per distinct heavy kernel set (subgoal_mamcts shares subgoal_mamcts_plus's
    kernel and gets none), then the light algorithms; each at its first episode."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", FIRSTS], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[('subgoal_mamcts_plus', 0), ('joint_mcts', 5), ('astar', 2), ('pibt', 3)]"

"""The PettingZoo view: PettingZoo's own API test, and agreement with the joint env."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import envs
from tests.conftest import random_scenario


@pytest.mark.parametrize("collision", ["random_priority", "priority", "soft"])
def test_parallel_api_test_passes(collision):
    sc = random_scenario(np.random.default_rng(0), 6, 6, 0.2, 5)
    parallel_api_test(envs.MAPFParallelEnv(sc, collision=collision), num_cycles=300)


def test_parallel_env_follows_the_joint_env_and_drops_finished_agents():
    sc = random_scenario(np.random.default_rng(1), 6, 6, 0.1, 4)
    par, joint = envs.MAPFParallelEnv(sc), envs.MAPFEnv(sc)
    par.reset(seed=3)
    joint.reset(seed=3)
    rng = np.random.default_rng(0)
    while par.agents:
        acts = rng.integers(0, 5, sc.num_agents)
        acts[~joint.state.active] = 0
        _, rewards, terms, truncs, infos = par.step({a: int(acts[int(a.split("_")[1])]) for a in par.agents})
        _, reward, term, trunc, info = joint.step(acts)
        for a, done in terms.items():
            i = int(a.split("_")[1])
            assert infos[a]["position"].tolist() == info["positions"][i].tolist()
            assert done == (not info["active"][i] or term)
            assert rewards[a] == reward
        assert sorted(par.agents) == sorted(f"agent_{i}" for i in np.flatnonzero(info["active"]) if not (term or trunc))
    with pytest.raises(ValueError, match="not in play"):
        par.reset(seed=0)
        par.step({"agent_99": 0})

"""A search that never does worse than the policy it starts from: after the search, its joint action is
compared with the fill policy's own joint action by paired rollouts, and the policy's is kept unless the
search's is better (`SearchConfig.default_check_runs`).

Both candidates are played out from the root with the same random draws (common random numbers): run k
seeds one generator that both candidates' steps and rollouts then draw from, so their difference is
measured with far less noise than two independent estimates would have. A candidate's value in a run is
its first step's reward plus the discounted rollout return after it (the search's own leaf value).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from envs.random import random_u64
from hybrid.mcts.rollouts import policy_actions, rollout_return
from hybrid.mcts.sim import copy_state, simulate_step


@njit(cache=True)
def policy_joint_action(code, world, root, epsilon, rng, ps, actions):
    """The joint action policy `code` takes at `root` for every active agent (inactive ones wait)."""
    actions[:] = 0
    policy_actions(
        code,
        world,
        root.positions,
        root.active,
        world.everyone,
        0,
        actions.shape[0],
        world.nobody,
        epsilon,
        rng,
        ps,
        actions,
    )


@njit(cache=True)
def paired_values(code, world, p, root, candidates, runs, depth, rng, ws, ps, state, actions, arrived, hit, counters):
    """(k,) mean over `runs` paired runs of each candidate joint action's value from `root` (left unchanged)."""
    k = candidates.shape[0]
    out = np.zeros(k)
    run_rng = np.zeros(1, dtype=np.uint64)
    for _ in range(runs):
        seed = random_u64(rng)
        for c in range(k):
            run_rng[0] = seed
            copy_state(root, state)
            for i in range(actions.shape[0]):
                actions[i] = candidates[c, i]
            value = simulate_step(world, p, state, actions, run_rng, ws, arrived, hit, counters)
            if state.step[0] < p.max_episode_steps:
                tail = rollout_return(code, world, p, state, depth, run_rng, ws, ps, actions, arrived, hit, counters)
                value += p.gamma * tail
            out[c] += value
    return out / runs

"""The decision at the end of a search: the most visited chain of the agents tree, or the most visited joint action.

Both read the finished tree only (`hybrid.mcts.kernels` built it); `agents_decide` gives the agents below the
chain's end, and the followers, the fill policy's actions, as the walks' COMPLETE step does.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hybrid.mcts.rollouts import policy_actions, uses_learned
from hybrid.mcts.tree import NO_NODE, ROOT, UNEXPANDED


def _make_agents_decide(learned):
    @njit(cache=True)
    def agents_decide(tree, world, p, root, rng, ps, actions, decided, counts):
        """Follow the most visited chain from the root through the agent levels of the first joint step (ties:
        higher mean, then lower action); the agents below its end, and the followers, get fill-policy actions.
        Writes `actions` (n,), `decided` (n,) and `counts` (n, 5) (children's visits at each agent's level);
        returns the node the chain reaches after the last level (the next root for tree reuse) or NO_NODE."""
        actions[:] = 0
        decided[:] = False
        counts[:, :] = 0
        m = tree.agents.shape[0]
        node, lvl = ROOT, 0
        while lvl < m:
            agent = tree.agents[lvl]
            best, best_a, best_v, best_q = NO_NODE, 0, -1, -np.inf
            for a in range(5):
                ch = tree.children[node, a]
                if ch == UNEXPANDED:
                    continue
                counts[agent, a] = tree.visits[ch]
                q = tree.value_sum[ch] / tree.visits[ch]
                if tree.visits[ch] > best_v or (tree.visits[ch] == best_v and q > best_q):
                    best, best_a, best_v, best_q = ch, a, tree.visits[ch], q
            if best == NO_NODE:
                break
            actions[agent] = best_a
            decided[agent] = True
            node = best
            lvl += 1
        policy_actions(
            p.fill_policy,
            world,
            root.positions,
            root.active,
            tree.agents,
            lvl,
            m,
            tree.followers,
            p.epsilon,
            rng,
            ps,
            actions,
            learned,
        )
        return node if lvl == m else NO_NODE

    return agents_decide


AGENTS_DECIDE = _make_agents_decide(False), _make_agents_decide(True)  # see hybrid.mcts.kernels' `_variants`


def agents_decide(tree, world, p, root, rng, ps, actions, decided, counts) -> int:
    """`AGENTS_DECIDE`'s variant for the search's policies (`hybrid.mcts.rollouts.uses_learned`)."""
    return AGENTS_DECIDE[uses_learned(p)](tree, world, p, root, rng, ps, actions, decided, counts)


@njit(cache=True)
def joint_decide(tree, root, actions, decided, counts):
    """The root's most visited joint action (ties: higher mean, then the older node); `counts` (n, 5) are the
    root visits of each agent's actions (marginals). Returns the chosen child (the next root) or NO_NODE."""
    actions[:] = 0
    decided[:] = False
    counts[:, :] = 0
    n = actions.shape[0]
    best, best_v, best_q = NO_NODE, -1, -np.inf
    c = tree.first_child[ROOT]
    while c != NO_NODE:
        v = tree.visits[c]
        q = tree.value_sum[c] / v
        for i in range(n):
            if root.active[i]:
                counts[i, tree.joint_action[c, i]] += v
        if v > best_v or (v == best_v and (q > best_q or (q == best_q and c < best))):
            best, best_v, best_q = c, v, q
        c = tree.next_sibling[c]
    if best != NO_NODE:
        for i in range(n):
            if root.active[i]:
                actions[i] = tree.joint_action[best, i]
                decided[i] = True
    return best

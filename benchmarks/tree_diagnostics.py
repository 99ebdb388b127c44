"""Why the paper's presets fall short: what the root of each tree actually decides.

For the first decision on the first maps of a suite, prints per preset and agent count:
- MAMCTS presets: how many of the n agents the most-visited chain from the root decides (the rest
  take the fill policy's action), and the visit share of the most visited action at the first level;
- Joint MCTS: how many distinct joint actions the root tried and the visit share of the most visited.
A share near 1/(number of children) means visits spread evenly: values barely separate actions.

    python benchmarks/tree_diagnostics.py [--suite cooperative-16x16] [--maps 10]
"""

from __future__ import annotations

import argparse

import numpy as np

import envs
import hybrid


def root_children_visits(result: hybrid.SearchResult) -> np.ndarray:
    """Visits of the root's children (either tree kind), from the tree arrays."""
    tree = result.tree
    count = int(tree.num_nodes[0]) if np.ndim(tree.num_nodes) else int(tree.num_nodes)
    parents = tree.parent[:count]
    return tree.visits[:count][parents == 0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", default="cooperative-16x16", help="suite (default cooperative-16x16)")
    parser.add_argument("--maps", type=int, default=10, help="first N maps (default 10)")
    parser.add_argument("--agents", type=int, nargs="+", default=[4, 8, 16], help="agent counts (default 4 8 16)")
    args = parser.parse_args()
    suite = envs.load_suite(args.suite)
    print(f"{args.suite}, first decision of maps 0..{args.maps - 1}, 1000 iterations (means over maps)")
    print("| preset | agents | agents decided by the tree | root children | top child's visit share |")
    print("|---|---|---|---|---|")
    for name in ("mamcts", "subgoal_mamcts", "subgoal_mamcts_plus", "joint_mcts"):
        for k in args.agents:
            decided, children, share = [], [], []
            for m in range(args.maps):
                env = envs.MAPFEnv(suite[m].first(k))
                env.reset(seed=m)
                planner = hybrid.make_planner(name, seed=m)
                planner.act(env)
                result = planner.last_result
                visits = root_children_visits(result)
                decided.append(int(result.decided.sum()))
                children.append(len(visits))
                share.append(visits.max() / visits.sum())
            print(f"| {name} | {k} | {np.mean(decided):.1f} of {k} | {np.mean(children):.1f} | {np.mean(share):.2f} |")


if __name__ == "__main__":
    main()

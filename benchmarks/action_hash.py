"""A hash of every action the presets choose over whole episodes: run it before and after a refactor of the
search (with PYTHONPATH pointing at each checkout); the hashes must match bit for bit.

    python benchmarks/action_hash.py                      # every preset that needs no network, plus
                                                          # nn_prior_mamcts and dagger_mamcts (shipped nets)
    python benchmarks/action_hash.py --presets mamcts --iterations 200

Plays `--cooperative` scenarios of cooperative-16x16 and `--labmaze` of labmaze-15x15 with `--agents` agents
for at most `--steps` steps (env seed = scenario index, planner seed `--seed`), and prints one SHA-256 per
preset (of its actions, step by step) and one of all of them. Uses only the public API (`hybrid.make_planner`,
`planner.act`, `envs.MAPFEnv`), so it runs against any version of the package.
"""

from __future__ import annotations

import argparse
import hashlib

import numpy as np

import envs
import hybrid

NETWORK_EXTRAS = ("nn_prior_mamcts", "dagger_mamcts")  # network presets with a shipped checkpoint


def default_presets() -> list[str]:
    """Every preset that needs no network, then the network presets in NETWORK_EXTRAS."""
    plain = [name for name in hybrid.PRESETS if name not in hybrid.NETWORK_PRESETS]
    return plain + [name for name in NETWORK_EXTRAS if name in hybrid.PRESETS]


def scenarios(args: argparse.Namespace) -> list[envs.Scenario]:
    """The first scenarios of the two suites, cut to `args.agents` agents."""
    out = []
    for suite, count in (("cooperative-16x16", args.cooperative), ("labmaze-15x15", args.labmaze)):
        suite_scenarios = envs.load_suite(suite)
        out += [suite_scenarios[i].first(args.agents) for i in range(count)]
    return out


def preset_hash(name: str, scs: list[envs.Scenario], args: argparse.Namespace) -> str:
    """SHA-256 of the actions `name` chooses in every step of every scenario."""
    planner = hybrid.make_planner(name, iterations=args.iterations, seed=args.seed)
    digest = hashlib.sha256()
    for k, sc in enumerate(scs):
        env = envs.MAPFEnv(sc, max_episode_steps=args.steps)
        env.reset(seed=k)
        planner.reset()
        done = False
        while not done:
            actions = np.asarray(planner.act(env), dtype=np.int64)
            digest.update(actions.tobytes())
            _, _, terminated, truncated, _ = env.step(actions)
            done = bool(terminated or truncated)
    return digest.hexdigest()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=None, help="default: see the module docstring")
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--agents", type=int, default=8)
    parser.add_argument("--steps", type=int, default=64)
    parser.add_argument("--cooperative", type=int, default=3)
    parser.add_argument("--labmaze", type=int, default=2)
    args = parser.parse_args()
    scs = scenarios(args)
    total = hashlib.sha256()
    for name in args.presets or default_presets():
        h = preset_hash(name, scs, args)
        total.update(h.encode())
        print(f"{name:22s} {h}", flush=True)
    print(f"{'all':22s} {total.hexdigest()}")


if __name__ == "__main__":
    main()

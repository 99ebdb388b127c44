"""The decentralized policy's speed at 256 agents beside centralized PIBT, measured in the same run on the same map.

    python benchmarks/local_policy_speed.py [--agents 256] [--size 64] [--steps 30] [--threads 1 2]

On a lifelong scenario (soft collisions, on_target "restart", obs_radius 5) it plays --steps joint steps with
`decentralized_policy` and times, per joint step (median):

- the network alone: ONE batched forward pass over every agent's features (the issue's "network alone");
- the whole `act` (each agent's `view_features` from its own view and memory, then the batched forward);
- `pibt`'s `act` on the same states (the env replayed with the same joint actions), the baseline;

each also per agent-step (/ agents), and the ratios against PIBT. The net is the shipped checkpoint, or an
untrained net of the same architecture (`--untrained`; the same speed). torch runs on each of --threads.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np
import torch

import envs
import hybrid
from policies.local_net import LocalNet, LocalNetConfig, load_local
from policies.local_policy import DecentralizedPolicy, NetLocal, shipped_local, team_logits


def median_ms(times: list[float]) -> float:
    return float(np.median(times)) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--agents", type=int, default=256)
    parser.add_argument("--size", type=int, default=64, help="the random map's side")
    parser.add_argument("--density", type=float, default=0.2)
    parser.add_argument("--steps", type=int, default=30, help="timed joint steps (after 3 warm-up steps)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch threads to time")
    parser.add_argument("--untrained", action="store_true", help="an untrained net of the default architecture")
    args = parser.parse_args()

    rules = envs.EnvSettings(collision="soft", on_target="restart", max_episode_steps=1000, obs_radius=5)
    scenario = envs.pogema_scenario(size=args.size, density=args.density, num_agents=args.agents, seed=7)
    net = LocalNet(LocalNetConfig(radius=5), seed=0).eval() if args.untrained else load_local(shipped_local())
    print(f"map {args.size}x{args.size} density {args.density}, {args.agents} agents, lifelong soft, obs_radius 5")
    print(f"net: {net.config.arch}, {net.num_parameters():,} parameters; torch {torch.__version__}")
    pibt = hybrid.make_agent("pibt", seed=0, settings=rules)
    for threads in args.threads:
        policy = DecentralizedPolicy(seed=0, settings=rules, net=net, threads=threads)
        env = envs.MAPFEnv(scenario, settings=rules, observation_type="MAPF")
        observation, _ = env.reset(seed=0)
        pibt.reset()
        forward, whole, baseline = [], [], []
        for step in range(args.steps + 3):
            t0 = time.perf_counter()
            action = policy.act(observation)
            t1 = time.perf_counter()
            pibt.act(env)
            t2 = time.perf_counter()
            agents = [policy._locals[i][1] for i in range(args.agents)]
            assert all(isinstance(a, NetLocal) for a in agents)
            # this step's features once more (each memory already holds this view and ends holding it again),
            # for timing the forward pass alone
            features = [a.features(v) for a, v in zip(agents, _views(observation))]  # type: ignore[union-attr]
            spatial, scalars = np.stack([f[0] for f in features]), np.stack([f[1] for f in features])
            t3 = time.perf_counter()
            team_logits(net, spatial, scalars, threads)
            t4 = time.perf_counter()
            if step >= 3:
                whole.append(t1 - t0)
                baseline.append(t2 - t1)
                forward.append(t4 - t3)
            observation, *_ = env.step(action)
        n = args.agents
        net_ms, act_ms, pibt_ms = median_ms(forward), median_ms(whole), median_ms(baseline)
        print(f"\ntorch threads {threads}: per joint step (median of {args.steps}), and per agent-step")
        print(f"  network alone (batched)    {net_ms:8.2f} ms   {net_ms / n:7.4f} ms/agent-step")
        print(f"  decentralized_policy act   {act_ms:8.2f} ms   {act_ms / n:7.4f} ms/agent-step")
        print(f"  pibt act (same run)        {pibt_ms:8.2f} ms   {pibt_ms / n:7.4f} ms/agent-step")
        print(f"  ratios: network / pibt {net_ms / pibt_ms:.2f}, act / pibt {act_ms / pibt_ms:.2f}")


def _views(observation: dict) -> list[dict]:
    """Each agent's POMAPF keys of a joint MAPF observation."""
    from envs.pomapf_observation import POMAPF_KEYS

    return [{key: observation[key][i] for key in POMAPF_KEYS} for i in range(len(observation["xy"]))]


if __name__ == "__main__":
    main()

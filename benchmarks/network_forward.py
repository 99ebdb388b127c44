"""Time one `PolicyValueNet` forward pass for 16 agents on CPU (torch.inference_mode), and the features.

python benchmarks/network_forward.py [--agents 16] [--repeats 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import envs
from policies.features import agent_features
from policies.network import PolicyValueNet


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=16, help="number of agents (rows of the batch)")
    parser.add_argument("--repeats", type=int, default=200, help="timed forward passes (median reported)")
    args = parser.parse_args()
    net = PolicyValueNet(seed=0).eval()
    sc = envs.pogema_scenario(size=16, density=0.3, num_agents=args.agents, seed=1)
    env = envs.MAPFEnv(sc, obs_radius=net.config.obs_radius)
    env.reset(seed=0)
    world, state = env.world, env.get_state()
    agent_features(world, state, net.config.obs_radius)  # compile the numba kernels
    feature_times, forward_times = [], []
    with torch.inference_mode():
        for k in range(args.repeats + 10):
            t0 = time.perf_counter()
            obs, extra, legal = agent_features(world, state, net.config.obs_radius)
            t1 = time.perf_counter()
            net(torch.from_numpy(obs), torch.from_numpy(extra), torch.from_numpy(legal))
            t2 = time.perf_counter()
            if k >= 10:  # warm-up passes are not counted
                feature_times.append(t1 - t0)
                forward_times.append(t2 - t1)
    print(f"parameters: {net.num_parameters()} ({net.num_parameters() * 4 / 1024:.0f} KiB float32)")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"features for {args.agents} agents: median {np.median(feature_times) * 1e6:.0f} us")
    print(f"forward pass for {args.agents} agents: median {np.median(forward_times) * 1e6:.0f} us")


if __name__ == "__main__":
    main()

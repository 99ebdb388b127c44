"""Agent-steps of experience per wall second of PPO training: single-agent `train.ppo` against `--shared`.

    python benchmarks/ppo_throughput.py                          # 16,384 single-agent, 131,072 shared timesteps
    python benchmarks/ppo_throughput.py --single 8192 --shared 65536

Each run is `train.ppo` from scratch with its defaults (paper rules, maps 8-20, 2-16 agents), no evaluation and
no checkpoint but the last, timed around `main()` (model building and the final save included). Single agent:
one learning agent among PIBT-driven ones, one env, 1 and 2 torch threads; every timestep is one agent-step.
Shared: every agent learns, 256 agent slots, 1 and 2 torch threads; the agent-steps counted are the slots an
agent held (`AgentSlotsVecEnv.agent_steps`), not the padding. The ratio is against the single-agent run made
in the same invocation with 1 thread (the single-agent default).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path
from unittest import mock


def run(flags: list[str], timesteps: int) -> tuple[float, int, int]:
    """(wall seconds, timesteps, agent-steps) of one train.ppo run with `flags`."""
    from train import agent_slots, ppo

    counted: list[object] = []
    original = agent_slots.AgentSlotsVecEnv.__init__

    def remember(self, *args, **kwargs):  # keep the env to read its agent-steps afterwards
        original(self, *args, **kwargs)
        counted.append(self)

    with tempfile.TemporaryDirectory() as out, mock.patch.object(agent_slots.AgentSlotsVecEnv, "__init__", remember):
        started = time.perf_counter()
        status = ppo.main(
            ["--out", str(Path(out) / "run"), "--timesteps", str(timesteps), "--eval-episodes", "0", "--quiet"]
            + ["--checkpoint-every", str(10**9), *flags]
        )
        seconds = time.perf_counter() - started
        assert status == 0
        log = (Path(out) / "run" / "log.csv").read_text().splitlines()
        done = int(float(log[-1].split(",")[0]))
    steps = int(counted[0].agent_steps) if counted else done  # type: ignore[attr-defined]
    return seconds, done, steps


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--single", type=int, default=16_384, help="single-agent timesteps (default 16384)")
    parser.add_argument("--shared", type=int, default=131_072, help="shared timesteps (default 131072)")
    args = parser.parse_args(argv)
    print(
        f"# PPO throughput, {time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs"
    )
    print("| run | torch threads | timesteps | agent-steps | wall s | agent-steps / s | x single |")
    print("|---|---|---|---|---|---|---|")
    base = None
    for label, flags, timesteps in (
        ("single agent (others PIBT)", ["--threads", "1"], args.single),
        ("single agent (others PIBT)", ["--threads", "2"], args.single),
        ("shared, 256 slots", ["--shared", "--threads", "1", "--eval-maps", "0"], args.shared),
        ("shared, 256 slots", ["--shared", "--threads", "2", "--eval-maps", "0"], args.shared),
    ):
        seconds, done, steps = run(flags, timesteps)
        rate = steps / seconds
        base = base or rate
        threads = flags[flags.index("--threads") + 1]
        print(f"| {label} | {threads} | {done} | {steps} | {seconds:.1f} | {rate:.0f} | {rate / base:.1f} |")


if __name__ == "__main__":
    main()

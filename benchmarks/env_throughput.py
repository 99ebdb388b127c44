"""Throughput of the world: the compiled core, the Gymnasium env with observations, and the pure-Python reference.

Prints, for 16 agents on a 16x16 POGEMA map (density 0.3) with random actions:
  (a) agent-steps per second of the compiled core in a long rollout (envs.core.random_rollout),
  (b) joint steps per second of MAPFEnv.step, observations included (resets counted),
  (c) joint steps per second of a pure-Python loop over envs.reference.reference_step,
  (d) the per-step cost of each observation type: joint steps per second of MAPFEnv.step with
      observation_type="default" and with "MAPF" (POGEMA's MAPF observation, what agents act from),
      both playing the same 4096 random joint actions from reset(seed=0), so the same states, resets
      counted, best of 3 rounds run interleaved (default, MAPF, default, MAPF, ...), on 16 agents /
      16x16, 64 agents / 32x32 and 256 agents / 64x64 maps (pogema_scenario(size=, density=0.3,
      num_agents=, seed=0)); beside them, as the baseline measured in the same run, the compiled
      core's joint steps per second on the same scenario (the rollout of (a), random_priority), and
      "MAPF / default", MAPF's time per step over default's,
  (e) the time to make a Scenario on large random maps (density 0.3, 100 agents, the cells of the largest
      component: what the component labelling behind Scenario's checks costs), --big-sides 1000 2000 by
      default, with one BFS distance table of the same map (envs.distance_tables, one source) as the
      baseline measured in the same run, and the growth from one side to the next,
and numba's first-call time with a cold and a warm on-disk cache (each in a fresh interpreter).

    python benchmarks/env_throughput.py [--agents 16] [--size 16] [--seconds 2]
        [--obs-scenarios AGENTS:SIZE ...] [--obs-seconds 1] [--obs-rounds 3]

`--obs-scenarios` defaults to 16:16 64:32 256:64 (none given: skip (d)). The default run takes about
45 seconds on a 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

import envs
from envs.core import random_rollout
from envs.grid_tables import distance_tables
from envs.mapf_observation import OBSERVATION_TYPES
from envs.random import new_rng, py_random_below
from envs.reference import reference_step
from envs.rules import COLLISION_RULES, NOTHING, RANDOM_PRIORITY

_FIRST_CALL = """
import time
t0 = time.perf_counter()
import numpy as np, envs
from envs.core import random_rollout
from envs.grid_tables import distance_tables
from envs.random import new_rng
t1 = time.perf_counter()
sc = envs.pogema_scenario(size=16, density=0.3, num_agents=16, seed=0)
env = envs.MAPFEnv(sc)
env.reset(seed=0)
env.step(np.zeros(16, dtype=np.int64))
w = env.world
random_rollout(w.free, w.goals, sc.starts.copy(), np.ones(16, bool), 10, 0, 0, new_rng(0), w.workspace())
t2 = time.perf_counter()
print(f"{t1 - t0:.3f} {t2 - t1:.3f}")
"""


def _timed(fn, seconds: float) -> tuple[float, float]:
    """Run `fn` (returning a count) until `seconds` pass; returns (count, elapsed)."""
    total, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        total += fn()
    return total, elapsed


def core_rate(sc: envs.Scenario, collision: int, seconds: float) -> float:
    env = envs.MAPFEnv(sc)
    w, n = env.world, sc.num_agents
    ws, rng = w.workspace(), new_rng(0)
    steps = 100_000

    def rollout() -> int:
        return random_rollout(
            w.free, w.goals, sc.starts.copy(), np.ones(n, dtype=bool), steps, collision, NOTHING, rng, ws
        )

    rollout()  # compile
    count, elapsed = _timed(rollout, seconds)
    return count / elapsed


def env_rate(sc: envs.Scenario, seconds: float) -> float:
    env = envs.MAPFEnv(sc)
    actions = np.random.default_rng(0).integers(0, 5, (4096, sc.num_agents))
    env.reset(seed=0)

    def run() -> int:
        for a in actions:
            *_, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        return len(actions)

    run()
    count, elapsed = _timed(run, seconds)
    return count / elapsed


def observation_rates(sc: envs.Scenario, seconds: float, rounds: int) -> dict[str, float]:
    """Best-of-`rounds` joint steps per second of MAPFEnv.step for each observation type, interleaved.

    Every timed unit resets the env with seed 0 and plays the same 4096 random joint actions (a reset
    whenever an episode ends, counted in the time), so both types play the same states."""
    actions = np.random.default_rng(0).integers(0, 5, (4096, sc.num_agents))
    made = {kind: envs.MAPFEnv(sc, observation_type=kind) for kind in OBSERVATION_TYPES}

    def runner(env: envs.MAPFEnv):
        def run() -> int:
            env.reset(seed=0)
            for a in actions:
                *_, term, trunc, _ = env.step(a)
                if term or trunc:
                    env.reset()
            return len(actions)

        return run

    runs = {kind: runner(env) for kind, env in made.items()}
    for run in runs.values():
        run()  # compile or load the numba cache
    best = dict.fromkeys(runs, 0.0)
    for _ in range(rounds):
        for kind, run in runs.items():
            count, elapsed = _timed(run, seconds)
            best[kind] = max(best[kind], count / elapsed)
    return best


def parse_obs_scenario(text: str) -> tuple[int, int]:
    """`AGENTS:SIZE` -> (agents, size)."""
    agents, sep, size = text.partition(":")
    if not sep or not agents.isdigit() or not size.isdigit():
        raise argparse.ArgumentTypeError(f"expected AGENTS:SIZE (e.g. 64:32), got {text!r}")
    return int(agents), int(size)


def reference_rate(sc: envs.Scenario, seconds: float) -> float:
    env = envs.MAPFEnv(sc)
    w = env.world
    rng = [0]

    def run() -> int:
        pos, act = sc.starts.copy(), np.ones(sc.num_agents, dtype=bool)
        for _ in range(64):
            acts = [py_random_below(rng, 5) for _ in range(sc.num_agents)]
            pos, act, _ = reference_step(w.free, w.goals, pos, act, acts, w.collision, NOTHING, rng)
        return 64

    count, elapsed = _timed(run, seconds)
    return count / elapsed


def first_call_seconds(cold: bool) -> tuple[float, float]:
    """(import time, first reset+step+rollout time) in a fresh interpreter."""
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as cache:
        if cold:
            env["NUMBA_CACHE_DIR"] = cache
        out = subprocess.run([sys.executable, "-c", _FIRST_CALL], capture_output=True, text=True, env=env, check=True)
    imp, first = (float(x) for x in out.stdout.split())
    return imp, first


def scenario_seconds(side: int, agents: int = 100) -> tuple[float, float]:
    """(seconds to make a Scenario, seconds for one BFS table) on a random side x side map, density 0.3."""
    rng = np.random.default_rng(0)
    free = rng.random((side, side)) >= 0.3
    labels = envs.grid.connected_components(free)  # compiles it (and picks cells) outside the clock
    cells = np.argwhere(labels == np.bincount(labels[labels >= 0]).argmax())
    starts, goals = (cells[rng.choice(len(cells), agents, replace=False)] for _ in range(2))
    began = time.perf_counter()
    envs.Scenario(envs.Grid(free), starts, goals)
    made = time.perf_counter() - began
    distance_tables(free, goals[:1])
    began = time.perf_counter()
    distance_tables(free, goals[:1])
    return made, time.perf_counter() - began


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, default=16, help="number of agents (default 16)")
    parser.add_argument("--size", type=int, default=16, help="map side (default 16)")
    parser.add_argument("--density", type=float, default=0.3, help="obstacle density (default 0.3)")
    parser.add_argument("--seconds", type=float, default=2.0, help="time per measurement (default 2)")
    parser.add_argument(
        "--obs-scenarios",
        type=parse_obs_scenario,
        nargs="*",
        default=[(16, 16), (64, 32), (256, 64)],
        metavar="AGENTS:SIZE",
        help="scenarios of the observation-type table (d) (default 16:16 64:32 256:64; none: skip it)",
    )
    parser.add_argument("--obs-seconds", type=float, default=1.0, help="time per measurement in (d) (default 1)")
    parser.add_argument("--obs-rounds", type=int, default=3, help="interleaved rounds in (d), best kept (default 3)")
    parser.add_argument(
        "--big-sides", type=int, nargs="*", default=[1000, 2000], help="map sides of table (e) (none: skip it)"
    )
    args = parser.parse_args()
    sc = envs.pogema_scenario(size=args.size, density=args.density, num_agents=args.agents, seed=0)
    print(f"scenario: {sc}")
    for name, code in COLLISION_RULES.items():
        rate = core_rate(sc, code, args.seconds)
        print(
            f"(a) compiled core, {name:>15}: {rate / 1e6:8.2f} M agent-steps/s  "
            f"({rate / args.agents / 1e6:.2f} M joint steps/s)"
        )
    env_steps = env_rate(sc, args.seconds)
    ref_steps = reference_rate(sc, args.seconds)
    print(f"(b) MAPFEnv.step with observations: {env_steps:10,.0f} joint steps/s")
    print(
        f"(c) pure-Python reference loop:     {ref_steps:10,.0f} joint steps/s  "
        f"(env is {env_steps / ref_steps:.1f}x faster, with observations)"
    )
    if args.obs_scenarios:
        print(
            f"(d) MAPFEnv.step by observation type, joint steps/s (best of {args.obs_rounds}, interleaved, "
            f"same actions, resets counted); the compiled core on the same scenario as the baseline:"
        )
        print(
            "| agents | map | core (random_priority) | default | MAPF | us/step default | us/step MAPF | MAPF / default |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for agents, size in args.obs_scenarios:
            osc = envs.pogema_scenario(size=size, density=args.density, num_agents=agents, seed=0)
            core = core_rate(osc, RANDOM_PRIORITY, args.obs_seconds) / agents
            rates = observation_rates(osc, args.obs_seconds, args.obs_rounds)
            default, mapf = rates["default"], rates["MAPF"]
            print(
                f"| {agents} | {size}x{size} | {core:,.0f} | {default:,.0f} | {mapf:,.0f} | {1e6 / default:.1f} | "
                f"{1e6 / mapf:.1f} | {default / mapf:.2f} |"
            )
    if args.big_sides:
        print("(e) making a Scenario on a large map (100 agents); one BFS table of the same map as the baseline:")
        print("| map | Scenario s | ns / cell | BFS table s | Scenario / BFS | growth (Scenario s) |")
        print("|---|---|---|---|---|---|")
        last: tuple[float, int] | None = None
        for side in args.big_sides:
            made, bfs = scenario_seconds(side)
            growth = "" if last is None else f"{made / last[0]:.1f}x for {(side / last[1]) ** 2:.0f}x the cells"
            print(
                f"| {side}x{side} | {made:.3f} | {made / side**2 * 1e9:.1f} | {bfs:.3f} | {made / bfs:.1f} | {growth} |"
            )
            last = (made, side)
    for cold in (True, False):
        imp, first = first_call_seconds(cold)
        print(
            f"first call, {'cold' if cold else 'warm'} numba cache: import {imp:.2f} s, "
            f"first reset+step+rollout {first:.2f} s"
        )


if __name__ == "__main__":
    main()

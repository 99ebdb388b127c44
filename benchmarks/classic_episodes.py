"""Classic-MAPF episodes (soft collisions, agents stay on their goals, 128 steps) on POGEMA random maps:
CSR, ISR, sum of costs, makespan, goal departures and (anchored planners) repairs kept and tried per episode,
for the tuning of `classic_mamcts`.

    python benchmarks/classic_episodes.py pibt classic_mamcts --agents 16 --seeds 0 1 2 3       # tuning seeds
    python benchmarks/classic_episodes.py pibt classic_mamcts --agents 16 32 --seeds 4 5 6 7    # held out

Maps: `envs.pogema_scenario(size=20, density=0.15, num_agents=k, seed=s)`, env seed s, agent seed s.
A goal departure is an agent standing on its goal at one step and off it at the next.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import envs
import hybrid


def play(spec: str, agents: int, seed: int, size: int, settings: envs.EnvSettings) -> dict[str, float]:
    sc = envs.pogema_scenario(size=size, density=0.15, num_agents=agents, seed=seed)
    env = envs.MAPFEnv(sc, observation_type="MAPF", **settings.env_kwargs())
    obs, info = env.reset(seed=seed)
    agent = hybrid.make_agent(spec, seed=seed, settings=settings)
    goals = np.asarray(sc.goals)
    on_goal = np.all(info["positions"] == goals, axis=1)
    departures, done, start = 0, False, time.perf_counter()
    while not done:
        obs, _, terminated, truncated, info = env.step(agent.act(obs))
        now = np.all(info["positions"] == goals, axis=1)
        departures += int((on_goal & ~now).sum())
        on_goal, done = now, terminated or truncated
    m = info["metrics"]
    anchor = getattr(agent, "last_anchor_info", {})  # an anchored planner's repairs (hybrid.mcts.anchored)
    return {"CSR": m["CSR"], "ISR": m["ISR"], "SoC": m["SoC"], "makespan": m["makespan"],
            "departures": departures, "seconds": time.perf_counter() - start,
            "tried": anchor.get("tried", 0), "kept": anchor.get("kept", 0)}  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("algos", nargs="+", help="algorithm specs (mapf-hybrid algos)")
    parser.add_argument("--agents", type=int, nargs="+", default=[16])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--size", type=int, default=20)
    args = parser.parse_args(argv)
    settings = envs.EnvSettings(collision="soft", on_target="nothing", max_episode_steps=128)
    print(f"# classic MAPF, {args.size}x{args.size} density 0.15, seeds {args.seeds}; {time.strftime('%Y-%m-%d')}")
    print("| algorithm | agents | CSR | ISR | SoC | makespan | goal departures | repairs kept / tried | s/episode |")
    print("|---|---|---|---|---|---|---|---|---|")
    for agents in args.agents:
        for spec in args.algos:
            rows = [play(spec, agents, s, args.size, settings) for s in args.seeds]
            mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
            print(
                f"| {spec} | {agents} | {mean['CSR']:.2f} | {mean['ISR']:.3f} | {mean['SoC']:.1f} | "
                f"{mean['makespan']:.1f} | {mean['departures']:.1f} | {mean['kept']:.1f} / {mean['tried']:.1f} | "
                f"{mean['seconds']:.2f} |"
            )


if __name__ == "__main__":
    main()

"""Record real POGEMA 1.4.0 lifelong episodes (`on_target="restart"`) as test data.

What: 36 episodes: 16 small generated maps (soft and priority collisions, obs radius 1-5: goals drawn over
components), 8 of a small map with POGEMA's restricted cells (`$`, `@`, `!`: goals drawn from the list of
possible goals as its placement shuffled it), 8 with explicit `targets_xy` goal sequences, and 4 on the
benchmark's first random map (64 and 32 agents), maze (64) and warehouse (192 agents, restricted cells), 256
or 128 steps. Actions: toward the current goal with probability 0.8, else random (seeded). Each case stores the
`GridConfig` fields, the actions (one digit per agent per step), and per step a CRC32 of the positions and goals
(unbordered, int64), the arrivals, and where `observation_type="MAPF"` a CRC32 of the observations' `xy`,
`target_xy`, `global_xy` and `global_target_xy`; and POGEMA's final `avg_throughput`. Written to
`pogema_lifelong_episodes.json` next to this file; `tests/test_lifelong.py` replays them.

Run from the repository root with a venv that holds POGEMA (it pins numpy <= 1.26.4, so it has its own) and
the benchmark's git directory or checkout (for the three maps), e.g. the one `mapf-hybrid`'s importer reads::

    /tmp/pogema-venv/bin/python tests/data/record_pogema_lifelong.py --repo PATH/TO/pogema-benchmark

Nothing from the project is imported here; a second run writes a byte-identical file.
"""

import argparse
import json
import subprocess
import sys
import warnings
import zlib
from pathlib import Path

import numpy as np
from pogema import GridConfig, pogema_v0

warnings.filterwarnings("ignore")  # POGEMA warns when a goal sequence starts over
parser = argparse.ArgumentParser()
parser.add_argument("--repo", required=True, help="Cognitive-AI-Systems/pogema-benchmark (git dir or checkout)")
ARGS = parser.parse_args()


def first_map(folder: str) -> str:
    """The first map (by name) of raw_data_LMAPF/<folder>/maps.yaml, read without a YAML parser."""
    text = subprocess.run(
        ["git", "-C", ARGS.repo, "show", f"HEAD:raw_data_LMAPF/{folder}/maps.yaml"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    maps, name = {}, None
    for line in text.splitlines():
        if line and not line.startswith(" "):
            name = line.split(":")[0].strip('"')
            maps[name] = []
        elif name is not None and line.strip():
            maps[name].append(line.strip())
    return "\n".join(maps[sorted(maps)[0]])


MAPS = {folder: (None, first_map(folder)) for folder in ("01-random", "02-mazes", "03-warehouse")}
WARE = "!!!!!!!!!!!!\n@..$$..$$..@\n@.#$$##$$#.@\n@..........@\n@.#$$##$$#.@\n@..$$..$$..@\n!!!!!!!!!!!!"
SMALL = "....#...\n.#......\n...##...\n........\n#.......\n....#..."


def crc(*arrays):
    return zlib.crc32(b"".join(np.asarray(a, dtype=np.int64).tobytes() for a in arrays))


def configs():
    for k in range(32):
        kind = k % 4
        rng = np.random.default_rng(1000 + k)
        base = dict(on_target="restart", observation_type="MAPF" if k % 3 == 0 else "default")
        if kind in (0, 1):
            yield dict(
                base,
                size=int(rng.integers(6, 14)),
                density=0.3,
                num_agents=int(rng.integers(2, 12)),
                seed=int(rng.integers(0, 10**6)),
                collision_system="soft" if kind == 0 else "priority",
                max_episode_steps=int(rng.integers(20, 60)),
                obs_radius=int(rng.integers(1, 6)),
            )
        elif kind == 2:
            yield dict(
                base,
                map=WARE,
                num_agents=int(rng.integers(2, 10)),
                seed=int(rng.integers(0, 10**6)),
                collision_system="soft",
                max_episode_steps=40,
                obs_radius=int(rng.integers(1, 6)),
            )
        else:
            n = int(rng.integers(2, 6))
            free = [(r, c) for r, line in enumerate(SMALL.split()) for c, ch in enumerate(line) if ch == "."]
            idx = rng.permutation(len(free))
            agents = [list(free[i]) for i in idx[:n]]
            seqs = [[list(free[j]) for j in rng.integers(0, len(free), size=int(rng.integers(2, 5)))] for _ in range(n)]
            yield dict(
                base,
                map=SMALL,
                agents_xy=agents,
                targets_xy=seqs,
                num_agents=n,
                collision_system="soft",
                max_episode_steps=30,
                obs_radius=3,
            )
    for name, agents, steps, seed in (
        ("01-random", 64, 256, 0),
        ("01-random", 32, 256, 7),
        ("02-mazes", 64, 128, 3),
        ("03-warehouse", 192, 256, 1),
    ):
        yield dict(
            map=MAPS[name][1],
            num_agents=agents,
            seed=seed,
            collision_system="soft",
            on_target="restart",
            max_episode_steps=steps,
            obs_radius=5,
            observation_type="MAPF",
        )


def greedy(rng, pos, goal):
    acts = []
    for (r, c), (gr, gc) in zip(pos, goal):
        if rng.random() < 0.2:
            acts.append(int(rng.integers(0, 5)))
        elif gr != r and (gc == c or rng.random() < 0.5):
            acts.append(1 if gr < r else 2)
        elif gc != c:
            acts.append(3 if gc < c else 4)
        else:
            acts.append(0)
    return acts


def cells(u, which) -> list:
    """The agents' positions or goals in the unbordered map's coordinates."""
    r = u.grid_config.obs_radius
    return [[x - r, y - r] for x, y in getattr(u.grid, which)]


def observation_crc(cfg: dict, obs) -> int:
    if cfg.get("observation_type") != "MAPF":
        return 0
    return crc(*[[o[key] for o in obs] for key in ("xy", "target_xy", "global_xy", "global_target_xy")])


def record(k: int, cfg: dict) -> dict:
    """One episode of POGEMA under `cfg`, actions from generator k."""
    env = pogema_v0(GridConfig(**cfg))
    obs, info = env.reset()
    u = env.unwrapped
    state = lambda: crc(cells(u, "positions_xy"), cells(u, "finishes_xy"))  # noqa: E731
    rec = dict(config=cfg, start=state(), obs0=observation_crc(cfg, obs), actions=[], state=[], arrivals=[], obs=[])
    arng = np.random.default_rng(k)
    while True:
        acts = greedy(arng, cells(u, "positions_xy"), cells(u, "finishes_xy"))
        obs, rew, term, trunc, infos = env.step(acts)
        rec["actions"].append("".join(map(str, acts)))
        rec["state"].append(state())
        rec["arrivals"].append(int(sum(rew)))
        rec["obs"].append(observation_crc(cfg, obs))
        if all(term) or all(trunc):
            rec["avg_throughput"] = infos[0]["metrics"]["avg_throughput"]
            return rec


cases = []
for k, cfg in enumerate(configs()):
    cases.append(record(k, cfg))
    print(k, cfg.get("num_agents"), cases[-1]["avg_throughput"], file=sys.stderr)
out = Path(__file__).with_name("pogema_lifelong_episodes.json")
out.write_text(json.dumps({"pogema": "1.4.0", "cases": cases}, default=int, separators=(",", ":")))

"""The evaluation suites: the paper's two, shipped as JSON files in `envs/data/` with the command that
rebuilds them, and the POGEMA benchmark's five classic-MAPF sets (`envs.suites.pogema_benchmark`).

- `cooperative-16x16`: the 100 POGEMA random maps (16x16, density 0.3, 16 agents, seeds 0..1999)
  whose agents are most forced together (`envs.generators.cooperative`), small empty components filled;
- `labmaze-15x15`: 100 labmaze mazes (seeds 0..99, the paper's parameters) with POGEMA's placement of
  16 agents (placement seed = maze seed);
- `pogema-random`, `pogema-mazes`, `pogema-warehouse`, `pogema-movingai`, `pogema-puzzles`: the
  benchmark's maps, agent counts, seeds and rules (soft collisions, agents stay on their goals);
- `movingai-<map>` (e.g. `movingai-random-32-32-10`, `movingai-den520d`): MovingAI's MAPF benchmark maps
  with their 25 random scenarios each, under the same classic-MAPF rules (`envs.suites.movingai_benchmark`);
- `pogema-lifelong-random`, `-mazes`, `-warehouse`, `-movingai`, `-puzzles`: the benchmark's lifelong sets
  (`on_target="restart"`), each instance with its stored goal sequences (`envs.suites.pogema_lifelong`).

Rebuild the paper's (bit for bit) with `python -m envs.suites regenerate [--suite NAME] [--out DIR] [--check]`;
re-import the benchmark's with `python -m envs.suites import-pogema-benchmark --repo DIR [--check]` and
MovingAI's with `python -m envs.suites import-movingai --repo DIR [--check]`.
See docs/suites.md.
"""

from __future__ import annotations

import argparse
import functools
import importlib.metadata
import json
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from envs.errors import EnvsError
from envs.generators import cooperative as coop
from envs.generators import labmaze_maps
from envs.grid import Grid, one_line
from envs.scenario import Scenario
from envs.settings import PAPER_SETTINGS
from envs.suites import movingai_benchmark, pogema_benchmark, pogema_lifelong, pogema_lifelong_import
from envs.suites.suite import FIRST_AGENTS as FIRST_AGENTS  # re-exported: the suite machinery's public names
from envs.suites.suite import POGEMA_PLACEMENT as POGEMA_PLACEMENT
from envs.suites.suite import Suite, SuiteError, file_stamp, malformed_file, read_json_object, write_or_check
from envs.suites.suite import suite_agent_counts as suite_agent_counts
from envs.suites.suite import suite_instance as suite_instance
from envs.suites.suite import suite_settings as suite_settings

COOPERATIVE = "cooperative-16x16"
LABMAZE = "labmaze-15x15"
PAPER_SUITE_NAMES: tuple[str, ...] = (COOPERATIVE, LABMAZE)  # built from seeds here: `regenerate` rebuilds them
BENCHMARK_SUITE_NAMES: tuple[str, ...] = pogema_benchmark.SUITE_NAMES  # copied from the POGEMA benchmark
MOVINGAI_SUITE_NAMES: tuple[str, ...] = movingai_benchmark.SUITE_NAMES  # MovingAI's maps and random scenarios
LIFELONG_SUITE_NAMES: tuple[str, ...] = pogema_lifelong.SUITE_NAMES  # the benchmark's lifelong sets
SUITE_NAMES: tuple[str, ...] = PAPER_SUITE_NAMES + BENCHMARK_SUITE_NAMES + MOVINGAI_SUITE_NAMES + LIFELONG_SUITE_NAMES
DATA_DIR = Path(__file__).resolve().parent.parent / "data"
GENERATED_ON = "2026-12-12"
FORMAT_VERSION = 1
SUITE_SIZE = 100
SUITE_AGENTS = 16
LABMAZE_SEEDS = range(0, 100)  # maze seeds, also the placement seeds
STATS_AGENTS = (4, 8, 16)  # the paper's agent counts: suite statistics are over the first k agents
PAPER_AGENT_COUNTS = STATS_AGENTS  # the paper's suites are evaluated at these counts (each map's first k agents)
# The generator seeds each suite's maps were chosen from: training must never draw a scenario from them.
SUITE_SEEDS: Mapping[str, range] = MappingProxyType({COOPERATIVE: coop.COOPERATIVE_SEEDS, LABMAZE: LABMAZE_SEEDS})
FIRST_TRAINING_SEED = max(r.stop for r in SUITE_SEEDS.values())  # the smallest seed clear of every suite
TRAINING_SEED_START = 1_000_000  # the training scripts' default first scenario seed, well clear of the suites


class SeedOverlapError(EnvsError, ValueError):
    """A training scenario seed is one an evaluation suite was made from."""


def check_training_seeds(seeds: Iterable[int]) -> None:
    """Raise `SeedOverlapError` if any scenario seed lies in a range an evaluation suite was made from."""
    for name, used in SUITE_SEEDS.items():
        clash = _first_seed_in(seeds, used)
        if clash is not None:
            raise SeedOverlapError(
                f"scenario seed {clash} overlaps the {name} suite's seeds "
                f"{used.start}..{used.stop - 1}; training seeds must be >= {FIRST_TRAINING_SEED}"
            )


def _first_seed_in(seeds: Iterable[int], used: range) -> int | None:
    """The first of `seeds` inside `used` (a long contiguous range is checked as an interval), or None."""
    if isinstance(seeds, range) and seeds.step == 1:
        first = max(seeds.start, used.start)
        return first if first < min(seeds.stop, used.stop) else None
    wanted = np.fromiter((int(s) for s in seeds), dtype=np.int64)
    clash = wanted[(wanted >= used.start) & (wanted < used.stop)]
    return int(clash[0]) if clash.size else None


def suite_path(name: str, data_dir: str | Path | None = None) -> Path:
    """Where the file of suite `name` lives (in `data_dir`, default the package's `envs/data/`, or
    `envs/data/pogema-benchmark/` or `envs/data/movingai/` for a benchmark suite)."""
    _check_name(name)
    if name in BENCHMARK_SUITE_NAMES:
        return pogema_benchmark.set_path(name, data_dir)
    if name in MOVINGAI_SUITE_NAMES:
        return movingai_benchmark.set_path(name, data_dir)
    if name in LIFELONG_SUITE_NAMES:
        return pogema_lifelong.set_path(name, data_dir)
    return Path(data_dir if data_dir is not None else DATA_DIR) / f"{name}.json"


def _check_name(name: str) -> None:
    if name not in SUITE_NAMES:
        raise SuiteError(f"unknown suite {name!r}; known suites: {', '.join(SUITE_NAMES)}")


def entry_name(suite: str, index: int, seed: int) -> str:
    """A suite scenario's name, e.g. `cooperative-16x16/017 (seed 1234)`."""
    return f"{suite}/{index:03d} (seed {seed})"


def load_suite(name: str, data_dir: str | Path | None = None) -> Suite:
    """Suite `name` (one of `SUITE_NAMES`), read from its JSON file.

    A paper suite: 100 scenarios of 16 agents, played at their first 4, 8 or 16 agents. A benchmark
    suite: one scenario per benchmark (map, seed), at the set's largest agent count; its instances for
    the other counts are `suite.instance(m, k)` (see `envs.suites.pogema_benchmark`).
    """
    _check_name(name)
    if name in BENCHMARK_SUITE_NAMES:
        return pogema_benchmark.load_benchmark_suite(name, data_dir)
    if name in MOVINGAI_SUITE_NAMES:
        return movingai_benchmark.load_movingai_suite(name, data_dir)
    if name in LIFELONG_SUITE_NAMES:
        return pogema_lifelong.load_lifelong_suite(name, data_dir)
    path = suite_path(name, data_dir).resolve()
    return _load_cached(str(path), name, file_stamp(path))


@functools.lru_cache(maxsize=8)
def _load_cached(path: str, name: str, stamp: int) -> Suite:
    """Parse and validate a suite file; cached per (path, modification time)."""
    with malformed_file(path, f"python -m envs.suites regenerate --suite {name}"):
        data = read_json_object(Path(path), "suite file", f"python -m envs.suites regenerate --suite {name}")
        if data.get("suite") != name or data.get("format") != FORMAT_VERSION:
            raise SuiteError(
                f"{path}: expected suite {name!r} format {FORMAT_VERSION}, "
                f"got suite {data.get('suite')!r} format {data.get('format')!r}"
            )
        scenarios, seeds = [], []
        for entry in data["scenarios"]:
            grid = Grid.from_string("\n".join(entry["map"]), name=entry["name"])
            scenarios.append(Scenario(grid, entry["starts"], entry["goals"], name=entry["name"]))
            seeds.append(int(entry["seed"]))
        info = MappingProxyType({k: v for k, v in data.items() if k != "scenarios"})
        return Suite(
            name, tuple(scenarios), tuple(seeds), info, settings=PAPER_SETTINGS, agent_counts=PAPER_AGENT_COUNTS
        )


# --- building -----------------------------------------------------------------------------------


def _entry(suite: str, index: int, seed: int, scenario: Scenario, **extra: Any) -> dict[str, Any]:
    return {
        "index": index,
        "name": entry_name(suite, index, seed),
        "seed": seed,
        **extra,
        "map": scenario.grid.to_string().split("\n"),
        "starts": scenario.starts.tolist(),
        "goals": scenario.goals.tolist(),
    }


def suite_stats(scenarios: Sequence[Scenario]) -> dict[str, Any]:
    """Mean BFS shortest-path length (agents ignored) of the first k agents, k = 4, 8, 16, over the suite."""
    lengths = np.array([coop.shortest_path_lengths(sc) for sc in scenarios])
    return {"mean_shortest_path": {str(k): round(float(lengths[:, :k].mean()), 4) for k in STATS_AGENTS}}


def cooperative_entry(index: int, seed: int) -> tuple[dict[str, Any], Scenario]:
    """The file entry and scenario of the cooperative suite's `index`-th map, made from `seed`."""
    candidate = coop.cooperative_candidate(seed)
    scenario = coop.fill_empty_small_components(candidate, coop.COOPERATIVE_MIN_COMPONENT)
    entry = _entry(COOPERATIVE, index, seed, scenario, score=coop.bottleneck_pairs(candidate))
    return entry, scenario


def labmaze_entry(index: int, seed: int) -> tuple[dict[str, Any], Scenario]:
    """The file entry and scenario of the labmaze suite's `index`-th maze, made from `seed`."""
    scenario = labmaze_maps.labmaze_scenario(seed, num_agents=SUITE_AGENTS)
    return _entry(LABMAZE, index, seed, scenario), scenario


def build_cooperative(progress: bool = False) -> dict[str, Any]:
    """The cooperative suite's file content: rank seeds 0..1999, keep the 100 hardest, fill small empty components."""
    ranking = coop.rank_cooperative(coop.COOPERATIVE_SEEDS, progress=progress)
    kept = ranking[:SUITE_SIZE]
    entries, scenarios = zip(*(cooperative_entry(i, seed) for i, (seed, _) in enumerate(kept)))
    seeds = coop.COOPERATIVE_SEEDS
    meta = {
        "description": (
            "POGEMA 1.4.0 random maps (GridConfig(size=16, density=0.3, num_agents=16, seed=s)), "
            f"seeds {seeds.start}..{seeds.stop - 1}, ranked by bottleneck pairs (agent pairs whose "
            "forced shortest-path cells meet), highest first, ties by smaller seed; the 100 highest "
            "kept, then free components under 5 cells holding no start or goal filled."
        ),
        "generator": {
            "pogema": "1.4.0",
            "size": coop.COOPERATIVE_SIZE,
            "density": coop.COOPERATIVE_DENSITY,
            "num_agents": coop.COOPERATIVE_AGENTS,
            "seeds": [seeds.start, seeds.stop - 1],
            "measure": "bottleneck_pairs",
            "keep": SUITE_SIZE,
            "fill_components_smaller_than": coop.COOPERATIVE_MIN_COMPONENT,
            "score_range": [kept[-1][1], kept[0][1]],
        },
    }
    return _document(COOPERATIVE, meta, list(entries), list(scenarios))


def build_labmaze(progress: bool = False) -> dict[str, Any]:
    """The labmaze suite's file content: mazes of seeds 0..99 with POGEMA's placement of 16 agents."""
    labmaze_maps._import_labmaze()
    seeds = list(LABMAZE_SEEDS)
    if progress:
        from tqdm import tqdm

        seeds = tqdm(seeds, desc="building labmaze mazes", unit="maze")
    entries, scenarios = zip(*(labmaze_entry(i, seed) for i, seed in enumerate(seeds)))
    meta = {
        "description": (
            "labmaze.RandomMaze with the paper's parameters, random_seed s for s in 0..99; '*' walls, "
            "everything else free; free components under 4 cells blocked (min_component_size); "
            "POGEMA 1.4.0's placement of 16 agents on the maze with seed s."
        ),
        "generator": {
            "labmaze": importlib.metadata.version("labmaze"),
            **labmaze_maps.PAPER_MAZE_PARAMS,
            "min_component_size": labmaze_maps.PAPER_MIN_COMPONENT_SIZE,
            "seeds": [LABMAZE_SEEDS.start, LABMAZE_SEEDS.stop - 1],
            "placement": "pogema 1.4.0, seed = maze seed",
            "num_agents": SUITE_AGENTS,
        },
    }
    return _document(LABMAZE, meta, list(entries), list(scenarios))


def _document(name: str, meta: dict[str, Any], entries: list[dict], scenarios: list[Scenario]) -> dict[str, Any]:
    return {
        "suite": name,
        "format": FORMAT_VERSION,
        "generated_on": GENERATED_ON,
        "command": f"python -m envs.suites regenerate --suite {name}",
        **meta,
        "stats": suite_stats(scenarios),
        "scenarios": entries,
    }


BUILDERS: Mapping[str, Callable[..., dict[str, Any]]] = MappingProxyType(
    {COOPERATIVE: build_cooperative, LABMAZE: build_labmaze}
)


def dumps_entry(entry: Mapping[str, Any]) -> str:
    """One scenario entry as JSON text: scalars and cells on a line each, map rows one per line."""
    head = ", ".join(
        f"{json.dumps(k)}: {json.dumps(v)}" for k, v in entry.items() if k not in ("map", "starts", "goals")
    )
    rows = ",\n".join(f"      {json.dumps(row)}" for row in entry["map"])
    return (
        f"    {{{head},\n"
        f'     "starts": {json.dumps(entry["starts"])},\n'
        f'     "goals": {json.dumps(entry["goals"])},\n'
        f'     "map": [\n{rows}\n     ]}}'
    )


def dumps_suite(document: Mapping[str, Any]) -> str:
    """A suite document as the exact text of its file (deterministic, diff-friendly, valid JSON)."""
    meta = {k: v for k, v in document.items() if k != "scenarios"}
    meta_text = json.dumps(meta, indent=2)[:-2]  # drop the closing "\n}"
    entries = ",\n".join(dumps_entry(e) for e in document["scenarios"])
    return f'{meta_text},\n  "scenarios": [\n{entries}\n  ]\n}}\n'


def regenerate(name: str, progress: bool = False) -> str:
    """The exact file text of paper suite `name`, built from scratch."""
    if name not in BUILDERS:
        raise SuiteError(f"only the paper's suites are built from seeds ({', '.join(BUILDERS)}), not {name!r}")
    return dumps_suite(BUILDERS[name](progress=progress))


def describe_shapes(scenarios: Sequence[Scenario]) -> str:
    """`16x16` when every map has that shape, else the smallest and largest: `17x17 to 21x21`."""
    shapes = sorted({sc.grid.shape for sc in scenarios})
    if len(shapes) == 1:
        return f"{shapes[0][0]}x{shapes[0][1]}"
    (r0, c0), (r1, c1) = shapes[0], shapes[-1]
    return f"{r0}x{c0} to {r1}x{c1}"


# --- command line -------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m envs.suites", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    regen = commands.add_parser(
        "regenerate",
        help="rebuild suite files from their seeds",
        description="Rebuild suite files from their seeds, bit for bit (the cooperative suite scores all "
        "2000 seeds: a few seconds; labmaze needs `pip install mapf-hybrid[maze]`).",
    )
    regen.add_argument(
        "--suite",
        action="append",
        choices=PAPER_SUITE_NAMES,
        metavar="NAME",
        help=f"a suite to rebuild (repeatable; default: all of {', '.join(PAPER_SUITE_NAMES)})",
    )
    regen.add_argument(
        "--out",
        type=Path,
        default=DATA_DIR,
        metavar="DIR",
        help="folder to write NAME.json into (default: the package's envs/data/)",
    )
    regen.add_argument(
        "--check", action="store_true", help="write nothing; exit 1 if a file in --out differs from a fresh build"
    )
    regen.add_argument("--quiet", action="store_true", help="no progress bars")
    _import_command(
        commands,
        "import-pogema-benchmark",
        "copy the POGEMA benchmark's classic-MAPF maps and recorded results into envs/data/pogema-benchmark/",
        "Read the maps, configs and LaCAM/SCRIMP results of the POGEMA benchmark at commit "
        f"{pogema_benchmark.COMMIT[:7]} and write the benchmark suites' files and recorded-results.json.",
        pogema_benchmark.REPOSITORY,
        pogema_benchmark.DATA_DIR,
    )
    _import_command(
        commands,
        "import-movingai",
        "copy MovingAI's benchmark maps and random scenarios into envs/data/movingai/",
        f"Read the maps and random scenarios of MovingAI's MAPF benchmark from the mirror {movingai_benchmark.MIRROR} "
        f"at commit {movingai_benchmark.COMMIT[:7]} and write the movingai-* suite files.",
        movingai_benchmark.MIRROR,
        movingai_benchmark.DATA_DIR,
    )
    _import_command(
        commands,
        "import-pogema-lifelong",
        "copy the POGEMA benchmark's lifelong maps, goal sequences and results into envs/data/pogema-lifelong/",
        "Read the maps, configs, stored instances (agents_xy, targets_xy) and recorded results of the POGEMA "
        f"benchmark's lifelong sets at commit {pogema_benchmark.COMMIT[:7]} and write the pogema-lifelong-* files.",
        pogema_benchmark.REPOSITORY,
        pogema_lifelong.DATA_DIR,
    )
    commands.add_parser(
        "lifelong-recorded", help="print the mean recorded throughput per lifelong set and agent count (markdown)"
    )
    commands.add_parser("list", help="print the known suites and their sizes")
    return parser


def _import_command(commands: Any, name: str, summary: str, description: str, repository: str, out: Path) -> None:
    """A subcommand that copies a benchmark's files from a checkout of `repository` into `out`."""
    command = commands.add_parser(name, help=summary, description=description)
    command.add_argument(
        "--repo",
        type=Path,
        required=True,
        metavar="DIR",
        help=f"a checkout of {repository}, or its git directory (read at the commit with git show)",
    )
    command.add_argument(
        "--out",
        type=Path,
        default=out,
        metavar="DIR",
        help=f"folder to write into (default: the package's envs/data/{out.name}/)",
    )
    command.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file in --out differs")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; 0 done, 1 a checked file differs, 2 bad usage or input (one line on stderr)."""
    args = _parser().parse_args(argv)
    try:
        return _run(args)
    except (EnvsError, OSError) as exc:  # OSError: a file of --out that cannot be written
        print(f"python -m envs.suites {args.command}: error: {one_line(str(exc))}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    """The command `args` names; its errors are left to `main`."""
    if args.command == "list":
        for name in SUITE_NAMES:
            suite = load_suite(name)
            counts = " ".join(str(k) for k in suite.agent_counts)
            print(
                f"{name}: {len(suite)} scenarios, {counts} agents, {describe_shapes(suite)}; "
                f"{suite.info.get('description', '')}"
            )
        return 0
    if args.command == "import-pogema-benchmark":
        return pogema_benchmark.import_benchmark(args.repo, args.out, check=args.check)
    if args.command == "import-movingai":
        return movingai_benchmark.import_movingai(args.repo, args.out, check=args.check)
    if args.command == "import-pogema-lifelong":
        return pogema_lifelong_import.import_lifelong(args.repo, args.out, check=args.check)
    if args.command == "lifelong-recorded":
        print(pogema_lifelong.format_summary(pogema_lifelong.recorded_summary()))
        return 0
    texts = {
        suite_path(name, args.out): regenerate(name, progress=not args.quiet)
        for name in args.suite or PAPER_SUITE_NAMES
    }
    return write_or_check(texts, args.check, "a fresh build")

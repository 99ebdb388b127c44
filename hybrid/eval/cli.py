"""The `mapf-hybrid` command line (also `python -m hybrid`): eval, compare, render, view, suites, algos.

Each sub-command is a `Command` in `COMMANDS` (a help line, a function adding its flags, a function
running it), so a new sub-command is one entry. Usage errors (a bad flag, an
unknown suite or algorithm, an out-of-range count) print one line and exit 2; a Ctrl-C during
`eval` exits 130 after saying how to resume.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from envs.settings import EnvSettings

PROG = "mapf-hybrid"
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: `prog: error: message (see prog --help)`, exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class UsageError(ValueError):
    """A flag value the parser could not check by itself (reported like an argparse error, exit 2)."""


@dataclass(frozen=True)
class Command:
    """A sub-command: `configure(parser)` adds its flags, `run(args)` does it and returns the exit code."""

    help: str
    description: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def _positive(text: str) -> int:
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _non_negative(text: str) -> int:
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


MAX_FRAME_BYTES = 64 * 2**20  # the largest render frame (RGB bytes) --scale may ask for


def _folder(text: str) -> Path:
    if not text.strip():
        raise argparse.ArgumentTypeError("must name a folder, got an empty string")
    return Path(text)


def _add_env_flags(parser: argparse.ArgumentParser) -> None:
    from envs.rules import COLLISION_RULES, ON_TARGET_MODES

    parser.add_argument(
        "--collision",
        default=None,
        choices=list(COLLISION_RULES),
        help="conflict rule: random_priority (the paper's: a random contender wins), priority "
        "(agent index order, POGEMA's default), soft (classic MAPF). Default: the suite's "
        "(random_priority for the paper's suites, soft for the pogema-* ones)",
    )
    parser.add_argument(
        "--on-target",
        default=None,
        choices=list(ON_TARGET_MODES),
        help="finish: an agent leaves the grid at its goal (the paper's); nothing: it stays (classic MAPF). "
        "Default: the suite's (finish for the paper's suites, nothing for the pogema-* ones)",
    )
    parser.add_argument(
        "--max-steps",
        type=_positive,
        default=None,
        metavar="K",
        help="episode length limit K_max in joint steps. Default: the suite's (64 for the paper's "
        "suites, the benchmark's 128 or 256 for the pogema-* ones)",
    )
    parser.add_argument(
        "--seed",
        type=_non_negative,
        default=0,
        help="base seed; episode (map m, k agents) uses seed*1000000 + m*1000 + k for the env and "
        "the algorithm, so every algorithm sees the same seed on the same (m, k) "
        "(default: %(default)s)",
    )


# --- eval ---------------------------------------------------------------------------------------


def _configure_eval(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--suite",
        required=True,
        help="the benchmark suite (see `mapf-hybrid suites`): cooperative-16x16 (Table 1), labmaze-15x15 "
        "(Table 2), or the POGEMA benchmark's pogema-random, -mazes, -warehouse, -movingai, -puzzles",
    )
    parser.add_argument(
        "--agents",
        type=_positive,
        nargs="+",
        default=None,
        metavar="K",
        help="agent counts (default: the suite's: 4 8 16 for the paper's suites, where an episode keeps a "
        "map's first K agents; the benchmark's counts for the pogema-* ones, where each K is the "
        "benchmark's own K-agent instance of the map)",
    )
    parser.add_argument(
        "--algos",
        nargs="+",
        required=True,
        metavar="ALGO",
        help="algorithms (see `mapf-hybrid algos`), each NAME or NAME:key=value,key=value to "
        "override parameters (e.g. subgoal_mamcts_plus:iterations=200,reuse_tree=false); "
        "values are read as true/false, none, int, float or text; the whole string labels "
        "the table column",
    )
    parser.add_argument(
        "--maps", type=_positive, default=None, metavar="N", help="play the suite's first N maps, 0..N-1 (default: all)"
    )
    parser.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="where episodes run: local worker processes, or Ray (a local Ray of --workers CPUs, or the cluster "
        "at --address; needs the ray extra; docs/distributed.md) (default: local)",
    )
    parser.add_argument("--address", default=None, help="with --backend ray: the Ray cluster to join (e.g. HOST:6379)")
    parser.add_argument(
        "--ray-mode",
        choices=("tasks", "actors"),
        default="tasks",
        help="with --backend ray: one Ray task per episode, or one long-lived actor per CPU (default: tasks)",
    )
    parser.add_argument(
        "--first-map",
        type=_integer,
        default=0,
        metavar="M",
        help="start at map M: --maps N plays maps M..M+N-1 (default N: the rest), e.g. a held-out split (default: 0)",
    )
    parser.add_argument(
        "--workers",
        type=_integer,
        default=1,
        metavar="W",
        help="episodes run in W processes at once; results do not depend on W (default: 1)",
    )
    parser.add_argument(
        "--out",
        type=_folder,
        required=True,
        metavar="DIR",
        help="output folder: episodes.jsonl (one line per finished episode; rerunning with the "
        "same DIR skips those), results.csv, results.md, results.png",
    )
    parser.add_argument(
        "--skip-foreign",
        action="store_true",
        help="resume past records of DIR/episodes.jsonl that do not belong to this run (a second record of "
        "an episode, another version or format, another scenario), leaving them out and saying how many; "
        "without it such records stop the run",
    )
    _add_env_flags(parser)
    parser.add_argument(
        "--compare-paper",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="put the paper's Table 1/2 numbers beside ours (default: on for the paper's suites "
        "with the paper's env settings)",
    )
    parser.add_argument(
        "--no-progress", action="store_true", help="no progress bar (it is off anyway when stderr is not a terminal)"
    )


def _settings(args: argparse.Namespace, defaults: EnvSettings) -> EnvSettings:
    """The env settings of the --collision, --on-target and --max-steps flags; a flag not given keeps the suite's."""
    import dataclasses

    given = {
        "collision": args.collision,
        "on_target": args.on_target,
        "max_episode_steps": args.max_steps,
    }
    return dataclasses.replace(defaults, **{k: v for k, v in given.items() if v is not None})


def _run_eval(args: argparse.Namespace) -> int:
    from envs.settings import PAPER_SETTINGS
    from envs.suites import suite_agent_counts, suite_settings
    from hybrid.eval import report as rep
    from hybrid.eval.agents import make_agent
    from hybrid.eval.evaluate import EvalPlan, EvaluationInterrupted, load_named_suite, run_evaluation
    from hybrid.eval.paper_tables import paper_table

    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.backend != "ray" and (args.address is not None or args.ray_mode != "tasks"):
        raise UsageError("--address and --ray-mode need --backend ray")
    if args.backend == "ray":  # without the extra: one line saying how to install it, before anything runs
        from hybrid.eval.ray_backend import import_ray

        import_ray()
    scenarios = load_named_suite(args.suite)
    algos = tuple(dict.fromkeys(a.strip() for a in args.algos))
    agent_counts = args.agents if args.agents is not None else suite_agent_counts(scenarios)
    plan = EvalPlan(
        suite=args.suite,
        maps=args.maps if args.maps is not None else max(len(scenarios) - args.first_map, 1),
        agents=tuple(dict.fromkeys(agent_counts)),
        algos=algos,
        seed=args.seed,
        env=_settings(args, suite_settings(scenarios)),
        first_map=args.first_map,
    )
    plan.check(scenarios)
    for label in algos:  # bad overrides and impossible sizes fail here, in one line, before any episode runs
        agent = make_agent(label, seed=0, settings=plan.env)
        check_memory = getattr(agent, "check_memory", None)
        if check_memory is not None:
            try:
                check_memory(max(plan.agents))
            except ValueError as exc:
                raise UsageError(f"{label}: {exc}") from None
    compare = args.compare_paper
    if compare is None:
        compare = paper_table(args.suite) is not None and plan.env == PAPER_SETTINGS
    paper = paper_table(args.suite) if compare else None
    if compare and paper is None:
        print(f"{PROG} eval: note: the paper has no table for suite {args.suite!r}", file=sys.stderr)

    try:
        run = run_evaluation(
            plan,
            args.out,
            scenarios=scenarios,
            workers=args.workers,
            progress=False if args.no_progress else None,
            skip_foreign=args.skip_foreign,
            backend=args.backend,
            address=args.address,
            ray_mode=args.ray_mode,
        )
    except EvaluationInterrupted as exc:
        print(f"\n{PROG} eval: {exc}; rerun the same command to resume:\n  {args.command_line}", file=sys.stderr)
        return EXIT_INTERRUPTED
    if run.skipped:
        print(f"resumed: {run.skipped} of {len(run.records)} episodes were already in {run.path}", file=sys.stderr)
    if run.foreign:
        print(f"left out {run.foreign} record(s) of {run.path} that do not belong to this run", file=sys.stderr)
    report = rep.build_report(
        run.records, suite=plan.suite, maps=plan.maps, seed=plan.seed, paper=paper, command=args.command_line
    )
    paths = rep.write_report(report, args.out)
    print(rep.format_table(report))
    print(rep.format_timing_table(report))
    print("wrote " + ", ".join(str(p) for p in [run.path, *paths.values()]))
    return 0


# --- compare ------------------------------------------------------------------------------------


def _configure_compare(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "folders",
        nargs="+",
        metavar="DIR",
        help="`eval --out` folders (episodes.jsonl or episodes.jsonl.gz), read together",
    )
    parser.add_argument("--a", required=True, metavar="ALGO", help="the baseline's label as in `eval --algos`")
    parser.add_argument("--b", required=True, metavar="ALGO", help="the challenger's label")


def _run_compare(args: argparse.Namespace) -> int:
    from hybrid.eval.paired import format_paired, paired_cells, read_folders

    algo_a, algo_b = args.a.strip(), args.b.strip()
    print(format_paired(paired_cells(read_folders(args.folders), algo_a, algo_b), algo_a, algo_b))
    return 0


def _add_episode_flags(parser: argparse.ArgumentParser) -> None:
    """--suite, --map and --agents: the one episode `render` and `view` show."""
    parser.add_argument("--suite", required=True, help="the suite (see `mapf-hybrid suites`)")
    parser.add_argument("--map", type=_non_negative, default=0, metavar="M", help="map index (default: 0)")
    parser.add_argument(
        "--agents",
        type=_positive,
        default=None,
        metavar="K",
        help="agents: the map's first K (the paper's suites) or its K-agent instance (pogema-*) (default: all)",
    )


def _chosen_agents(args: argparse.Namespace, scenarios: Sequence[Any]) -> int:
    """The agent count of --map and --agents (default: all of the map's), or a one-line EvaluationError."""
    from hybrid.eval.evaluate import EvaluationError

    if args.map >= len(scenarios):
        raise EvaluationError(f"--map must be in 0..{len(scenarios) - 1} (suite {args.suite!r}), got {args.map}")
    most = scenarios[args.map].num_agents
    k = args.agents if args.agents is not None else most
    if k > most:
        raise EvaluationError(f"--agents {k} is out of range: map {args.map} has {most} agents")
    return int(k)


# --- render -------------------------------------------------------------------------------------


def _configure_render(parser: argparse.ArgumentParser) -> None:
    _add_episode_flags(parser)
    parser.add_argument(
        "--algo", required=True, metavar="ALGO", help="the algorithm, NAME or NAME:key=value,... as in `eval --algos`"
    )
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="FILE",
        help="FILE.gif: the episode animated (step counter, ids, trails); FILE.png: its last frame; FILE.svg: one animated SVG any browser plays",
    )
    _add_env_flags(parser)
    parser.add_argument("--fps", type=_positive, default=4, help="GIF frames per second (default: %(default)s)")
    parser.add_argument(
        "--scale",
        type=_positive,
        default=2,
        help="enlarge each 16-pixel cell by this integer factor (default: %(default)s)",
    )


def _run_render(args: argparse.Namespace) -> int:
    from envs.suites import suite_instance, suite_settings
    from hybrid.eval.evaluate import episode_seed, load_named_suite
    from hybrid.eval.pictures import episode_frames, episode_svg
    from hybrid.eval.viewer import trace_episode

    suffix = args.out.suffix.lower()
    if suffix not in (".gif", ".png", ".svg"):
        raise UsageError(f"--out must end in .gif, .png or .svg, got {args.out.name!r}")
    scenarios = load_named_suite(args.suite)
    k = _chosen_agents(args, scenarios)
    scenario = suite_instance(scenarios, args.map, k)
    side = 16 * args.scale  # pixels per cell (envs.render draws 16)
    frame = scenario.grid.rows * side * scenario.grid.cols * side * 3
    if frame > MAX_FRAME_BYTES:
        raise UsageError(
            f"--scale {args.scale} makes {scenario.grid.cols * side}x{scenario.grid.rows * side} frames "
            f"({frame / 2**20:,.0f} MiB each, at most {MAX_FRAME_BYTES // 2**20} MiB); use a smaller --scale"
        )
    env = _settings(args, suite_settings(scenarios))
    seed = episode_seed(args.seed, args.map, k)
    trace = trace_episode(scenario, args.algo, env, seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".svg":
        args.out.write_text(episode_svg(trace, cell=side, seconds_per_step=1 / args.fps), encoding="utf-8")
        count = len(trace.positions)
    else:
        images = episode_frames(trace, cell=side)
        count = len(images)
        if suffix == ".png":
            images[-1].save(args.out)
        else:
            step_ms = max(20, round(1000 / args.fps))
            durations = [step_ms] * (len(images) - 1) + [step_ms * 4]  # hold the last frame
            images[0].save(args.out, save_all=True, append_images=images[1:], duration=durations, loop=0)
    m = trace.metrics
    print(
        f"{args.suite} map {args.map}, {k} agents, {args.algo}, seed {seed}: CSR {m['CSR']:g}, ISR {m['ISR']:.2f}, "
        f"EL {m['EL']:.2f}, {m['steps']:g} steps; wrote {args.out} ({count} frames)"
    )
    return 0


# --- view ---------------------------------------------------------------------------------------


def _configure_view(parser: argparse.ArgumentParser) -> None:
    _add_episode_flags(parser)
    parser.add_argument(
        "--algos",
        nargs="+",
        metavar="ALGO",
        help="algorithms shown side by side, as in `eval --algos` (with --from: default every one the folder has "
        "for this map and agent count)",
    )
    parser.add_argument(
        "--from",
        dest="source",
        type=Path,
        default=None,
        metavar="DIR",
        help="replay the episodes an `eval --out DIR` run recorded (its run with --seed B, default 0; their rules; "
        "checked against the records) instead of playing fresh ones",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="FILE", help="FILE.html: the viewer")
    parser.add_argument(
        "--record-search",
        action="store_true",
        help="for MCTS agents, keep what the search saw at each decision (per agent: visits, values and prior "
        "of each action, tree or fill policy) and show it for the agent under the mouse",
    )
    _add_env_flags(parser)


def _run_view(args: argparse.Namespace) -> int:
    from envs.suites import suite_instance, suite_settings
    from hybrid.eval.evaluate import episode_seed, load_named_suite
    from hybrid.eval.viewer import trace_episode, traces_from_eval, write_viewer

    if args.out.suffix.lower() != ".html":
        raise UsageError(f"--out must end in .html, got {args.out.name!r}")
    if args.source is None and not args.algos:
        raise UsageError("give --algos (episodes played now) or --from DIR (episodes an eval run recorded)")
    scenarios = load_named_suite(args.suite)
    k = _chosen_agents(args, scenarios)
    if args.source is not None:
        traces = traces_from_eval(
            args.source,
            scenarios,
            suite_instance,
            map_index=args.map,
            agents=k,
            algos=args.algos,
            seed=episode_seed(args.seed, args.map, k),
            record_search=args.record_search,
        )
    else:
        env = _settings(args, suite_settings(scenarios))
        seed = episode_seed(args.seed, args.map, k)
        scenario = suite_instance(scenarios, args.map, k)
        traces = [trace_episode(scenario, label, env, seed, args.record_search) for label in dict.fromkeys(args.algos)]
    title = f"{args.suite} map {args.map}, {k} agents"
    path = write_viewer(traces, title, args.out)
    for t in traces:
        m = t.metrics
        print(f"{t.label}: CSR {m['CSR']:g}, ISR {m['ISR']:.2f}, SoC {m['SoC']:g}, {m['steps']:g} steps")
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB); open it in a browser")
    return 0


# --- suites, algos ------------------------------------------------------------------------------


def _configure_nothing(parser: argparse.ArgumentParser) -> None:
    return None


def _run_suites(args: argparse.Namespace) -> int:
    from envs.settings import PAPER_SETTINGS
    from envs.suites import Suite, describe_shapes, suite_settings
    from hybrid.eval.evaluate import load_named_suite, suite_names
    from hybrid.eval.paper_tables import paper_table

    for name in suite_names():
        scenarios = load_named_suite(name)
        table = paper_table(name)
        extra = f"; the paper's Table {table.number}" if table else ""
        settings = suite_settings(scenarios)
        if settings != PAPER_SETTINGS:
            extra += (
                f"; {settings.collision} collisions, on_target {settings.on_target}, {settings.max_episode_steps} steps"
            )
        if isinstance(scenarios, Suite) and scenarios.placement != "first":
            counts = " ".join(str(k) for k in scenarios.agent_counts)
            agents = f"agent counts {counts} (each its own instance)"
        elif isinstance(scenarios, Suite) and scenarios.agent_counts:
            counts = " ".join(str(k) for k in scenarios.agent_counts)
            agents = f"agent counts {counts} (the first k agents of each map's scenario)"
        else:
            agents = f"{min(sc.num_agents for sc in scenarios)} agents per map"
        print(f"{name}: {len(scenarios)} maps, {describe_shapes(scenarios)}, {agents}{extra}")
    return 0


def _run_algos(args: argparse.Namespace) -> int:
    from hybrid.eval.agents import ALGORITHMS

    for name, factory in ALGORITHMS.items():
        doc = (factory.__doc__ or "").strip().splitlines()
        print(f"{name}: {doc[0] if doc else ''}")
    return 0


COMMANDS: dict[str, Command] = {
    "eval": Command(
        help="evaluate algorithms on a suite: the paper's tables with 95%% CIs",
        description=(
            "Play every (map, agent count, algorithm) episode of a suite, writing one JSON line per "
            "finished episode to DIR/episodes.jsonl (a rerun with the same --out resumes), then print "
            "and write the table in the paper's layout (ISR, CSR, EL with 95% confidence intervals), "
            "results.csv, results.md, results.png and the decision time per step. Example: "
            "mapf-hybrid eval --suite cooperative-16x16 --agents 4 8 16 --algos subgoal_mamcts astar "
            "--maps 100 --workers 2 --out results/coop"
        ),
        configure=_configure_eval,
        run=_run_eval,
    ),
    "compare": Command(
        help="paired comparison of two algorithms on the episodes both played: B - A with 95%% CIs",
        description=(
            "Match the episodes two algorithms played in `eval` folders (same suite, map, agents, seed and "
            "env settings) and print, per suite and agent count, each metric's mean for A and B and the "
            "mean of B - A with Student's t 95% interval over the pairs. Runs with other --seed values "
            "add pairs. Example: mapf-hybrid compare results/a results/b --a subgoal_mamcts_plus "
            "--b nn_prior_mamcts:iterations=200"
        ),
        configure=_configure_compare,
        run=_run_compare,
    ),
    "render": Command(
        help="play one episode and write it as an animated GIF, an animated SVG or a PNG of its last frame",
        description=(
            "Play one episode of a suite (the same seed as `eval` gives it) and draw it (a step counter, agent "
            "ids, their goals and trails): FILE.gif animates every step, FILE.svg is one animated SVG any "
            "browser plays, FILE.png is the last frame."
        ),
        configure=_configure_render,
        run=_run_render,
    ),
    "view": Command(
        help="write an HTML viewer of episodes side by side (one self-contained file)",
        description=(
            "Play one episode per algorithm (the seed `eval` gives it), or replay those an eval folder recorded "
            "(--from DIR), and write one HTML file that plays them side by side in lockstep: controls, "
            "trails, per-agent status under the mouse, metrics. Opens from disk; no network. docs/viewer.md"
        ),
        configure=_configure_view,
        run=_run_view,
    ),
    "suites": Command(
        help="list the available suites",
        description="List the suites `eval --suite` accepts.",
        configure=_configure_nothing,
        run=_run_suites,
    ),
    "algos": Command(
        help="list the available algorithms",
        description="List the names `eval --algos` accepts (overrides: NAME:key=value,...).",
        configure=_configure_nothing,
        run=_run_algos,
    ),
}


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with one sub-parser per entry of `COMMANDS`."""
    from hybrid.eval.evaluate import package_version

    parser = _Parser(
        prog=PROG,
        description=(
            "Monte-Carlo Tree Search for multi-agent pathfinding: evaluate "
            "planners on the paper's suites, render episodes."
        ),
        epilog="Run `mapf-hybrid COMMAND --help` for a command's flags.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, command in COMMANDS.items():
        p = sub.add_parser(name, help=command.help, description=command.description)
        command.configure(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 failed episode, 2 usage error, 130 Ctrl-C)."""
    from envs.errors import EnvsError
    from hybrid.eval.agents import AlgorithmError
    from hybrid.eval.evaluate import EpisodeFailed, EvaluationError

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    args.command_line = " ".join([PROG, *map(shlex.quote, argv)])
    prog = f"{PROG} {args.command}"
    try:
        return COMMANDS[args.command].run(args)
    except (UsageError, EvaluationError, AlgorithmError, EnvsError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except EpisodeFailed as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED

"""The `mapf-hybrid` command line (also `python -m hybrid`): eval, compare, render, view, suites, algos.

Each sub-command is a `Command` in `COMMANDS` (a help line, a function adding its flags, a function
running it), so a new sub-command is one entry. Here: eval, compare, suites, algos; `render` and `view` are in
`hybrid.eval.cli_episodes`; what they all share (the parser, bounded number flags, env flags) in `hybrid.eval.cli_flags`. Usage errors (a bad flag, an
unknown suite or algorithm, an out-of-range count) print one line and exit 2; a Ctrl-C during
`eval` exits 130 after saying how to resume.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hybrid.eval.cli_episodes import configure_render, configure_view, run_render, run_view
from hybrid.eval.cli_flags import (
    DEFAULT_PLACEMENTS,
    EXIT_INTERRUPTED,
    EXIT_USAGE,
    MAX_AGENTS,
    MAX_DEFAULT_AGENTS,
    MAX_MAPS,
    MAX_WORKERS,
    PROG,
    Command,
    Parser,
    UsageError,
    add_env_flags,
    bounded,
    folder,
    settings_from_flags,
)
from hybrid.eval.first_run import compile_notice

if TYPE_CHECKING:
    pass

# --- eval ---------------------------------------------------------------------------------------


def _configure_eval(parser: argparse.ArgumentParser) -> None:
    from hybrid.eval.evaluate import suite_names

    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument(
        "--suite",
        help="the benchmark suite (details: `mapf-hybrid suites`), one of: "
        + ", ".join(suite_names())
        + " (cooperative-16x16 is the paper's Table 1, labmaze-15x15 its Table 2)",
    )
    where.add_argument(
        "--map-file",
        type=folder,
        default=None,
        metavar="FILE.map",
        help="instead of --suite: your own MovingAI map file, with the agents of --scen or (without) POGEMA's "
        "placement; classic MAPF rules (soft collisions, on-target nothing, a step limit of 3x the map's longest "
        "shortest path); the records' suite is file:<map stem>@<hash of the files> (docs/evaluation.md)",
    )
    parser.add_argument(
        "--scen",
        type=folder,
        nargs="+",
        default=None,
        metavar="FILE.scen",
        help="with --map-file: MovingAI scenario files of that map, one map index each in this order; K agents are "
        "a file's first K lines (default: POGEMA places the agents on map index m with seed m, --maps of them, "
        f"default {DEFAULT_PLACEMENTS})",
    )
    parser.add_argument(
        "--agents",
        type=bounded(1, MAX_AGENTS),
        nargs="+",
        default=None,
        metavar="K",
        help="agent counts (default: the suite's: 4 8 16 for the paper's suites, where an episode keeps a "
        "map's first K agents; the benchmark's counts for the pogema-* ones, where each K is the "
        "benchmark's own K-agent instance of the map; with --scen, all the lines of the scenario files when they "
        f"hold at most {MAX_DEFAULT_AGENTS}; without --scen, required)",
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
        "--maps",
        type=bounded(1, MAX_MAPS),
        default=None,
        metavar="N",
        help="play the suite's first N maps, 0..N-1 (default: all; --map-file with --scen: its files; without "
        f"--scen: N POGEMA placements, default {DEFAULT_PLACEMENTS})",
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
        type=bounded(0, MAX_MAPS - 1),
        default=0,
        metavar="M",
        help="start at map M: --maps N plays maps M..M+N-1 (default N: the rest), e.g. a held-out split (default: 0)",
    )
    parser.add_argument(
        "--workers",
        type=bounded(1, MAX_WORKERS),
        default=1,
        metavar="W",
        help="episodes run in W processes at once; results do not depend on W (default: 1)",
    )
    parser.add_argument(
        "--out",
        type=folder,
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
    add_env_flags(parser)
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


def _run_eval(args: argparse.Namespace) -> int:
    from envs.settings import PAPER_SETTINGS
    from envs.suites import suite_agent_counts, suite_settings
    from hybrid.eval import report as rep
    from hybrid.eval.evaluate import EvalPlan, EvaluationInterrupted, load_named_suite, run_evaluation
    from hybrid.eval.paper_tables import paper_table

    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.backend != "ray" and (args.address is not None or args.ray_mode != "tasks"):
        raise UsageError("--address and --ray-mode need --backend ray")
    if args.backend == "ray":  # without the extra: one line saying how to install it, before anything runs
        from hybrid.eval.ray_backend import import_ray

        import_ray()
    files = None
    if args.map_file is None:
        if args.scen is not None:
            raise UsageError("--scen needs --map-file (a --suite has its own scenarios)")
        scenarios = load_named_suite(args.suite)
        agent_counts = args.agents if args.agents is not None else suite_agent_counts(scenarios)
    else:
        files, scenarios, agent_counts = _user_suite(args)
    suite = args.suite if files is None else files.label
    algos = tuple(dict.fromkeys(a.strip() for a in args.algos))
    plan = EvalPlan(
        suite=suite,
        maps=args.maps if args.maps is not None else max(len(scenarios) - args.first_map, 1),
        agents=tuple(dict.fromkeys(agent_counts)),
        algos=algos,
        seed=args.seed,
        settings=settings_from_flags(args, suite_settings(scenarios)),
        first_map=args.first_map,
    )
    plan.check(scenarios)
    _check_agents(plan)
    compare = args.compare_paper
    if compare is None:
        compare = paper_table(suite) is not None and plan.settings == PAPER_SETTINGS
    paper = paper_table(suite) if compare else None
    if compare and paper is None:
        print(f"{PROG} eval: note: the paper has no table for suite {suite!r}", file=sys.stderr)
    if files is not None:  # the folder keeps the files (view --from replays them); changed files are refused
        _remember_user_files(Path(args.out), files, max(plan.agents), len(scenarios))

    notice = compile_notice(plan.algos) if sys.stderr.isatty() else None  # on the terminal, as the progress bar
    if notice:
        print(f"{PROG} eval: {notice}", file=sys.stderr)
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
        run.records,
        suite=plan.suite,
        maps=plan.maps,
        seed=plan.seed,
        paper=paper,
        command=args.command_line,
        recorded=_recorded(plan, scenarios),
    )
    paths = _write_tables(rep.write_report, report, Path(args.out))
    print(rep.format_table(report))
    print(rep.format_timing_table(report))
    print("wrote " + ", ".join(str(p) for p in [run.path, *paths.values()]))
    return 0


def _check_agents(plan: Any) -> None:
    """Build each algorithm once, so bad overrides and impossible sizes fail in one line before any episode runs;
    under lifelong rules (on_target "restart") every algorithm that does not plan for them is named in one line."""
    from hybrid.eval.agents import AlgorithmError, make_agent
    from hybrid.eval.lifelong import is_lifelong
    from policies.interface import LIFELONG_AGENTS, RulesError

    refused = []
    for label in plan.algos:
        try:
            agent = make_agent(label, seed=0, settings=plan.settings)
        except AlgorithmError as exc:
            if is_lifelong(plan.settings.on_target) and isinstance(exc.__cause__, RulesError):
                refused.append(label)
                continue
            raise
        check_memory = getattr(agent, "check_memory", None)
        if check_memory is not None:
            try:
                check_memory(max(plan.agents))
            except ValueError as exc:
                raise UsageError(f"{label}: {exc}") from None
    if refused:
        raise UsageError(
            f"{', '.join(map(repr, refused))} cannot play lifelong MAPF (on_target 'restart', the rules of "
            f"{plan.suite!r}); the algorithms that can: {', '.join(LIFELONG_AGENTS)}"
        )


def _recorded(plan: Any, scenarios: Any) -> list[Any]:
    """The POGEMA benchmark's recorded results of a lifelong suite (`hybrid.eval.lifelong.recorded_results`) for the
    tables; none outside lifelong rules, none (with a note) under other rules than the suite's (another step limit
    changes POGEMA's throughput) or when its files cannot be read."""
    from envs.errors import EnvsError
    from envs.suites import suite_settings
    from hybrid.eval import lifelong

    if not lifelong.is_lifelong(plan.settings.on_target):
        return []
    try:
        results = lifelong.recorded_results(plan.suite)
    except EnvsError as exc:
        print(f"{PROG} eval: note: no recorded results beside ours: {exc}", file=sys.stderr)
        return []
    if results and plan.settings != suite_settings(scenarios):
        print(f"{PROG} eval: note: no recorded results beside ours: they were made under the suite's rules, "
              f"{suite_settings(scenarios)}", file=sys.stderr)  # fmt: skip
        return []
    return results


def _user_suite(args: argparse.Namespace) -> tuple[Any, Any, tuple[int, ...]]:
    """The files of --map-file and --scen, their suite (`envs.suites.user_files`) and the agent counts to play:
    --agents, else (with --scen) every line of the files when they hold at most MAX_DEFAULT_AGENTS."""
    from envs.suites import user_files

    files = user_files.read_user_files(args.map_file, args.scen or ())
    agents = args.agents
    if agents is None and not files.scens:
        raise UsageError("--map-file without --scen needs --agents K [K ...]: how many agents POGEMA places")
    if agents is None:
        agents = [min(user_files.scen_agent_counts(files))]
        if agents[0] > MAX_DEFAULT_AGENTS:
            raise UsageError(
                f"the scenario files hold {agents[0]} agents each or more, over {MAX_DEFAULT_AGENTS} to play at once by "
                "default: choose --agents K [K ...] (each K plays a file's first K lines)"
            )
    placements = args.first_map + (args.maps if args.maps is not None else DEFAULT_PLACEMENTS)
    if not files.scens and placements > MAX_MAPS:
        raise UsageError(f"--first-map {args.first_map} and --maps make {placements} placements, at most {MAX_MAPS}")
    return files, user_files.user_suite(files, max(agents), placements), tuple(agents)


def _remember_user_files(out: Path, files: Any, agents: int, maps: int) -> None:
    """Keep the --map-file/--scen files in `out` (`user_files.remember_in_folder`), refusing in one line a folder
    whose episodes are of other (changed) files, as its kept copy or, where none is kept, its records say."""
    import os

    from envs.suites import user_files
    from hybrid.eval.evaluate import EPISODES_FILE, read_episodes

    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    if not os.path.lexists(user_files.folder_file(out)):
        others = sorted(
            {r["suite"] for r in read_episodes(out / EPISODES_FILE) if user_files.is_user_suite(r["suite"])}
            - {files.label}
        )
        if others:
            raise UsageError(
                f"{out / EPISODES_FILE} holds episodes of suite {others[0]}, these files make {files.label}: a map or "
                "scenario file changed, or these are others; use another --out"
            )
    user_files.remember_in_folder(out, files, agents, maps)


def _write_tables(write: Callable[[Any, Path], dict[str, Path]], report: Any, out: Path) -> dict[str, Path]:
    """`write(report, folder)` (results.csv, .md, .png) into a hidden folder inside `out`, then each file moved
    into `out` (a rename: no space needed), so each is whole or absent; a failed write (a full disk) leaves the
    files of before and is one line (`RunStopped`) saying that the episodes are kept and a rerun resumes."""
    import shutil

    from hybrid.eval.evaluate import write_failed

    staging = out / ".results.partial"
    try:
        shutil.rmtree(staging, ignore_errors=True)
        written = write(report, staging)
        paths = {}
        for key, path in written.items():
            paths[key] = out / path.name
            path.replace(paths[key])
        return paths
    except OSError as exc:
        raise write_failed(Path(exc.filename or out), exc, "every episode is kept in episodes.jsonl") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)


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
    from hybrid.eval.agents import ALGORITHMS, algorithm_options

    for name, factory in ALGORITHMS.items():
        doc = (factory.__doc__ or "").strip().splitlines()
        print(f"{name}: {doc[0] if doc else ''}")
        print(f"    {_options_line(name, algorithm_options(name))}")
    print(_budgets())
    return 0


def _budgets() -> str:
    """What bounds each planner's work per call (`algos` prints it; the numbers are the code's own)."""
    from policies.lacam import DEFAULT_NODE_LIMIT, MIN_NODE_LIMIT, NODE_WORK, REFINE_WORK, LaCAMLNSPolicy

    return (
        f"budgets: lacam and lacam_lns stop each plan at node_limit configurations (default {DEFAULT_NODE_LIMIT:,}, "
        f"lowered on a crowded map to {NODE_WORK:,} / (n d^4) for n agents at density d, at least {MIN_NODE_LIMIT}: "
        f"seconds per plan, not minutes; policies.lacam.default_node_limit); lacam_lns then searches "
        f"{LaCAMLNSPolicy.DEFAULTS['anytime_work']:,} / n more and runs LNS for at most {REFINE_WORK:,} A* "
        f"expansions (about a minute); the MCTS presets run `iterations` per decision (a tree too big for this "
        f"machine's memory is refused before the run starts)"
    )


def _options_line(name: str, options: Any) -> str:
    """The overrides `name` takes, as `algos` lists them (a preset's: every SearchConfig field, its budget)."""
    from hybrid.mcts.config import PRESETS

    if name in PRESETS:
        return f"options: any SearchConfig field (docs/planners.md); budget iterations={PRESETS[name].iterations}"
    if options is None:
        return "options: whatever its factory takes"
    return "options: " + (", ".join(options) if options else "none")


COMMANDS: dict[str, Command] = {
    "eval": Command(
        help="evaluate algorithms on a suite: the paper's tables with 95%% CIs",
        description=(
            "Play every (map, agent count, algorithm) episode of a suite, writing one JSON line per "
            "finished episode to DIR/episodes.jsonl (a rerun with the same --out resumes), then print "
            "and write the table in the paper's layout (ISR, CSR, EL with 95% confidence intervals), "
            "results.csv, results.md, results.png and the decision time per step. Example: "
            "mapf-hybrid eval --suite cooperative-16x16 --agents 4 8 16 --algos subgoal_mamcts astar "
            "--maps 100 --workers 2 --out results/coop. Your own MovingAI files instead of a suite: "
            "mapf-hybrid eval --map-file my.map --scen my-1.scen --agents 10 20 --algos lacam pibt --out results/mine. "
            "Lifelong MAPF (a pogema-lifelong-* suite, or --on-target restart: an agent on its goal gets a new one; "
            "only the algorithms that plan for it): the table is avg_throughput (POGEMA's: arrivals / max steps, "
            "mean ± Student t 95%), arrivals, ms per step and n, beside the benchmark's recorded RHCR, Follower and "
            "MATS-LP on the same instances, e.g. mapf-hybrid eval --suite pogema-lifelong-random --agents 8 16 "
            "--algos pibt --maps 4 --workers 2 --out results/lifelong (docs/evaluation.md)"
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
        configure=configure_render,
        run=run_render,
    ),
    "view": Command(
        help="write an HTML viewer of episodes side by side (one self-contained file)",
        description=(
            "Play one episode per algorithm (the seed `eval` gives it), or replay those an eval folder recorded "
            "(--from DIR), and write one HTML file that plays them side by side in lockstep: controls, "
            "trails, per-agent status under the mouse, metrics. Opens from disk; no network. docs/viewer.md"
        ),
        configure=configure_view,
        run=run_view,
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

    parser = Parser(
        prog=PROG,
        description=(
            "Monte-Carlo Tree Search for multi-agent pathfinding: evaluate "
            "planners on the paper's suites, render episodes."
        ),
        epilog="Run `mapf-hybrid COMMAND --help` for a command's flags.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for name, command in COMMANDS.items():
        p = sub.add_parser(name, help=command.help, description=command.description)
        command.configure(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 failed episode, 2 usage error, 130 Ctrl-C)."""
    from envs.errors import EnvsError
    from hybrid.eval.agents import AlgorithmError
    from hybrid.eval.evaluate import EpisodeFailed, EvaluationError, RunStopped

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
    except (EpisodeFailed, RunStopped) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED

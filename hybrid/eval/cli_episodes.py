"""The `mapf-hybrid render` and `view` sub-commands: one episode drawn as a GIF, SVG or PNG, and the HTML viewer
of episodes side by side (played fresh, or replayed from an eval folder's records).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hybrid.eval.cli_flags import UsageError, add_env_flags, folder, non_negative, positive, settings_from_flags

if TYPE_CHECKING:
    from envs.settings import EnvSettings

MAX_FRAME_BYTES = 64 * 2**20  # the largest render frame (RGB bytes) --scale may ask for


def _add_episode_flags(parser: argparse.ArgumentParser, from_records: bool = False) -> None:
    """--suite, --map and --agents: the one episode `render` and `view` show (`from_records`: `view`, where --from
    can supply them)."""
    records = "; with --from: the records', when they agree" if from_records else ""
    parser.add_argument(
        "--suite",
        required=not from_records,
        help="the suite (see `mapf-hybrid suites`)" + (" (with --from: the records', when they agree)" * from_records),
    )
    parser.add_argument("--map", type=non_negative, default=None, metavar="M", help=f"map index (default: 0{records})")
    parser.add_argument(
        "--agents",
        type=positive,
        default=None,
        metavar="K",
        help=f"agents: the map's first K (the paper's suites) or its K-agent instance (pogema-*) (default: all{records})",
    )


def _chosen_agents(suite: str, map_index: int, agents: int | None, scenarios: Sequence[Any]) -> int:
    """The agent count of --map and --agents (default: all of the map's), or a one-line EvaluationError."""
    from hybrid.eval.evaluate import EvaluationError

    if map_index >= len(scenarios):
        raise EvaluationError(f"--map must be in 0..{len(scenarios) - 1} (suite {suite!r}), got {map_index}")
    most = scenarios[map_index].num_agents
    k = agents if agents is not None else most
    if k > most:
        raise EvaluationError(f"--agents {k} is out of range: map {map_index} has {most} agents")
    return int(k)


def _fresh_episode(args: argparse.Namespace) -> tuple[Any, EnvSettings, int, int, int]:
    """The scenario, env settings, map index, agent count and episode seed of --suite, --map, --agents, the env
    flags and --seed: the episode `render` and `view --algos` play now, as `eval` would."""
    from envs.suites import suite_instance, suite_settings
    from hybrid.eval.evaluate import episode_seed, load_named_suite

    scenarios = load_named_suite(args.suite)
    map_index = 0 if args.map is None else args.map
    k = _chosen_agents(args.suite, map_index, args.agents, scenarios)
    seed = episode_seed(0 if args.seed is None else args.seed, map_index, k)
    return (
        suite_instance(scenarios, map_index, k),
        settings_from_flags(args, suite_settings(scenarios)),
        map_index,
        k,
        seed,
    )


# --- render -------------------------------------------------------------------------------------


def configure_render(parser: argparse.ArgumentParser) -> None:
    _add_episode_flags(parser)
    parser.add_argument(
        "--algo", required=True, metavar="ALGO", help="the algorithm, NAME or NAME:key=value,... as in `eval --algos`"
    )
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="FILE",
        help="FILE.gif: the episode animated (step counter, ids, trails); FILE.png: its last frame; FILE.svg: one "
        "animated SVG any browser plays (a missing folder is made)",
    )
    add_env_flags(parser)
    parser.add_argument("--fps", type=positive, default=4, help="GIF frames per second (default: %(default)s)")
    parser.add_argument(
        "--scale",
        type=positive,
        default=2,
        help="enlarge each 16-pixel cell by this integer factor (default: %(default)s)",
    )


def lifelong_line(metrics: Any) -> str:
    """A lifelong episode's metrics as `render` and `view` print them (without the steps)."""
    return f"avg_throughput {metrics['avg_throughput']:.3f}, arrivals {metrics['arrivals']:g}"


def run_render(args: argparse.Namespace) -> int:
    from hybrid.eval.pictures import episode_frames, episode_svg
    from hybrid.eval.viewer import check_output, trace_episode, write_output

    suffix = args.out.suffix.lower()
    if suffix not in (".gif", ".png", ".svg"):
        raise UsageError(f"--out must end in .gif, .png or .svg, got {args.out.name!r}")
    check_output(args.out)  # before the episode is played
    scenario, env, map_index, k, seed = _fresh_episode(args)
    side = 16 * args.scale  # pixels per cell (envs.render draws 16)
    frame = scenario.grid.rows * side * scenario.grid.cols * side * 3
    if frame > MAX_FRAME_BYTES:
        raise UsageError(
            f"--scale {args.scale} makes {scenario.grid.cols * side}x{scenario.grid.rows * side} frames "
            f"({frame / 2**20:,.0f} MiB each, at most {MAX_FRAME_BYTES // 2**20} MiB); use a smaller --scale"
        )
    trace = trace_episode(scenario, args.algo, env, seed)
    last = len(trace.positions) - 1
    if suffix == ".svg":
        svg = episode_svg(trace, cell=side, seconds_per_step=1 / args.fps)
        write_output(args.out, lambda path: path.write_text(svg, encoding="utf-8", errors="replace"))
        what = f"an animated SVG of {last + 1} frames, steps 0 to {last}"
    elif suffix == ".png":
        final = episode_frames(trace, cell=side)[-1]
        write_output(args.out, final.save)
        what = f"one frame, the last: step {last}"
    else:
        images = episode_frames(trace, cell=side)
        step_ms = max(20, round(1000 / args.fps))
        durations = [step_ms] * (len(images) - 1) + [step_ms * 4]  # hold the last frame
        write_output(
            args.out,
            lambda path: images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0),
        )
        what = f"{len(images)} frames, steps 0 to {last}"
    m = trace.metrics
    shown = lifelong_line(m) if trace.lifelong else f"CSR {m['CSR']:g}, ISR {m['ISR']:.2f}, EL {m['EL']:.2f}"
    print(
        f"{args.suite} map {map_index}, {k} agents, {args.algo}, seed {seed}: {shown}, {m['steps']:g} steps; "
        f"wrote {args.out} ({what})"
    )
    return 0


# --- view ---------------------------------------------------------------------------------------


def configure_view(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "folder", nargs="?", type=folder, default=None, metavar="DIR", help="the same as --from DIR (put it first)"
    )
    _add_episode_flags(parser, from_records=True)
    parser.add_argument(
        "--algos",
        nargs="+",
        metavar="ALGO",
        help="algorithms shown side by side, in this order, as in `eval --algos` (with --from: default every one "
        "the folder has for the episode, in the folder's order)",
    )
    parser.add_argument(
        "--from",
        dest="source",
        type=folder,
        default=None,
        metavar="DIR",
        help="replay the episodes an `eval --out DIR` run recorded (their seed and rules; checked against the "
        "records) instead of playing fresh ones; --suite, --map, --agents, --seed and the env flags, each optional, "
        "choose among them",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="FILE", help="FILE.html: the viewer")
    parser.add_argument(
        "--record-search",
        action="store_true",
        help="for MCTS agents, keep what the search saw at each decision (per agent: visits, values and prior "
        "of each action, tree or fill policy) and show it for the agent under the mouse",
    )
    add_env_flags(parser)
    for action in parser._actions:  # --seed: with --from, the records' when none is given
        if action.dest == "seed":
            action.default = None
            action.help = (
                "base seed: episode (map m, k agents) uses seed*1000000 + m*1000 + k (default 0); with --from, the "
                "eval run's --seed (default: the records', when they agree)"
            )


def _view_source(args: argparse.Namespace) -> Path | None:
    """The eval folder of `view DIR` or `view --from DIR` (both: the same folder), None for fresh episodes."""
    if args.folder is not None and args.source is not None and args.folder != args.source:
        raise UsageError(f"give the folder once: DIR {str(args.folder)!r} and --from {str(args.source)!r} differ")
    return args.source if args.source is not None else args.folder


def run_view(args: argparse.Namespace) -> int:
    from hybrid.eval.viewer import check_output, choose_episode, replay, trace_episode, write_viewer

    if args.out.suffix.lower() != ".html":
        raise UsageError(f"--out must end in .html, got {args.out.name!r}")
    source = _view_source(args)
    algos = list(dict.fromkeys(a.strip() for a in args.algos)) if args.algos else None
    if source is None and not algos:
        raise UsageError("give --algos (episodes played now) or --from DIR (episodes an eval run recorded)")
    if source is None and args.suite is None:
        raise UsageError("give --suite for the episodes --algos plays now (or --from DIR for an eval run's)")
    check_output(args.out)  # before any episode is played
    if source is not None:
        given = {"collision": args.collision, "on_target": args.on_target, "max_steps": args.max_steps}
        choice = choose_episode(
            source,
            suite=args.suite,
            map_index=args.map,
            agents=args.agents,
            seed=args.seed,
            algos=algos,
            rules={key: value for key, value in given.items() if value is not None},
        )
        traces = replay(choice, args.record_search)
        suite, map_index, k = choice.suite, choice.map, choice.agents
    else:
        scenario, env, map_index, k, seed = _fresh_episode(args)
        suite = args.suite
        traces = [trace_episode(scenario, label, env, seed, args.record_search) for label in algos or ()]
    path = write_viewer(traces, f"{suite} map {map_index}, {k} agents", args.out)
    for t in traces:
        m = t.metrics
        shown = lifelong_line(m) if t.lifelong else f"CSR {m['CSR']:g}, ISR {m['ISR']:.2f}, SoC {m['SoC']:g}"
        print(f"{t.label}: {shown}, {m['steps']:g} steps")
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB); open it in a browser")
    return 0


# --- suites, algos ------------------------------------------------------------------------------

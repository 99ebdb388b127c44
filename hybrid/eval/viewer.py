"""`mapf-hybrid view`: one self-contained HTML file that plays episodes side by side (docs/viewer.md).

An episode is traced as it is played (`trace_episode`: positions, on-grid flags and the joint action of
every step, each agent's arrival, the metrics), or replayed from an eval folder's records (`choose_episode`
picks the records of one episode, taking the suite, map, agents and seed from them when they are unambiguous;
`replay` plays them again with each record's seed and rules and checks it gives the record's metrics).
`viewer_html` writes the traces, the map and a small player (plain JavaScript on a canvas, no library, no
network) into one file that opens from disk: play/pause, step back and forward, a step slider, the speed,
keyboard shortcuts, trails of the last moves, goals marked with their agent's id (filled once reached),
per-agent status (moving, waiting, blocked by a collision, arrived) under the mouse, and the metrics of each
pane; all panes show the same step, in the order given, scaled to fit the window.

Every string the page shows (the title, labels, rules, record fields) is inserted as text, never as markup: the
data is JSON inside `<script type="application/json">` with `<`, `>`, `&`, U+2028 and U+2029 escaped, the page is
filled in one substitution pass, and the script builds the panes with `textContent` only.

For tests and scripts the page reads commands from its URL's fragment, `#do=key:ArrowRight,click:next,
step:12,hover:0.3.5,pixel:0.3.5.24.24` (hover: the mouse over row 3, column 5 of pane 0; pixel: the colour 24% across
and down that cell), run in order once it has loaded, and keeps its state in `<pre id="probe">` (JSON: the step, each
pane's positions at that step, the layout, the pixels read, the time to the first frame and to draw the last one,
any script errors).
"""

from __future__ import annotations

import html
import json
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from envs.settings import EnvSettings
from envs.suites import suite_instance
from hybrid.eval.agents import AlgorithmError, make_agent
from hybrid.eval.evaluate import (
    EPISODES_FILE,
    EvaluationError,
    episode_seed,
    load_named_suite,
    read_episode_lines,
    run_episode,
)
from hybrid.eval.lifelong import arrived_at, goals_at, is_lifelong
from hybrid.eval.records import repeated_records
from hybrid.eval.viewer_page import PAGE, SCRIPT

MOVED, WAITED, BLOCKED, ARRIVED, GONE = 0, 1, 2, 3, 4
STATUS_NAMES = ("moving", "waiting", "blocked", "arrived", "gone")
MAX_AGENT_STEPS = 4_000_000  # agents x steps of one pane: about 70 MiB of page; a longer episode is refused
# (a lifelong pane's goal changes add at most 4 numbers per agent-step, one arrival each: far fewer in practice)
CLASSIC_SHOWN = ("CSR", "ISR", "EL", "makespan", "SoC", "steps")  # the metrics each pane shows
LIFELONG_SHOWN = ("avg_throughput", "arrivals", "goals_per_agent", "throughput", "steps")


@dataclass(frozen=True)
class EpisodeTrace:
    """One played episode, step by step: what the viewer shows."""

    label: str  # the pane's title (the algorithm spec)
    free: np.ndarray  # (rows, cols) bool
    goals: np.ndarray  # (n, 2)
    positions: np.ndarray  # (T + 1, n, 2): the starts, then after each step
    active: np.ndarray  # (T + 1, n) bool: on the grid
    actions: np.ndarray  # (T, n): the joint action of each step
    arrival: np.ndarray  # (n,): the env's arrival steps at the end (on its goal from then on, or left), -1 never
    metrics: Mapping[str, float]
    seed: int
    settings: EnvSettings
    searches: tuple[dict[str, Any] | None, ...] = ()  # per decision, `search_record`'s dict (record_search)
    goal_changes: Mapping[str, list[int]] | None = None  # lifelong: the record's goal changes (hybrid.eval.lifelong)

    @property
    def lifelong(self) -> bool:
        return self.goal_changes is not None

    def goals_at_steps(self) -> np.ndarray:
        """(T + 1, n, 2): each agent's goal at every step (its one goal outside lifelong MAPF)."""
        steps = len(self.positions) - 1
        if self.goal_changes is None:
            return np.broadcast_to(self.goals, (steps + 1, *self.goals.shape))
        return goals_at(self.goal_changes, len(self.goals), steps)

    def status(self) -> np.ndarray:
        """(T, n): what each agent did at each step (MOVED, WAITED, BLOCKED, ARRIVED, GONE); in lifelong MAPF
        ARRIVED is reaching a goal at that step (and drawing the next)."""
        steps = len(self.actions)
        out = np.full((steps, len(self.goals)), MOVED, dtype=np.int64)
        moved = np.any(self.positions[1:] != self.positions[:-1], axis=2)
        on_goal = np.all(self.positions[1:] == self.goals[None], axis=2)
        out[(~moved) & (self.actions == 0)] = WAITED
        out[(~moved) & (self.actions != 0)] = BLOCKED
        if self.goal_changes is not None:
            out[arrived_at(self.goal_changes, len(self.goals), steps)[1:]] = ARRIVED
        else:
            out[on_goal & ~moved] = ARRIVED
        out[~self.active[:-1]] = GONE
        return out


class StepLimitReached(EvaluationError):
    """An episode went on past the steps it may take here (a replay past its record's, a page too large)."""


class _Recorder:
    """Wraps an agent and keeps the joint action of each `act` (and, with `record_search`, what an MCTS agent's
    search saw: `search_record`); the env's state after each step via `observe`, stopping the episode with
    `StepLimitReached` once it passes `limit` steps."""

    def __init__(self, agent: Any, record_search: bool = False, limit: int | None = None):
        self.agent = agent
        self.record_search = record_search
        self.limit = limit
        self.actions: list[np.ndarray] = []
        self.positions: list[np.ndarray] = []
        self.active: list[np.ndarray] = []
        self.searches: list[dict[str, Any] | None] = []
        self.arrival = np.zeros(0, dtype=np.int64)

    def act(self, observation: Any) -> np.ndarray:
        actions = np.asarray(self.agent.act(observation), dtype=np.int64)
        self.actions.append(actions.copy())
        if self.record_search:
            self.searches.append(search_record(getattr(self.agent, "last_result", None)))
        return actions

    def reset(self) -> None:
        self.agent.reset()

    def observe(self, env: Any) -> None:
        if self.limit is not None and len(self.positions) > self.limit:
            raise StepLimitReached(f"the episode went on past {self.limit} steps")
        state = env.get_state()
        self.positions.append(np.array(state.positions, dtype=np.int64))
        self.active.append(np.array(state.active, dtype=bool))
        self.arrival = np.array(state.arrival, dtype=np.int64)  # the env's own bookkeeping, as of this step


def search_record(result: Any) -> dict[str, Any] | None:
    """What one decision's search saw, per agent (a `hybrid.SearchResult`; None for agents without a search):
    visits and mean values of its five actions, the root prior, whether the tree decided its action."""
    if result is None:
        return None
    values = result.action_values()
    prior = result.root_prior()
    return {
        "visits": result.visit_counts.tolist(),
        "values": [[None if np.isnan(v) else round(float(v), 4) for v in row] for row in values],
        "prior": None if prior is None else np.round(prior, 4).tolist(),
        "decided": result.decided.astype(int).tolist(),
        "kept_default": bool(result.kept_default),
        "iterations": int(result.iterations),
    }


def trace_episode(
    scenario: Any, label: str, settings: EnvSettings, seed: int, record_search: bool = False, limit: int | None = None
) -> EpisodeTrace:
    """Play `scenario` with algorithm `label` (a `mapf-hybrid eval --algos` spec) under `settings`, as `eval`
    plays it with episode seed `seed`, and keep every step; with `record_search`, also what an MCTS agent's
    search saw at each decision (`EpisodeTrace.searches`). Off, nothing is recorded or computed.

    An episode longer than a page can hold (`MAX_AGENT_STEPS`), or than `limit` steps, stops with
    `StepLimitReached`, so a huge --max-steps or a hostile record cannot fill the memory."""
    most = max(1, MAX_AGENT_STEPS // max(1, scenario.num_agents))
    capped = limit is None and settings.max_episode_steps > most
    recorder = _Recorder(make_agent(label, seed=seed, settings=settings), record_search, most if capped else limit)
    try:
        outcome = run_episode(scenario, recorder, settings, seed, observer=recorder.observe)
    except StepLimitReached:
        if not capped:
            raise
        raise StepLimitReached(
            f"{label}: the episode went on past {most} steps with {scenario.num_agents} agents, more than a page "
            f"can show ({MAX_AGENT_STEPS:,} agent-steps); use a smaller --max-steps"
        ) from None
    n = scenario.num_agents
    positions = np.stack(recorder.positions) if recorder.positions else np.zeros((1, n, 2), dtype=np.int64)
    active = np.stack(recorder.active)
    actions = np.stack(recorder.actions) if recorder.actions else np.zeros((0, n), dtype=np.int64)
    goals = np.asarray(scenario.goals, dtype=np.int64)
    return EpisodeTrace(
        label=label,
        free=np.asarray(scenario.grid.free, dtype=bool),
        goals=goals,
        positions=positions,
        active=active,
        actions=actions,
        arrival=recorder.arrival,
        metrics=dict(outcome.metrics),
        seed=int(seed),
        settings=settings,
        searches=tuple(recorder.searches),
        goal_changes=outcome.goal_changes,
    )


# --- episodes an eval folder recorded ----------------------------------------------------------------

Line = tuple[int, dict[str, Any]]  # (line number, record) of an episodes.jsonl
CHOICE_FIELDS = ("suite", "map", "agents", "seed")  # what names one episode: the flags --suite, --map, ...


@dataclass(frozen=True)
class EpisodeChoice:
    """The records of one episode of an eval folder (suite, map, agents, base seed), one per algorithm, in order."""

    path: Path
    suite: str
    map: int
    agents: int
    seed: int  # the base seed, `eval --seed`: the records' episode seed is episode_seed(seed, map, agents)
    lines: tuple[Line, ...]

    @property
    def episode_seed(self) -> int:
        return episode_seed(self.seed, self.map, self.agents)


def _base_seed(record: Mapping[str, Any]) -> int | None:
    """The `eval --seed` B whose episode_seed(B, map, agents) is the record's seed, None if there is none."""
    base, rest = divmod(record["seed"] - record["map"] * 1_000 - record["agents"], 1_000_000)
    try:
        return base if rest == 0 and episode_seed(base, record["map"], record["agents"]) == record["seed"] else None
    except EvaluationError:
        return None


def _values(lines: Sequence[Line], field: str) -> list[Any]:
    """The distinct values of `field` among the records, in order."""
    return sorted({_field(record, field) for _, record in lines})


def _field(record: Mapping[str, Any], field: str) -> Any:
    return _base_seed(record) if field == "seed" else record[field]


def _listed(values: Sequence[Any], most: int = 8) -> str:
    """ "a, b, c" for a few values; the first and last ones and a count for many (one short line either way)."""
    shown = [repr(v) if isinstance(v, str) else str(v) for v in values]
    if len(shown) > most:
        shown = [*shown[: most - 2], "...", *shown[-1:], f"({len(values)} in all)"]
    return ", ".join(shown)


def episode_log(folder: str | Path) -> Path:
    """The episodes.jsonl (or the gzipped episodes.jsonl.gz kept under archive/) of an `eval --out` folder."""
    folder = Path(folder)
    for path in (folder / EPISODES_FILE, folder / f"{EPISODES_FILE}.gz"):
        if path.is_file():
            return path
    raise EvaluationError(f"{folder / EPISODES_FILE} does not exist: --from needs a folder written by mapf-hybrid eval")


def choose_episode(
    folder: str | Path,
    *,
    suite: str | None = None,
    map_index: int | None = None,
    agents: int | None = None,
    seed: int | None = None,
    algos: Sequence[str] | None = None,
    rules: Mapping[str, Any] | None = None,
) -> EpisodeChoice:
    """The records of `folder` of one episode, one per algorithm (`algos`, in that order; default every one there,
    in the file's order). Each of suite, map, agents and (base) seed given narrows the records, as do `rules`
    ({"collision": ..., "on_target": ..., "max_steps": ...}, those given); one not given is taken from the records
    when they agree. An EvaluationError, in one line, when a record is broken or repeated, when nothing matches
    (listing what the folder has), or when the records hold several episodes (listing the choices)."""
    path = episode_log(folder)
    lines = read_episode_lines(path)
    if not lines:
        raise EvaluationError(f"{path} holds no episode record")
    chosen: list[str] = []  # what narrowed the records so far, for the messages
    given = {"suite": suite, "map": map_index, "agents": agents, "seed": seed, **(rules or {})}
    for field, value in given.items():
        if field == "seed":
            _check_seeds(lines, path)
        if value is not None:
            lines = _narrow(lines, path, field, value, chosen)
            chosen.append(f"{field} {value!r}")
    several = [f for f in CHOICE_FIELDS if len(_values(lines, f)) > 1]
    if several:
        raise EvaluationError(
            f"{path} holds more than one episode: choose "
            + "; ".join(f"--{f} ({_listed(_values(lines, f))})" for f in several)
        )
    repeated = repeated_records(lines)
    if repeated:
        lineno, why = repeated[0]
        raise EvaluationError(f"{path}:{lineno}: {why}; remove one of them")
    if algos is not None:
        by_algo = {record["algo"]: (lineno, record) for lineno, record in lines}
        missing = [a for a in algos if a not in by_algo]
        if missing:
            raise EvaluationError(
                f"{path} has no episode of {_listed(missing)} with {', '.join(f'{f} {_field(lines[0][1], f)!r}' for f in CHOICE_FIELDS)}; "
                f"it has {_listed(list(by_algo))}"
            )
        lines = [by_algo[a] for a in dict.fromkeys(algos)]
    first = lines[0][1]
    return EpisodeChoice(path, first["suite"], first["map"], first["agents"], _field(first, "seed"), tuple(lines))


def _check_seeds(lines: Sequence[Line], path: Path) -> None:
    for lineno, record in lines:
        if _base_seed(record) is None:
            raise EvaluationError(
                f"{path}:{lineno}: seed {record['seed']} is not one eval gives map {record['map']} with "
                f"{record['agents']} agents (B*1000000 + map*1000 + agents); fix or remove the line"
            )


def _narrow(lines: Sequence[Line], path: Path, field: str, value: Any, chosen: Sequence[str]) -> list[Line]:
    """The records whose `field` is `value`; none: an error listing the values the records (of `chosen`) have."""
    kept = [(lineno, record) for lineno, record in lines if _field(record, field) == value]
    if not kept:
        among = f" with {', '.join(chosen)}" if chosen else ""
        raise EvaluationError(
            f"{path} has no episode of {field} {value!r}{among}; it has {field} {_listed(_values(lines, field))}"
        )
    return kept


def replay(choice: EpisodeChoice, record_search: bool = False) -> list[EpisodeTrace]:
    """The chosen records played again, each with its seed and rules, in order; an EvaluationError naming the
    record's line when a replay does not give its metrics (other code, or a nondeterministic agent), runs past
    its steps, or names an algorithm, map or agent count this code does not have."""
    scenarios = load_named_suite(choice.suite, folder=choice.path.parent)  # a user-file suite: the folder keeps it
    where = f"{choice.path}:{choice.lines[0][0]}"
    if choice.map >= len(scenarios):
        raise EvaluationError(f"{where}: map {choice.map} is out of range: suite {choice.suite!r} has {len(scenarios)}")
    most = scenarios[choice.map].num_agents
    if choice.agents > most:
        raise EvaluationError(f"{where}: {choice.agents} agents is out of range: map {choice.map} has {most}")
    scenario = suite_instance(scenarios, choice.map, choice.agents)
    return [_replay_one(choice, scenario, lineno, record, record_search) for lineno, record in choice.lines]


def _replay_one(
    choice: EpisodeChoice, scenario: Any, lineno: int, record: Mapping[str, Any], record_search: bool
) -> EpisodeTrace:
    where = f"{choice.path}:{lineno}"
    if record["steps"] * choice.agents > MAX_AGENT_STEPS:
        raise EvaluationError(
            f"{where}: {record['steps']} steps with {choice.agents} agents is more than a page can show "
            f"({MAX_AGENT_STEPS:,} agent-steps)"
        )
    settings = EnvSettings(collision=record["collision"], on_target=record["on_target"],
                           max_episode_steps=record["max_steps"])  # fmt: skip
    other_code = (
        f"the record was made by other code (version {record.get('version')!r}) or the agent is not deterministic"
    )
    try:
        trace = trace_episode(scenario, record["algo"], settings, record["seed"], record_search, limit=record["steps"])
    except AlgorithmError as exc:
        raise EvaluationError(f"{where}: {exc}") from None
    except StepLimitReached:
        raise EvaluationError(
            f"{where}: replaying {record['algo']!r} goes on past the record's {record['steps']} steps: {other_code}"
        ) from None
    lifelong = is_lifelong(record["on_target"])
    for key in ("avg_throughput", "arrivals", "steps") if lifelong else ("CSR", "ISR", "SoC", "makespan", "steps"):
        if float(trace.metrics[key]) != float(record[key]):
            raise EvaluationError(
                f"{where}: replaying {record['algo']!r} gives {key} {trace.metrics[key]:g} where the record has "
                f"{record[key]:g}: {other_code}"
            )
    if lifelong and trace.goal_changes != record["goal_changes"]:
        raise EvaluationError(
            f"{where}: replaying {record['algo']!r} gives other goal changes than the record's: {other_code}"
        )
    return trace


def traces_from_eval(folder: str | Path, record_search: bool = False, **narrow: Any) -> list[EpisodeTrace]:
    """`replay(choose_episode(folder, **narrow))`: the recorded episodes, played again and checked."""
    return replay(choose_episode(folder, **narrow), record_search)


# --- the page ----------------------------------------------------------------------------------------


def viewer_data(traces: Sequence[EpisodeTrace], title: str) -> dict[str, Any]:
    """The JSON the page plays: the map (one string per row, '#' blocked), and per pane its steps."""
    if not traces:
        raise EvaluationError("nothing to view: no episode")
    free = traces[0].free
    for trace in traces[1:]:
        if (
            trace.free.shape != free.shape
            or not np.array_equal(trace.free, free)
            or len(trace.goals) != len(traces[0].goals)
        ):
            raise EvaluationError("side-by-side panes must show the same map and agents")
    if len({trace.lifelong for trace in traces}) > 1:
        raise EvaluationError("side-by-side panes must all be lifelong MAPF (on_target 'restart') or none")
    lifelong = traces[0].lifelong
    shown = LIFELONG_SHOWN if lifelong else CLASSIC_SHOWN
    panes = []
    for trace in traces:
        panes.append(
            {
                "label": trace.label,
                "seed": trace.seed,
                "rules": f"{trace.settings.collision}, on_target={trace.settings.on_target}, "
                f"{trace.settings.max_episode_steps} steps",
                "positions": trace.positions.reshape(len(trace.positions), -1).tolist(),
                "active": trace.active.astype(int).tolist(),
                "status": trace.status().tolist(),
                "arrival": trace.arrival.tolist(),
                "metrics": {k: float(trace.metrics[k]) for k in shown},
                "searches": list(trace.searches) if any(x is not None for x in trace.searches) else None,
                "goal_changes": dict(trace.goal_changes) if trace.goal_changes is not None else None,
            }
        )
    return {
        "title": title,
        "lifelong": lifelong,
        "rows": int(free.shape[0]),
        "cols": int(free.shape[1]),
        "map": ["".join("." if cell else "#" for cell in row) for row in free],
        "goals": traces[0].goals.reshape(-1).tolist(),
        "status_names": list(STATUS_NAMES),
        "panes": panes,
    }


_JSON_ESCAPES = {"<": "\\u003c", ">": "\\u003e", "&": "\\u0026", "\u2028": "\\u2028", "\u2029": "\\u2029"}


def script_json(data: Any) -> str:
    """`data` as JSON that is safe inside a `<script>` element: no `<`, `>` or `&` (so no `</script>` or `<!--`),
    no U+2028/U+2029; JSON.parse gives `data` back. Only strings can hold these characters, where `\\uXXXX` is
    the same character."""
    text = json.dumps(data, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    return re.sub("[<>&\u2028\u2029]", lambda m: _JSON_ESCAPES[m.group()], text)


def _fill(template: str, parts: Mapping[str, str]) -> str:
    """`template` with each `__NAME__` replaced by `parts[NAME]` in one pass: a part is never searched again, so a
    title holding `__DATA__` stays text."""
    return re.sub("__(" + "|".join(map(re.escape, parts)) + ")__", lambda m: parts[m.group(1)], template)


def viewer_html(traces: Sequence[EpisodeTrace], title: str) -> str:
    """The self-contained page (HTML, CSS, script and data inline) for `traces`, shown side by side."""
    data = script_json(viewer_data(traces, title))
    return _fill(PAGE, {"TITLE": html.escape(title), "SCRIPT": SCRIPT, "DATA": data})


def write_viewer(traces: Sequence[EpisodeTrace], title: str, out: str | Path) -> Path:
    """Write the page to `out` (its folder made if missing); an unwritable place is a one-line EvaluationError."""
    page = viewer_html(traces, title)
    return write_output(Path(out), lambda path: path.write_text(page, encoding="utf-8", errors="replace"))


def check_output(path: Path) -> None:
    """Refuse, in one line and before any work, an output file that cannot be written: a folder, a missing folder
    under a file, a read-only place."""
    if path.is_dir():
        raise EvaluationError(f"--out {path} is a folder; give a file name")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise EvaluationError(f"--out {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise EvaluationError(f"--out {path}: cannot write there (no permission, or a read-only place)")


def write_output(path: Path, write: Callable[[Path], object]) -> Path:
    """`write(path)` after making its folder, with any OSError as a one-line EvaluationError."""
    check_output(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write(path)
    except OSError as exc:
        raise EvaluationError(f"--out {path}: cannot write it ({type(exc).__name__}: {exc.strerror or exc})") from None
    return path

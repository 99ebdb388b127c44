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
from hybrid.eval.records import repeated_records

MOVED, WAITED, BLOCKED, ARRIVED, GONE = 0, 1, 2, 3, 4
STATUS_NAMES = ("moving", "waiting", "blocked", "arrived", "gone")
MAX_AGENT_STEPS = 4_000_000  # agents x steps of one pane: about 70 MiB of page; a longer episode is refused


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

    def status(self) -> np.ndarray:
        """(T, n): what each agent did at each step (MOVED, WAITED, BLOCKED, ARRIVED, GONE)."""
        steps = len(self.actions)
        out = np.full((steps, len(self.goals)), MOVED, dtype=np.int64)
        moved = np.any(self.positions[1:] != self.positions[:-1], axis=2)
        on_goal = np.all(self.positions[1:] == self.goals[None], axis=2)
        out[(~moved) & (self.actions == 0)] = WAITED
        out[(~moved) & (self.actions != 0)] = BLOCKED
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
    for key in ("CSR", "ISR", "SoC", "makespan", "steps"):
        if float(trace.metrics[key]) != float(record[key]):
            raise EvaluationError(
                f"{where}: replaying {record['algo']!r} gives {key} {trace.metrics[key]:g} where the record has "
                f"{record[key]:g}: {other_code}"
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
                "metrics": {k: float(trace.metrics[k]) for k in ("CSR", "ISR", "EL", "makespan", "SoC", "steps")},
                "searches": list(trace.searches) if any(x is not None for x in trace.searches) else None,
            }
        )
    return {
        "title": title,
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
    return _fill(_PAGE, {"TITLE": html.escape(title), "SCRIPT": _SCRIPT, "DATA": data})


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


_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>__TITLE__</title>
<style>
body { font: 14px system-ui, sans-serif; margin: 12px; background: #fafafa; color: #222; }
h1 { font-size: 16px; margin: 0 0 6px; overflow-wrap: anywhere; }
#controls { display: flex; gap: 8px; align-items: center; flex-wrap: wrap; margin-bottom: 6px; }
#controls button { min-width: 34px; }
#slider { width: 320px; }
#legend { display: flex; flex-wrap: wrap; gap: 4px 14px; align-items: center; font-size: 12px; margin-bottom: 8px; }
#legend span { display: inline-flex; align-items: center; gap: 4px; }
#panes { display: grid; gap: 12px; justify-content: start; align-items: start; }
.pane { background: #fff; border: 1px solid #ddd; padding: 6px; }
.pane h2 { font-size: 13px; margin: 0 0 2px; overflow-wrap: anywhere; }
.metrics { font-size: 11px; color: #444; margin: 2px 0; overflow-wrap: anywhere; }
.pane-step { white-space: nowrap; overflow: hidden; text-overflow: ellipsis; }
canvas { display: block; cursor: crosshair; }
#legend canvas { cursor: default; }
#tip { position: fixed; pointer-events: none; background: #222; color: #fff; font-size: 12px; padding: 4px 6px;
       border-radius: 3px; display: none; white-space: pre; }
#probe { display: none; }
</style></head>
<body>
<h1 id="title">__TITLE__</h1>
<div id="controls">
  <button id="back" title="step back (Left)">&#9664;</button>
  <button id="play" title="play / pause (Space)">&#9654;</button>
  <button id="next" title="step forward (Right)">&#9654;&#9654;</button>
  <input id="slider" type="range" min="0" value="0">
  <span>step <b id="step">0</b> / <span id="last">0</span></span>
  <label>speed <select id="speed"><option value="1">1</option><option value="2">2</option>
    <option value="4" selected>4</option><option value="8">8</option><option value="16">16</option></select> steps/s</label>
  <span style="color:#777">keys: Space play, Left/Right step, Home/End, +/- speed</span>
</div>
<div id="legend"></div>
<div id="panes"></div>
<div id="tip"></div>
<pre id="probe"></pre>
<script id="episode-data" type="application/json">__DATA__</script>
<script>__SCRIPT__</script>
</body></html>
"""

# The player. It inserts strings only with textContent (never innerHTML): the labels, rules and title are data.
_SCRIPT = r"""
"use strict";
const errors = [];
window.addEventListener("error", e => { errors.push(String(e.message)); });
const t0 = performance.now();
const D = JSON.parse(document.getElementById("episode-data").textContent);
const n = D.goals.length / 2, R = D.rows, C = D.cols;
const last = Math.max(...D.panes.map(p => p.positions.length - 1));
const TRAIL = 5, MIN_CELL = 3, READABLE_CELL = 8, MAX_CELL = 40, ID_CELL = 14, TEXT_WIDTH = 200, PAD = 14, GAP = 12, MARGIN = 12;
let cell = 20, columns = 1, step = 0, playing = false, timer = null, firstFrame = null;
const hue = i => (i * 137.508) % 360, lightness = i => 45 + (i % 3) * 8;
const colour = (i, l) => `hsl(${hue(i)}, 70%, ${l === undefined ? lightness(i) : l}%)`;
function ink(i) {  // the text colour that reads on agent i's disc: white, or near black on the light hues
  const h = hue(i) / 30, l = lightness(i) / 100, a = .7 * Math.min(l, 1 - l);
  const f = k => { const m = (k + h) % 12; return l - a * Math.max(-1, Math.min(m - 3, 9 - m, 1)); };
  return .2126 * f(0) + .7152 * f(8) + .0722 * f(4) > .55 ? "#222" : "#fff";
}
const el = (tag, cls, text) => { const e = document.createElement(tag); if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text; return e; };
const num = (x, d) => (typeof x === "number" ? x.toFixed(d) : String(x));

// --- the symbols: the panes and the legend draw with these same functions
function idText(ctx, i, cx, cy, s, fill) {
  if (s < ID_CELL) return;
  const digits = String(i).length;
  ctx.fillStyle = fill; ctx.font = `bold ${Math.floor(s * (digits > 2 ? .3 : digits > 1 ? .4 : .5))}px sans-serif`;
  ctx.textAlign = "center"; ctx.textBaseline = "middle"; ctx.fillText(String(i), cx, cy + 1);
}
function goalSymbol(ctx, x, y, s, i, reached) {  // a square in the agent's colour with its id; filled once reached
  const inset = s * .1, w = s - 2 * inset;
  if (reached) { ctx.fillStyle = colour(i); ctx.globalAlpha = .35; ctx.fillRect(x + inset, y + inset, w, w); ctx.globalAlpha = 1; }
  ctx.strokeStyle = colour(i); ctx.lineWidth = Math.max(1, s / 10); ctx.strokeRect(x + inset, y + inset, w, w);
  idText(ctx, i, x + s / 2, y + s / 2, s, colour(i, 30));
}
function agentSymbol(ctx, x, y, s, i, arrived, blocked) {  // a disc in its colour with its id; grey once arrived
  ctx.fillStyle = arrived ? "#bbb" : colour(i);
  ctx.beginPath(); ctx.arc(x + s / 2, y + s / 2, s * .42, 0, 2 * Math.PI); ctx.fill();
  if (blocked) { ctx.strokeStyle = "#e00"; ctx.lineWidth = Math.max(1.5, s / 7); ctx.stroke(); }
  idText(ctx, i, x + s / 2, y + s / 2, s, arrived ? "#333" : ink(i));
}
function trailSymbol(ctx, points, s, i) {  // points: [x, y] cell corners, oldest first
  ctx.strokeStyle = colour(i); ctx.globalAlpha = .45; ctx.lineWidth = Math.max(1, s / 6); ctx.beginPath();
  points.forEach(([x, y], k) => { if (k) ctx.lineTo(x + s / 2, y + s / 2); else ctx.moveTo(x + s / 2, y + s / 2); });
  ctx.stroke(); ctx.globalAlpha = 1;
}
const LEGEND = [
  ["agent (its id)", 1, (ctx, s) => agentSymbol(ctx, 0, 0, s, 3, false, false)],
  ["its goal", 1, (ctx, s) => goalSymbol(ctx, 0, 0, s, 3, false)],
  ["goal reached", 1, (ctx, s) => goalSymbol(ctx, 0, 0, s, 3, true)],
  ["its last moves", 3, (ctx, s) => { trailSymbol(ctx, [[0, 0], [s, 0], [2 * s, 0]], s, 3); agentSymbol(ctx, 2 * s, 0, s, 3, false, false); }],
  ["blocked by a collision", 1, (ctx, s) => agentSymbol(ctx, 0, 0, s, 3, false, true)],
  ["arrived, staying on its goal", 1, (ctx, s) => { goalSymbol(ctx, 0, 0, s, 3, true); agentSymbol(ctx, 0, 0, s, 3, true, false); }],
];
const legend = document.getElementById("legend");
for (const [text, width, draw] of LEGEND) {
  const item = el("span"), canvas = el("canvas"), s = 20;
  canvas.width = width * s; canvas.height = s; draw(canvas.getContext("2d"), s);
  item.append(canvas, el("span", "", text)); legend.appendChild(item);
}

// --- the panes, in the order given
const panesDiv = document.getElementById("panes");
const panes = D.panes.map((p, k) => {
  const div = el("div", "pane"), m = p.metrics;
  const title = el("h2", "pane-title", p.label);
  const metrics = el("div", "metrics", `CSR ${num(m.CSR, 0)} \u00b7 ISR ${num(m.ISR, 3)} \u00b7 EL ${num(m.EL, 2)} \u00b7 ` +
    `makespan ${m.makespan} \u00b7 SoC ${m.SoC} \u00b7 ${m.steps} steps`);
  const rules = el("div", "metrics", `seed ${p.seed}; ${p.rules}`);
  const label = el("div", "metrics pane-step", "step 0");
  const canvas = el("canvas"); canvas.dataset.pane = k;
  div.append(title, metrics, rules, label, canvas); panesDiv.appendChild(div);
  canvas.addEventListener("mousemove", ev => hover(ev, k));
  canvas.addEventListener("mouseleave", () => { document.getElementById("tip").style.display = "none"; });
  return { data: p, div, title, canvas, ctx: canvas.getContext("2d"), label };
});

// --- the layout: the largest cell at which every pane fits the window; below MIN_CELL the page scrolls
function place(c, k) {
  cell = c; columns = k; panesDiv.style.gridTemplateColumns = `repeat(${k}, max-content)`;
  for (const pane of panes) {
    pane.canvas.width = C * c; pane.canvas.height = R * c; pane.div.style.width = Math.max(C * c, TEXT_WIDTH) + "px";
  }
}
function fits() {
  const d = document.documentElement;
  return d.scrollWidth <= d.clientWidth && d.scrollHeight <= d.clientHeight;
}
const clamp = c => Math.max(MIN_CELL, Math.min(MAX_CELL, c));
function fit() {
  const W = document.documentElement.clientWidth, H = document.documentElement.clientHeight;
  const options = [];  // per number of columns: the largest cell by the width, and by the height
  for (let k = 1; k <= panes.length; k++) {
    if (k > 1 && k * (TEXT_WIDTH + PAD) + (k - 1) * GAP > W - 2 * MARGIN) break;
    place(MIN_CELL, k);
    const top = panesDiv.getBoundingClientRect().top + window.scrollY;
    const chrome = Math.max(...panes.map(p => p.div.offsetHeight)) - R * MIN_CELL;  // title, metrics, padding
    const byHeight = rows => Math.floor(((H - top - MARGIN - (rows - 1) * GAP) / rows - chrome) / R);
    const byWidth = Math.floor(((W - 2 * MARGIN - (k - 1) * GAP) / k - PAD) / C);
    options.push({ k, byWidth, all: clamp(Math.min(byWidth, byHeight(Math.ceil(panes.length / k)))), row: byHeight(1) });
  }
  const best = options.reduce((a, b) => (b.all > a.all ? b : a));
  if (best.all >= READABLE_CELL || options.length === 1) {  // every pane at once: the largest cell that fits
    let c = best.all;
    place(c, best.k);
    while (c < MAX_CELL && fits()) place(++c, best.k);  // the estimate is cautious: grow while it fits
    while (c > MIN_CELL && !fits()) place(--c, best.k);
    return;
  }
  // too many to see at once at a readable size: as many readable panes a row as fit, the page scrolls down
  const wide = options.filter(o => o.byWidth >= Math.min(READABLE_CELL, options[0].byWidth)).pop();
  let c = clamp(Math.min(wide.byWidth, wide.row));
  place(c, wide.k);
  while (c > MIN_CELL && document.documentElement.scrollWidth > W) place(--c, wide.k);
}

const at = (p, t) => Math.min(t, p.positions.length - 1);
function drawPane(pane) {
  const p = pane.data, ctx = pane.ctx, t = at(p, step), s = cell;
  ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, C * s, R * s);
  ctx.fillStyle = "#333";
  for (let r = 0; r < R; r++) for (let c = 0; c < C; c++) if (D.map[r][c] === "#") ctx.fillRect(c * s, r * s, s, s);
  if (s >= 8) { ctx.strokeStyle = "#eee"; ctx.lineWidth = 1;
    for (let r = 0; r <= R; r++) { ctx.beginPath(); ctx.moveTo(0, r * s + .5); ctx.lineTo(C * s, r * s + .5); ctx.stroke(); }
    for (let c = 0; c <= C; c++) { ctx.beginPath(); ctx.moveTo(c * s + .5, 0); ctx.lineTo(c * s + .5, R * s); ctx.stroke(); } }
  const pos = p.positions[t], active = p.active[t];
  const arrived = i => p.arrival[i] >= 0 && p.arrival[i] <= t;
  for (let i = 0; i < n; i++) goalSymbol(ctx, D.goals[2 * i + 1] * s, D.goals[2 * i] * s, s, i, arrived(i));
  for (let i = 0; i < n; i++) {
    if (!active[i]) continue;
    const points = [];
    for (let u = Math.max(0, t - TRAIL); u <= t; u++) points.push([p.positions[u][2 * i + 1] * s, p.positions[u][2 * i] * s]);
    trailSymbol(ctx, points, s, i);
  }
  for (let i = 0; i < n; i++) {
    if (!active[i]) continue;
    agentSymbol(ctx, pos[2 * i + 1] * s, pos[2 * i] * s, s, i, arrived(i), t > 0 && p.status[t - 1][i] === 2);
  }
  let on = 0;
  for (let i = 0; i < n; i++) if (arrived(i)) on++;
  pane.label.textContent = `step ${t}${t < step ? " (episode over)" : ""}: ${on} of ${n} arrived`;
}
let frameMs = 0;
const pixels = [];  // what `pixel:` commands read
function layout() {
  const box = e => { const b = e.getBoundingClientRect();
    return [Math.round(b.left + window.scrollX), Math.round(b.top + window.scrollY), Math.round(b.width), Math.round(b.height)]; };
  const d = document.documentElement;
  return { cell, columns, view: [d.clientWidth, d.clientHeight], page: [d.scrollWidth, d.scrollHeight],
           panes: panes.map(p => box(p.div)), canvases: panes.map(p => box(p.canvas)) };
}
function render() {
  const begin = performance.now();
  for (const pane of panes) drawPane(pane);
  frameMs = performance.now() - begin;
  document.getElementById("step").textContent = step;
  document.getElementById("slider").value = step;
  if (firstFrame === null) firstFrame = performance.now() - t0;
  document.getElementById("probe").textContent = JSON.stringify({
    step, last, firstFrameMs: firstFrame, frameMs, errors, playing, layout: layout(), pixels,
    titles: panes.map(p => p.title.textContent),
    panes: panes.map(p => ({ label: p.data.label, step: at(p.data, step), positions: p.data.positions[at(p.data, step)] })) });
}
function go(t) { step = Math.max(0, Math.min(last, t)); render(); }
function setPlaying(on) {
  playing = on && step < last; document.getElementById("play").textContent = playing ? "\u275a\u275a" : "\u25b6";
  clearInterval(timer);
  if (playing) timer = setInterval(() => { if (step >= last) setPlaying(false); else go(step + 1); },
                                   1000 / Number(document.getElementById("speed").value));
  render();
}
function hover(ev, k) {
  const p = panes[k].data, t = at(p, step), rect = ev.target.getBoundingClientRect();
  const c = Math.floor((ev.clientX - rect.left) / cell), r = Math.floor((ev.clientY - rect.top) / cell);
  const tip = document.getElementById("tip"), pos = p.positions[t];
  let lines = [];
  for (let i = 0; i < n; i++) {
    const here = p.active[t][i] && pos[2 * i] === r && pos[2 * i + 1] === c;
    const goal = D.goals[2 * i] === r && D.goals[2 * i + 1] === c;
    if (!here && !goal) continue;
    const st = t > 0 ? D.status_names[p.status[t - 1][i]] : "start";
    lines.push(`agent ${i}${here ? "" : " (its goal)"}: ${st}; goal (${D.goals[2 * i]}, ${D.goals[2 * i + 1]}); ` +
               (p.arrival[i] >= 0 ? `arrived at step ${p.arrival[i]}` : "never arrived"));
    if (here && p.searches && t < p.searches.length && p.searches[t]) lines.push(searchLines(p.searches[t], i));
  }
  if (!lines.length) { tip.style.display = "none"; return; }
  tip.textContent = `(${r}, ${c})\n` + lines.join("\n");
  tip.style.left = (ev.clientX + 12) + "px"; tip.style.top = (ev.clientY + 12) + "px"; tip.style.display = "block";
}
const ACTIONS = ["wait", "up", "down", "left", "right"];
function searchLines(s, i) {  // the decision at this step, for agent i: what the tree saw at its level
  const head = `  search (${s.iterations} iterations): ` + (s.kept_default ? "kept the fill policy's joint action (check)"
    : s.decided[i] ? "tree chose its action" : "fill policy chose its action");
  const rows = ACTIONS.map((name, a) => `  ${name.padEnd(5)} visits ${String(s.visits[i][a]).padStart(5)}` +
    `  value ${s.values[i][a] === null ? "   -  " : s.values[i][a].toFixed(3).padStart(6)}` +
    (s.prior ? `  prior ${s.prior[i][a].toFixed(2)}` : ""));
  return [head, ...rows].join("\n");
}
function key(name) {
  if (name === " " || name === "Space") setPlaying(!playing);
  else if (name === "ArrowRight") { setPlaying(false); go(step + 1); }
  else if (name === "ArrowLeft") { setPlaying(false); go(step - 1); }
  else if (name === "Home") go(0);
  else if (name === "End") go(last);
  else if (name === "+" || name === "-") {
    const s = document.getElementById("speed"), i = s.selectedIndex + (name === "+" ? 1 : -1);
    s.selectedIndex = Math.max(0, Math.min(s.options.length - 1, i)); if (playing) setPlaying(true);
  }
}
document.addEventListener("keydown", ev => { key(ev.key === " " ? "Space" : ev.key); if (ev.key === " ") ev.preventDefault(); });
document.getElementById("back").onclick = () => key("ArrowLeft");
document.getElementById("next").onclick = () => key("ArrowRight");
document.getElementById("play").onclick = () => key("Space");
document.getElementById("speed").onchange = () => { if (playing) setPlaying(true); };
const slider = document.getElementById("slider");
slider.max = last; document.getElementById("last").textContent = last;
slider.oninput = () => { const t = Number(slider.value); setPlaying(false); go(t); };
window.addEventListener("resize", () => { fit(); render(); });
fit();
render();
const commands = new URLSearchParams(location.hash.slice(1)).get("do");
if (commands) for (const c of commands.split(",")) {  // for tests and scripts: key:NAME, click:ID, step:T
  const [what, arg] = c.split(":");
  if (what === "key") document.dispatchEvent(new KeyboardEvent("keydown", { key: arg === "Space" ? " " : arg }));
  else if (what === "click") document.getElementById(arg).click();
  else if (what === "step") { slider.value = arg; slider.dispatchEvent(new Event("input")); }
  else if (what === "hover") {  // hover:PANE.ROW.COL, the mouse over that cell
    const [k, r, c] = arg.split(".").map(Number), box = panes[k].canvas.getBoundingClientRect();
    panes[k].canvas.dispatchEvent(new MouseEvent("mousemove",
      { clientX: box.left + (c + .5) * cell, clientY: box.top + (r + .5) * cell }));
  }
  else if (what === "pixel") {  // pixel:PANE.ROW.COL.X.Y, the colour at X%, Y% across that cell (into the probe)
    const [k, r, c, x, y] = arg.split(".").map(Number);
    pixels.push(Array.from(panes[k].ctx.getImageData(Math.floor((c + x / 100) * cell), Math.floor((r + y / 100) * cell), 1, 1).data));
    render();
  }
}
"""

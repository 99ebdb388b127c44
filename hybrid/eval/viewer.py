"""`mapf-hybrid view`: one self-contained HTML file that plays episodes side by side (docs/viewer.md).

An episode is traced as it is played (`trace_episode`: positions, on-grid flags and the joint action of
every step, each agent's arrival, the metrics), or replayed from an eval folder's record (`traces_from_eval`:
the record's seed and rules, the replay checked to give the record's metrics). `viewer_html` writes the
traces, the map and a small player (plain JavaScript on a canvas, no library, no network) into one file
that opens from disk: play/pause, step back and forward, a step slider, the speed, keyboard shortcuts,
trails of the last moves, per-agent status (moving, waiting, blocked by a collision, arrived) under the
mouse, and the metrics of each pane; all panes show the same step.

For tests and scripts the page reads commands from its URL's fragment, `#do=key:ArrowRight,click:next,
step:12,hover:0.3.5` (the last: the mouse over row 3, column 5 of pane 0), run in order once it has loaded, and keeps its state in `<pre id="probe">` (JSON: the step,
each pane's positions at that step, the time to the first frame and to draw the last one, any script errors).
"""

from __future__ import annotations

import html
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from envs.settings import EnvSettings
from hybrid.eval.agents import make_agent
from hybrid.eval.evaluate import EvaluationError, read_episodes, run_episode

MOVED, WAITED, BLOCKED, ARRIVED, GONE = 0, 1, 2, 3, 4
STATUS_NAMES = ("moving", "waiting", "blocked", "arrived", "gone")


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


class _Recorder:
    """Wraps an agent and keeps the joint action of each `act` (and, with `record_search`, what an MCTS agent's
    search saw: `search_record`); the env's state after each step via `observe`."""

    def __init__(self, agent: Any, record_search: bool = False):
        self.agent = agent
        self.record_search = record_search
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
    scenario: Any, label: str, settings: EnvSettings, seed: int, record_search: bool = False
) -> EpisodeTrace:
    """Play `scenario` with algorithm `label` (a `mapf-hybrid eval --algos` spec) under `settings`, as `eval`
    plays it with episode seed `seed`, and keep every step; with `record_search`, also what an MCTS agent's
    search saw at each decision (`EpisodeTrace.searches`). Off, nothing is recorded or computed."""
    recorder = _Recorder(make_agent(label, seed=seed, settings=settings), record_search)
    outcome = run_episode(scenario, recorder, settings.env_kwargs(), seed, observer=recorder.observe)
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


def traces_from_eval(
    folder: str | Path,
    scenarios: Sequence[Any],
    suite_instance: Any,
    *,
    map_index: int,
    agents: int,
    algos: Sequence[str] | None = None,
    seed: int | None = None,
    record_search: bool = False,
) -> list[EpisodeTrace]:
    """The episodes of `folder/episodes.jsonl` on map `map_index` with `agents` agents (of `algos`, default all
    played there), replayed with each record's seed and rules; an `EvaluationError` if none matches or a replay
    does not give its record's metrics (another version of the code, or a nondeterministic agent)."""
    path = Path(folder) / "episodes.jsonl"
    if not path.is_file():
        raise EvaluationError(f"{path} does not exist: --from needs a folder written by mapf-hybrid eval")
    records = [
        r
        for r in read_episodes(path)
        if r["map"] == map_index
        and r["agents"] == agents
        and (algos is None or r["algo"] in algos)
        and (seed is None or r["seed"] == seed)
    ]
    if not records:
        raise EvaluationError(
            f"{path} has no episode of map {map_index} with {agents} agents"
            + (f" by {', '.join(algos)}" if algos else "")
        )
    order = {a: i for i, a in enumerate(algos)} if algos else {}
    records.sort(key=lambda r: (order.get(r["algo"], len(order)), r["algo"], r["seed"]))
    traces = []
    for record in records:
        settings = EnvSettings(collision=record["collision"], on_target=record["on_target"],
                               max_episode_steps=int(record["max_steps"]))  # fmt: skip
        scenario = suite_instance(scenarios, map_index, agents)
        trace = trace_episode(scenario, record["algo"], settings, int(record["seed"]), record_search)
        for key in ("CSR", "ISR", "SoC", "makespan", "steps"):
            if float(trace.metrics[key]) != float(record[key]):
                raise EvaluationError(
                    f"replaying {record['algo']!r} on map {map_index} ({agents} agents, seed {record['seed']}) gives "
                    f"{key} {trace.metrics[key]} where {path} has {record[key]}: the record was made by other code "
                    f"(version {record.get('version')}) or the agent is not deterministic"
                )
        traces.append(trace)
    return traces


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


def viewer_html(traces: Sequence[EpisodeTrace], title: str) -> str:
    """The self-contained page (HTML, CSS, script and data inline) for `traces`, shown side by side."""
    data = json.dumps(viewer_data(traces, title), separators=(",", ":"))
    data = data.replace("</", "<\\/")  # keep "</script>" out of the inline JSON
    return _PAGE.replace("__TITLE__", html.escape(title)).replace("__SCRIPT__", _SCRIPT).replace("__DATA__", data)


def write_viewer(traces: Sequence[EpisodeTrace], title: str, out: str | Path) -> Path:
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(viewer_html(traces, title), encoding="utf-8")
    return path


_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>__TITLE__</title>
<style>
body { font: 14px system-ui, sans-serif; margin: 12px; background: #fafafa; color: #222; }
h1 { font-size: 16px; margin: 0 0 8px; }
#controls { display: flex; gap: 8px; align-items: center; flex-wrap: wrap; margin-bottom: 10px; }
#controls button { min-width: 34px; }
#slider { width: 320px; }
#panes { display: flex; gap: 16px; flex-wrap: wrap; align-items: flex-start; }
.pane { background: #fff; border: 1px solid #ddd; padding: 8px; }
.pane h2 { font-size: 14px; margin: 0 0 4px; }
.metrics { font-size: 12px; color: #444; margin: 4px 0; }
canvas { display: block; image-rendering: pixelated; cursor: crosshair; }
#tip { position: fixed; pointer-events: none; background: #222; color: #fff; font-size: 12px; padding: 4px 6px;
       border-radius: 3px; display: none; white-space: pre; }
#legend span { display: inline-block; margin-right: 10px; font-size: 12px; }
#probe { display: none; }
</style></head>
<body>
<h1>__TITLE__</h1>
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
<div id="legend"><span>&#9632; agent (number = id)</span><span>&#9633; its goal</span>
  <span>thin line: last moves</span><span>red ring: blocked by a collision</span><span>grey: arrived</span></div>
<div id="panes"></div>
<div id="tip"></div>
<pre id="probe"></pre>
<script id="episode-data" type="application/json">__DATA__</script>
<script>__SCRIPT__</script>
</body></html>
"""

_SCRIPT = r"""
"use strict";
const errors = [];
window.addEventListener("error", e => { errors.push(String(e.message)); });
const t0 = performance.now();
const D = JSON.parse(document.getElementById("episode-data").textContent);
const n = D.goals.length / 2, R = D.rows, C = D.cols;
const last = Math.max(...D.panes.map(p => p.positions.length - 1));
const paneWidth = Math.max(320, Math.min(640, ((window.innerWidth || 1280) - 40) / D.panes.length - 30));
const cell = Math.max(3, Math.min(40, Math.floor(paneWidth / Math.max(R, C))));
const TRAIL = 5;
let step = 0, playing = false, timer = null, firstFrame = null;
const colour = i => `hsl(${(i * 137.508) % 360}, 70%, ${45 + (i % 3) * 8}%)`;
const panesDiv = document.getElementById("panes");
const panes = D.panes.map((p, k) => {
  const div = document.createElement("div"); div.className = "pane";
  const m = p.metrics;
  div.innerHTML = `<h2>${p.label}</h2><div class="metrics">CSR ${m.CSR} &middot; ISR ${m.ISR.toFixed(3)} &middot; ` +
    `EL ${m.EL.toFixed(2)} &middot; makespan ${m.makespan} &middot; SoC ${m.SoC} &middot; ${m.steps} steps<br>` +
    `seed ${p.seed}; ${p.rules}</div><div class="metrics pane-step"></div>`;
  const canvas = document.createElement("canvas");
  canvas.width = C * cell; canvas.height = R * cell; canvas.dataset.pane = k;
  div.appendChild(canvas); panesDiv.appendChild(div);
  canvas.addEventListener("mousemove", ev => hover(ev, k));
  canvas.addEventListener("mouseleave", () => { document.getElementById("tip").style.display = "none"; });
  return { data: p, canvas, ctx: canvas.getContext("2d"), label: div.querySelector(".pane-step") };
});
const at = (p, t) => Math.min(t, p.positions.length - 1);
function drawPane(pane) {
  const p = pane.data, ctx = pane.ctx, t = at(p, step);
  ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, C * cell, R * cell);
  ctx.fillStyle = "#333";
  for (let r = 0; r < R; r++) for (let c = 0; c < C; c++) if (D.map[r][c] === "#") ctx.fillRect(c * cell, r * cell, cell, cell);
  if (cell >= 8) { ctx.strokeStyle = "#eee"; ctx.lineWidth = 1;
    for (let r = 0; r <= R; r++) { ctx.beginPath(); ctx.moveTo(0, r * cell + .5); ctx.lineTo(C * cell, r * cell + .5); ctx.stroke(); }
    for (let c = 0; c <= C; c++) { ctx.beginPath(); ctx.moveTo(c * cell + .5, 0); ctx.lineTo(c * cell + .5, R * cell); ctx.stroke(); } }
  const pos = p.positions[t], active = p.active[t];
  for (let i = 0; i < n; i++) {  // goals: hollow squares in the agent's colour
    if (!active[i] && p.arrival[i] >= 0 && p.arrival[i] <= t) continue;
    ctx.strokeStyle = colour(i); ctx.lineWidth = Math.max(1, cell / 8);
    ctx.strokeRect(D.goals[2 * i + 1] * cell + cell * .2, D.goals[2 * i] * cell + cell * .2, cell * .6, cell * .6);
  }
  for (let i = 0; i < n; i++) {  // trails
    if (!active[i]) continue;
    ctx.strokeStyle = colour(i); ctx.globalAlpha = .45; ctx.lineWidth = Math.max(1, cell / 6); ctx.beginPath();
    for (let s = Math.max(0, t - TRAIL); s <= t; s++) {
      const q = p.positions[s], x = q[2 * i + 1] * cell + cell / 2, y = q[2 * i] * cell + cell / 2;
      if (s === Math.max(0, t - TRAIL)) ctx.moveTo(x, y); else ctx.lineTo(x, y);
    }
    ctx.stroke(); ctx.globalAlpha = 1;
  }
  for (let i = 0; i < n; i++) {
    if (!active[i]) continue;
    const x = pos[2 * i + 1] * cell, y = pos[2 * i] * cell;
    const arrived = p.arrival[i] >= 0 && p.arrival[i] <= t;
    ctx.fillStyle = arrived ? "#bbb" : colour(i);
    ctx.beginPath(); ctx.arc(x + cell / 2, y + cell / 2, cell * .42, 0, 2 * Math.PI); ctx.fill();
    if (t > 0 && p.status[t - 1][i] === 2) { ctx.strokeStyle = "#e00"; ctx.lineWidth = Math.max(1, cell / 8); ctx.stroke(); }
    if (cell >= 14) { ctx.fillStyle = "#fff"; ctx.font = `${Math.floor(cell * .45)}px sans-serif`;
      ctx.textAlign = "center"; ctx.textBaseline = "middle"; ctx.fillText(String(i), x + cell / 2, y + cell / 2 + 1); }
  }
  const on = p.arrival.filter(a => a >= 0 && a <= t).length;
  pane.label.textContent = `step ${t}${t < step ? " (episode over)" : ""}: ${on} of ${n} arrived`;
}
let frameMs = 0;
function render() {
  const begin = performance.now();
  for (const pane of panes) drawPane(pane);
  frameMs = performance.now() - begin;
  document.getElementById("step").textContent = step;
  document.getElementById("slider").value = step;
  if (firstFrame === null) firstFrame = performance.now() - t0;
  document.getElementById("probe").textContent = JSON.stringify({
    step, last, firstFrameMs: firstFrame, frameMs, errors, playing,
    panes: panes.map(p => ({ label: p.data.label, step: at(p.data, step), positions: p.data.positions[at(p.data, step)] })) });
}
function go(t) { step = Math.max(0, Math.min(last, t)); render(); }
function setPlaying(on) {
  playing = on && step < last; document.getElementById("play").innerHTML = playing ? "&#10074;&#10074;" : "&#9654;";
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
}
"""

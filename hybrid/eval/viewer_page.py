"""The page of `mapf-hybrid view` (`hybrid.eval.viewer.viewer_html` fills it): the HTML and CSS (`PAGE`, with
`__TITLE__`, `__DATA__` and `__SCRIPT__` filled in one pass) and the player script (`SCRIPT`: plain JavaScript on a
canvas, no library, no network). The script inserts every string with `textContent`, never as markup; in lifelong
MAPF (`D.lifelong`) it draws each agent's goal of the step from the pane's goal changes, a gold burst where an agent
reached its goal at that step, and the running count and rate of arrivals.
"""

PAGE = """<!doctype html>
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
SCRIPT = r"""
"use strict";
const errors = [];
window.addEventListener("error", e => { errors.push(String(e.message)); });
const t0 = performance.now();
const D = JSON.parse(document.getElementById("episode-data").textContent);
const n = D.goals.length / 2, R = D.rows, C = D.cols, L = !!D.lifelong;
// lifelong MAPF: a pane's goals over time from its goal changes (columns step, agent, row, col; sorted by step)
function goalTimeline(p) {
  const g = p.goal_changes, times = [], cells = [], total = new Array(p.positions.length).fill(0);
  for (let i = 0; i < n; i++) { times.push([]); cells.push([]); }
  for (let j = 0; j < g.step.length; j++) {
    times[g.agent[j]].push(g.step[j]); cells[g.agent[j]].push([g.row[j], g.col[j]]);
    if (g.step[j] > 0 && g.step[j] < total.length) total[g.step[j]]++;
  }
  for (let t = 1; t < total.length; t++) total[t] += total[t - 1];
  return { times, cells, total };
}
function lastAt(list, t) {  // the index of the last entry <= t (entry 0 is step 0)
  let lo = 0, hi = list.length - 1;
  while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (list[mid] <= t) lo = mid; else hi = mid - 1; }
  return lo;
}
const timelines = D.panes.map(p => (L ? goalTimeline(p) : null));
const goalOf = (k, i, t) => (L ? timelines[k].cells[i][lastAt(timelines[k].times[i], t)] : [D.goals[2 * i], D.goals[2 * i + 1]]);
const reachedNow = (p, i, t) => L && t > 0 && p.status[t - 1][i] === 3;  // lifelong: reached a goal at step t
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
function flashSymbol(ctx, x, y, s) {  // lifelong: a goal reached at this step (a new one is drawn at once)
  const cx = x + s / 2, cy = y + s / 2;
  ctx.strokeStyle = "#f5b800"; ctx.lineWidth = Math.max(1.5, s / 8);
  ctx.beginPath(); ctx.arc(cx, cy, s * .5, 0, 2 * Math.PI); ctx.stroke();
  ctx.beginPath();
  for (let a = 0; a < 8; a++) { const u = Math.cos(a * Math.PI / 4), v = Math.sin(a * Math.PI / 4);
    ctx.moveTo(cx + u * s * .55, cy + v * s * .55); ctx.lineTo(cx + u * s * .75, cy + v * s * .75); }
  ctx.stroke();
}
function trailSymbol(ctx, points, s, i) {  // points: [x, y] cell corners, oldest first
  ctx.strokeStyle = colour(i); ctx.globalAlpha = .45; ctx.lineWidth = Math.max(1, s / 6); ctx.beginPath();
  points.forEach(([x, y], k) => { if (k) ctx.lineTo(x + s / 2, y + s / 2); else ctx.moveTo(x + s / 2, y + s / 2); });
  ctx.stroke(); ctx.globalAlpha = 1;
}
const LEGEND = [
  ["agent (its id)", 1, (ctx, s) => agentSymbol(ctx, 0, 0, s, 3, false, false)],
  [L ? "its current goal" : "its goal", 1, (ctx, s) => goalSymbol(ctx, 0, 0, s, 3, false)],
  ...(L ? [] : [["goal reached", 1, (ctx, s) => goalSymbol(ctx, 0, 0, s, 3, true)]]),
  ["its last moves", 3, (ctx, s) => { trailSymbol(ctx, [[0, 0], [s, 0], [2 * s, 0]], s, 3); agentSymbol(ctx, 2 * s, 0, s, 3, false, false); }],
  ["blocked by a collision", 1, (ctx, s) => agentSymbol(ctx, 0, 0, s, 3, false, true)],
  L ? ["reached its goal this step (a new goal is drawn)", 1, (ctx, s) => { agentSymbol(ctx, 0, 0, s, 3, false, false); flashSymbol(ctx, 0, 0, s); }]
    : ["arrived, staying on its goal", 1, (ctx, s) => { goalSymbol(ctx, 0, 0, s, 3, true); agentSymbol(ctx, 0, 0, s, 3, true, false); }],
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
  const metrics = el("div", "metrics", L
    ? `avg_throughput ${num(m.avg_throughput, 3)} \u00b7 arrivals ${m.arrivals} \u00b7 ` +
      `goals per agent ${num(m.goals_per_agent, 2)} \u00b7 ${m.steps} steps`
    : `CSR ${num(m.CSR, 0)} \u00b7 ISR ${num(m.ISR, 3)} \u00b7 EL ${num(m.EL, 2)} \u00b7 ` +
      `makespan ${m.makespan} \u00b7 SoC ${m.SoC} \u00b7 ${m.steps} steps`);
  const rules = el("div", "metrics", `seed ${p.seed}; ${p.rules}`);
  const label = el("div", "metrics pane-step", "step 0");
  const canvas = el("canvas"); canvas.dataset.pane = k;
  div.append(title, metrics, rules, label, canvas); panesDiv.appendChild(div);
  canvas.addEventListener("mousemove", ev => hover(ev, k));
  canvas.addEventListener("mouseleave", () => { document.getElementById("tip").style.display = "none"; });
  return { data: p, index: k, div, title, canvas, ctx: canvas.getContext("2d"), label };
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
  for (let i = 0; i < n; i++) { const g = goalOf(pane.index, i, t); goalSymbol(ctx, g[1] * s, g[0] * s, s, i, arrived(i)); }
  for (let i = 0; i < n; i++) {
    if (!active[i]) continue;
    const points = [];
    for (let u = Math.max(0, t - TRAIL); u <= t; u++) points.push([p.positions[u][2 * i + 1] * s, p.positions[u][2 * i] * s]);
    trailSymbol(ctx, points, s, i);
  }
  for (let i = 0; i < n; i++) {
    if (!active[i]) continue;
    agentSymbol(ctx, pos[2 * i + 1] * s, pos[2 * i] * s, s, i, arrived(i), t > 0 && p.status[t - 1][i] === 2);
    if (reachedNow(p, i, t)) flashSymbol(ctx, pos[2 * i + 1] * s, pos[2 * i] * s, s);
  }
  const over = t < step ? " (episode over)" : "";
  if (L) {  // the running count and rate of arrivals
    const done = timelines[pane.index].total[t];
    pane.label.textContent = `step ${t}${over}: ${done} arrivals, ${t ? (done / t).toFixed(2) : "0.00"} per step`;
    return;
  }
  let on = 0;
  for (let i = 0; i < n; i++) if (arrived(i)) on++;
  pane.label.textContent = `step ${t}${over}: ${on} of ${n} arrived`;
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
    panes: panes.map(p => ({ label: p.data.label, step: at(p.data, step), positions: p.data.positions[at(p.data, step)],
      ...(L ? { goals: Array.from({ length: n }, (_, i) => goalOf(p.index, i, at(p.data, step))).flat(),
                arrivals: timelines[p.index].total[at(p.data, step)], stepText: p.label.textContent } : {}) })) });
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
    const g = goalOf(k, i, t), goal = g[0] === r && g[1] === c;
    if (!here && !goal) continue;
    const st = t > 0 ? D.status_names[p.status[t - 1][i]] : "start";
    const so_far = L ? `${lastAt(timelines[k].times[i], t)} goals reached so far`
      : (p.arrival[i] >= 0 ? `arrived at step ${p.arrival[i]}` : "never arrived");
    lines.push(`agent ${i}${here ? "" : " (its goal)"}: ${st}; goal (${g[0]}, ${g[1]}); ` + so_far);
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

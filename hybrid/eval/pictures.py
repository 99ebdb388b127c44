"""An episode as pictures people can read: GIF frames with a step counter, agent ids and trails, and one animated
SVG that any browser plays (`mapf-hybrid render --out FILE.gif | FILE.png | FILE.svg`; docs/viewer.md).

Both draw an `hybrid.eval.viewer.EpisodeTrace`: obstacles dark, each agent a disc of its own colour with its
id, its goal a hollow square of the same colour holding that id, the last moves as a thin trail, an agent grey once it has
arrived; a header line gives the step, how many agents have arrived, and the algorithm. In lifelong MAPF each frame
draws every agent's goal of that step (goals change as agents reach them), a gold ring marks an agent that reached its
goal at that step, and the header counts the arrivals so far and their rate per step.
"""

from __future__ import annotations

import colorsys
import html

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from hybrid.eval.lifelong import arrivals_by_step, arrived_at
from hybrid.eval.viewer import EpisodeTrace

TRAIL = 4  # moves shown behind each agent
HEADER = 18  # pixels of the header line of a GIF frame
FLASH = (245, 184, 0)  # the ring of an agent that reached its goal at this step (lifelong MAPF)


def agent_colour(i: int) -> tuple[int, int, int]:
    """The colour of agent i (the viewer's golden-angle hues)."""
    r, g, b = colorsys.hls_to_rgb(((i * 137.508) % 360) / 360, (45 + (i % 3) * 8) / 100, 0.7)
    return int(r * 255), int(g * 255), int(b * 255)


def _arrived(trace: EpisodeTrace, t: int) -> np.ndarray:
    return (trace.arrival >= 0) & (trace.arrival <= t)


def _reached(trace: EpisodeTrace) -> tuple[np.ndarray, np.ndarray]:
    """(T + 1, n) whether each agent reached a goal at each step, and (T + 1,) the arrivals so far (lifelong MAPF;
    none outside it)."""
    steps, n = len(trace.positions) - 1, len(trace.goals)
    if trace.goal_changes is None:
        return np.zeros((steps + 1, n), dtype=bool), np.zeros(steps + 1, dtype=np.int64)
    return arrived_at(trace.goal_changes, n, steps), arrivals_by_step(trace.goal_changes, steps)


def _header(trace: EpisodeTrace, t: int, last: int, arrived: int, arrivals: int) -> str:
    """The header line of frame t: the step, the arrivals (lifelong: so far, and per step), the algorithm."""
    if trace.lifelong:
        rate = arrivals / t if t else 0.0
        return f"step {t}/{last}  arrivals {arrivals} ({rate:.2f}/step)  {trace.label}"
    return f"step {t}/{last}  arrived {arrived}/{len(trace.goals)}  {trace.label}"


def episode_frames(trace: EpisodeTrace, cell: int = 16) -> list[Image.Image]:
    """One RGB image per step (the start first): the map below a header line, HEADER + rows*cell pixels high."""
    rows, cols = trace.free.shape
    base = Image.new("RGB", (cols * cell, rows * cell + HEADER), "white")
    draw = ImageDraw.Draw(base)
    for r, c in np.argwhere(~trace.free):
        draw.rectangle(
            [c * cell, HEADER + r * cell, (c + 1) * cell - 1, HEADER + (r + 1) * cell - 1], fill=(51, 51, 51)
        )
    font = ImageFont.load_default()
    n, last = len(trace.goals), len(trace.positions) - 1
    goals, (reached, arrivals) = trace.goals_at_steps(), _reached(trace)
    frames = []
    for t in range(last + 1):
        img = base.copy()
        draw = ImageDraw.Draw(img)
        arrived = _arrived(trace, t)
        draw.text((3, 3), _header(trace, t, last, int(arrived.sum()), int(arrivals[t])), fill="black", font=font)
        for i, (r, c) in enumerate(goals[t]):
            if trace.active[t, i] or not arrived[i]:
                pad = max(1, cell // 5)
                box = [
                    c * cell + pad,
                    HEADER + r * cell + pad,
                    (c + 1) * cell - pad - 1,
                    HEADER + (r + 1) * cell - pad - 1,
                ]
                draw.rectangle(box, outline=agent_colour(i), width=max(1, cell // 8))
                if cell >= 14:  # the goal's agent by id, not by colour alone
                    centre = (c * cell + cell // 2, HEADER + r * cell + cell // 2)
                    draw.text(centre, str(i), fill=agent_colour(i), font=font, anchor="mm")
        for i in range(n):
            if not trace.active[t, i]:
                continue
            trail = [
                (c * cell + cell // 2, HEADER + r * cell + cell // 2)
                for r, c in trace.positions[max(0, t - TRAIL) : t + 1, i]
            ]
            if len(trail) > 1:
                draw.line(trail, fill=agent_colour(i), width=max(1, cell // 6))
        for i in range(n):
            if not trace.active[t, i]:
                continue
            r, c = trace.positions[t, i]
            pad = max(1, cell // 10)
            fill = (187, 187, 187) if arrived[i] else agent_colour(i)
            draw.ellipse(
                [c * cell + pad, HEADER + r * cell + pad, (c + 1) * cell - pad - 1, HEADER + (r + 1) * cell - pad - 1],
                fill=fill,
            )
            if cell >= 14:
                draw.text(
                    (c * cell + cell // 2, HEADER + r * cell + cell // 2), str(i), fill="white", font=font, anchor="mm"
                )
            if reached[t, i]:
                draw.ellipse(
                    [c * cell, HEADER + r * cell, (c + 1) * cell - 1, HEADER + (r + 1) * cell - 1],
                    outline=FLASH,
                    width=max(1, cell // 8),
                )
        frames.append(img)
    return frames


def episode_svg(trace: EpisodeTrace, cell: int = 20, seconds_per_step: float = 0.25) -> str:
    """One animated SVG (SMIL) of the episode, looping: agents glide from cell to cell, a step counter above (in
    lifelong MAPF the goals jump as they change, a gold ring flashes on an agent that reached one, the counter
    counts the arrivals)."""
    rows, cols = trace.free.shape
    n, last = len(trace.goals), len(trace.positions) - 1
    head = 20
    width, height = cols * cell, rows * cell + head
    dur = max(last, 1) * seconds_per_step
    times = ";".join(f"{t / max(last, 1):.5f}" for t in range(last + 1))
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
        f'font-family="sans-serif">',
        f'<rect width="{width}" height="{height}" fill="white"/>',
        f'<g transform="translate(0 {head})">',
    ]
    for r, c in np.argwhere(~trace.free):
        out.append(f'<rect x="{c * cell}" y="{r * cell}" width="{cell}" height="{cell}" fill="#333"/>')
    pad = cell * 0.2
    anim = f'dur="{dur:.2f}s" repeatCount="indefinite" keyTimes="{times}"'
    goals, (reached, arrivals) = trace.goals_at_steps(), _reached(trace)
    for i, (r, c) in enumerate(trace.goals):
        colour = "#{:02x}{:02x}{:02x}".format(*agent_colour(i))
        box, mark = ("/>", "</text>") if not trace.lifelong else _goal_moves(goals[:, i], cell, pad, anim)
        out.append(
            f'<rect x="{c * cell + pad:.1f}" y="{r * cell + pad:.1f}" width="{cell - 2 * pad:.1f}" height="{cell - 2 * pad:.1f}" '
            f'fill="none" stroke="{colour}" stroke-width="{max(1, cell // 8)}"{box}'
        )
        if cell >= 14:  # the goal's agent by id, not by colour alone
            out.append(
                f'<text x="{c * cell + cell / 2:.1f}" y="{r * cell + cell / 2:.1f}" font-size="{int(cell * 0.35)}" '
                f'fill="{colour}" text-anchor="middle" dominant-baseline="central">{i}{mark}'
            )
    for i in range(n):
        colour = "#{:02x}{:02x}{:02x}".format(*agent_colour(i))
        xs = ";".join(str(int(c) * cell + cell // 2) for c in trace.positions[:, i, 1])
        ys = ";".join(str(int(r) * cell + cell // 2) for r in trace.positions[:, i, 0])
        fills = ";".join("#bbb" if a else colour for a in (_arrived(trace, t)[i] for t in range(last + 1)))
        shown = ";".join("visible" if trace.active[t, i] else "hidden" for t in range(last + 1))
        flash = ""
        if trace.lifelong:  # a gold ring on the steps it reached a goal
            rings = ";".join(FLASH_HEX if hit else "none" for hit in reached[:, i])
            flash = f'<animate attributeName="stroke" values="{rings}" {anim} calcMode="discrete"/>'
        out.append(
            f'<g><circle r="{cell * 0.42:.1f}" cx="0" cy="0"{_ring(cell) if trace.lifelong else ""}>'
            f'<animate attributeName="cx" values="{xs}" {anim}/><animate attributeName="cy" values="{ys}" {anim}/>'
            f'<animate attributeName="fill" values="{fills}" {anim} calcMode="discrete"/>{flash}'
            f'<animate attributeName="visibility" values="{shown}" {anim} calcMode="discrete"/></circle>'
        )
        if cell >= 14:
            out.append(
                f'<text font-size="{int(cell * 0.45)}" fill="white" text-anchor="middle" dominant-baseline="central">{i}'
                f'<animate attributeName="x" values="{xs}" {anim}/><animate attributeName="y" values="{ys}" {anim}/>'
                f'<animate attributeName="visibility" values="{shown}" {anim} calcMode="discrete"/></text>'
            )
        out.append("</g>")
    out.append("</g>")
    label = html.escape(trace.label)
    for t in range(last + 1):  # the step counter: one text per step, visible during its step
        start, end = t / max(last, 1), min(1.0, (t + 1) / max(last, 1))
        values, keys = (
            ("visible;hidden", f"0;{end:.5f}") if t == 0 else ("hidden;visible;hidden", f"0;{start:.5f};{end:.5f}")
        )
        if t == last:
            values, keys = ("hidden;visible", f"0;{start:.5f}") if t else ("visible", "0")
        count = f"  arrivals {int(arrivals[t])}" if trace.lifelong else ""
        out.append(
            f'<text x="4" y="14" font-size="12" visibility="hidden">step {t}/{last}{count}  {label}'
            f'<animate attributeName="visibility" values="{values}" keyTimes="{keys}" dur="{dur:.2f}s" '
            f'repeatCount="indefinite" calcMode="discrete"/></text>'
        )
    out.append("</svg>")
    return "\n".join(out)


FLASH_HEX = "#{:02x}{:02x}{:02x}".format(*FLASH)


def _ring(cell: int) -> str:
    return f' stroke="none" stroke-width="{max(1.5, cell / 8):.1f}"'


def _goal_moves(goals: np.ndarray, cell: int, pad: float, anim: str) -> tuple[str, str]:
    """The ends of a lifelong goal's square and id: animations that move them to each step's goal (discrete)."""
    xs = ";".join(f"{int(c) * cell + pad:.1f}" for c in goals[:, 1])
    ys = ";".join(f"{int(r) * cell + pad:.1f}" for r in goals[:, 0])
    tx = ";".join(f"{int(c) * cell + cell / 2:.1f}" for c in goals[:, 1])
    ty = ";".join(f"{int(r) * cell + cell / 2:.1f}" for r in goals[:, 0])
    move = '<animate attributeName="{}" values="{}" ' + anim + ' calcMode="discrete"/>'
    return (
        ">" + move.format("x", xs) + move.format("y", ys) + "</rect>",
        move.format("x", tx) + move.format("y", ty) + "</text>",
    )

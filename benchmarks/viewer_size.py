"""How big the viewer's page is and how fast it draws, small and large episodes, in headless Chromium.

    python benchmarks/viewer_size.py

For cooperative-16x16 map 0 (16 agents) and pogema-movingai map 0 (a 64x64 map, 256 agents), two panes each
(PIBT and LaCAM), prints the file size, the page's time from its script's start to the first frame, the
time to draw one frame (both panes, after moving to step 100), and the wall time of a headless Chromium
that loads the page and dumps its DOM, beside the same for an empty page (the browser's own start: the
baseline measured in the same run). Needs Debian's chromium.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from envs.suites import suite_instance, suite_settings
from hybrid.eval.evaluate import episode_seed, load_named_suite
from hybrid.eval.viewer import trace_episode, viewer_html

CASES = (("cooperative-16x16", 0, 16), ("pogema-movingai", 0, 256))
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=2000", "--dump-dom"]


def load(browser: str, url: str) -> tuple[float, str]:
    began = time.perf_counter()
    done = subprocess.run([browser, *FLAGS, url], capture_output=True, text=True, timeout=120)
    return time.perf_counter() - began, done.stdout


def main() -> int:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        print("no chromium: apt-get install chromium", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as folder:
        empty = Path(folder) / "empty.html"
        empty.write_text("<!doctype html><html><body>empty</body></html>")
        base = min(load(browser, empty.as_uri())[0] for _ in range(3))
        print(f"# viewer: headless Chromium ({browser}); {time.strftime('%Y-%m-%d')}; empty page {base:.2f} s")
        print("| episode | file KiB | first frame ms | frame ms (2 panes) | page load s | over the empty page s |")
        print("|---|---|---|---|---|---|")
        for suite, m, k in CASES:
            scenarios = load_named_suite(suite)
            scenario = suite_instance(scenarios, m, k)
            settings = suite_settings(scenarios)
            traces = [trace_episode(scenario, a, settings, episode_seed(0, m, k)) for a in ("pibt", "lacam")]
            page = Path(folder) / f"{suite}.html"
            page.write_text(viewer_html(traces, suite))
            wall, dom = min(load(browser, f"{page.as_uri()}#do=step:100") for _ in range(3))
            state = json.loads(re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S).group(1))
            print(
                f"| {suite} map {m}, {k} agents, {max(len(t.positions) for t in traces) - 1} steps | "
                f"{page.stat().st_size / 1024:.0f} | {state['firstFrameMs']:.1f} | {state['frameMs']:.1f} | "
                f"{wall:.2f} | {wall - base:.2f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

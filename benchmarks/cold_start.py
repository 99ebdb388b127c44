"""The first run against a warm one: the README's main job and its Python snippet, each with an empty numba cache
directory and then again with the cache the first run left, in one run.

    python benchmarks/cold_start.py [--repeats 1] [--skip-snippet] [--profile]

Each measurement is a fresh `python` process (what a user runs), timed from its start to its exit, with
`NUMBA_CACHE_DIR` pointing at a new temporary folder for the cold run and at that same folder for the warm
runs, so the user's own cache is neither read nor changed. The main job is the README's `mapf-hybrid eval`
command (its flags parsed from README.md, so the figure follows the README); the snippet is the README's Python
block. Printed: seconds cold, seconds warm (the best of `--repeats`), and cold / warm, the ratio the README
states. `--profile` adds the numba compilation time per function of the cold main job (inclusive of the
functions each compiles), from numba's compile events, in process with one worker, and names every function of
ours compiled for more than one type signature (each one more full compile).
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

_PROFILE = """
import sys, time
from collections import defaultdict
from numba.core import event
totals, starts = defaultdict(float), {}
class Timer(event.Listener):
    def on_start(self, ev):
        starts[id(ev.data["dispatcher"]), str(ev.data["args"])] = time.perf_counter()
    def on_end(self, ev):
        d = ev.data["dispatcher"]
        totals[name(d)] += time.perf_counter() - starts.pop((id(d), str(ev.data["args"])))
def name(d):
    return f"{d.py_func.__module__}.{d.py_func.__qualname__}".replace("<locals>.", "")
event.register("numba:compile", Timer())
from hybrid.eval.cli import main
main(sys.argv[1:])
for fn, seconds in sorted(totals.items(), key=lambda kv: -kv[1])[:15]:
    print(f"COMPILE {seconds:7.2f} s  {fn}")
import gc
from numba.core.registry import CPUDispatcher
for d in gc.get_objects():  # a second signature of one of our functions is a second full compile
    if isinstance(d, CPUDispatcher) and len(d.signatures) > 1 and not d.py_func.__module__.startswith("numba"):
        print(f"COMPILE {len(d.signatures)} signatures: {name(d)}")
"""


def readme_blocks() -> tuple[list[str], str]:
    """The README's main-job argv (after `mapf-hybrid`) and its Python snippet."""
    text = README.read_text()
    bash = re.findall(r"```bash\n(.*?)```", text, flags=re.S)[0].replace("\\\n", " ")
    command = next(line for line in bash.splitlines() if "mapf-hybrid eval" in line)
    argv = shlex.split(command[command.index("mapf-hybrid eval") :])[1:]
    snippet = re.findall(r"```python\n(.*?)```", text, flags=re.S)[0]
    return argv, snippet


def with_out(argv: list[str], out: Path) -> list[str]:
    """`argv` with its `--out` folder replaced by `out` (a fresh one per run: nothing is resumed)."""
    argv = list(argv)
    argv[argv.index("--out") + 1] = str(out)
    return argv


def timed(command: list[str], cache: Path, cwd: Path) -> tuple[float, str]:
    """Seconds of one fresh process running `command` with `cache` as numba's cache, and its output."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    began = time.perf_counter()
    done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - began
    if done.returncode:
        raise SystemExit(f"{shlex.join(command)} failed ({done.returncode}): {done.stderr.strip()[-400:]}")
    return seconds, done.stdout


def cold_and_warm(make: callable, repeats: int, work: Path, name: str) -> tuple[float, float]:
    """(cold seconds, best warm seconds) of the command `make(run_folder)` gives."""
    cache = work / f"{name}-cache"
    cold, _ = timed(make(work / f"{name}-cold"), cache, ROOT)
    warm = min(timed(make(work / f"{name}-warm{i}"), cache, ROOT)[0] for i in range(repeats))
    return cold, warm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1, help="warm runs of each (the best is printed)")
    parser.add_argument("--skip-snippet", action="store_true", help="time only the main job")
    parser.add_argument("--profile", action="store_true", help="numba compile time per function, cold main job")
    args = parser.parse_args()
    argv, snippet = readme_blocks()
    print(f"python {platform.python_version()}, {os.cpu_count()} cores; main job: mapf-hybrid {shlex.join(argv)}")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        rows = [
            ("main job", *cold_and_warm(lambda out: ["mapf-hybrid", *with_out(argv, out)], args.repeats, work, "job"))
        ]
        if not args.skip_snippet:
            script = work / "snippet.py"
            script.write_text(snippet)
            rows.append(
                ("python snippet", *cold_and_warm(lambda out: [sys.executable, str(script)], args.repeats, work, "py"))
            )
        print(f"{'':16} {'cold s':>8} {'warm s':>8} {'cold/warm':>10}")
        for name, cold, warm in rows:
            print(f"{name:16} {cold:8.1f} {warm:8.1f} {cold / warm:9.1f}x")
        if args.profile:
            one_worker = with_out(argv, work / "profile")
            one_worker[one_worker.index("--workers") + 1] = "1"
            _, out = timed([sys.executable, "-c", _PROFILE, *one_worker], work / "profile-cache", ROOT)
            print("numba compilation, cold main job with 1 worker (inclusive seconds):")
            print("\n".join(line[len("COMPILE ") :] for line in out.splitlines() if line.startswith("COMPILE ")))


if __name__ == "__main__":
    main()

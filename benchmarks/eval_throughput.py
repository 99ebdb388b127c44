"""Episodes per second of `mapf-hybrid eval` on each backend: local workers 1 and 2, Ray tasks and Ray actors on
this machine with 2 CPUs, for PIBT (cheap episodes: the overhead shows) and `subgoal_mamcts_plus` (the search
dominates), in one run.

    python benchmarks/eval_throughput.py [--maps 24] [--agents 8] [--algos pibt subgoal_mamcts_plus]

Each measurement is `hybrid.eval.evaluate.run_evaluation` of the first `--maps` maps of cooperative-16x16 at
`--agents` agents into a fresh folder (records written, as the CLI does), timed from the call to its return.
The parent has played each algorithm once before (numba's on-disk cache warm, as after any first run); the
local pool forks from it, while Ray's worker processes start fresh and load that cache once each. For Ray,
the `ray.init` of a local Ray (2 CPUs) is made before the clock starts and printed on its own line: a
cluster pays it once, not per run. Rates: episodes / seconds, and each backend's rate over the local pool's
with 2 workers (the baseline measured in the same run). Requires the ray extra.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

from envs.suites import suite_instance
from hybrid.eval.evaluate import EvalPlan, load_named_suite, run_evaluation, warm_up

SUITE = "cooperative-16x16"
BACKENDS = (("local", 1, "tasks"), ("local", 2, "tasks"), ("ray", 2, "tasks"), ("ray", 2, "actors"))


def measure(plan: EvalPlan, backend: str, workers: int, mode: str) -> float:
    """Seconds for one `run_evaluation` of `plan` into a fresh folder."""
    with tempfile.TemporaryDirectory() as out:
        began = time.perf_counter()
        run = run_evaluation(plan, out, workers=workers, progress=False, backend=backend, ray_mode=mode)
        seconds = time.perf_counter() - began
    assert run.ran == len(plan.episodes())
    return seconds


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--maps", type=int, default=24)
    parser.add_argument("--agents", type=int, default=8)
    parser.add_argument("--algos", nargs="+", default=["pibt", "subgoal_mamcts_plus"])
    args = parser.parse_args(argv)
    import ray

    scenarios = load_named_suite(SUITE)
    print(
        f"# eval throughput: {SUITE}, maps 0..{args.maps - 1}, {args.agents} agents; {time.strftime('%Y-%m-%d')}, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, ray {ray.__version__}"
    )
    print("| algorithm | backend | episodes | seconds | episodes / s | / local 2 workers |")
    print("|---|---|---|---|---|---|")
    for algo in args.algos:
        plan = EvalPlan(suite=SUITE, maps=args.maps, agents=(args.agents,), algos=(algo,))
        warm_up(algo, suite_instance(scenarios, 0, args.agents), plan.settings, 0)
        rates: dict[str, float] = {}
        for backend, workers, mode in BACKENDS:
            label = f"{backend} {workers} worker{'s' * (workers > 1)}" if backend == "local" else f"ray {mode} (2 CPUs)"
            if backend == "ray":
                began = time.perf_counter()
                ray.init(num_cpus=workers, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
                init = time.perf_counter() - began
            try:
                seconds = measure(plan, backend, workers, mode)
            finally:
                if backend == "ray":
                    ray.shutdown()
            episodes = len(plan.episodes())
            rates[label] = episodes / seconds
            base = rates.get("local 2 workers")
            ratio = "" if base is None else f"{rates[label] / base:.2f}"
            print(f"| {algo} | {label} | {episodes} | {seconds:.2f} | {rates[label]:.1f} | {ratio} |")
            if backend == "ray":
                print(f"|  | (ray.init of that local Ray, before the clock: {init:.1f} s) | | | | |")


if __name__ == "__main__":
    main()

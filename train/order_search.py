"""Learn LaCAM's candidate order: the linear policy's weights that give LaCAM the shortest first plans.

    python -m train.order_search --out runs/order                     # under a minute here
    python -m train.order_search --out policies/data/linear-classic-v1 --force --instances 160 --heldout 80 \
        --population 24 --elite 6 --generations 25                    # the shipped one: 4 minutes

LaCAM's configuration generator, PIBT, tries each agent's moves in distance order; `policies.lacam_search`'s
`weights` order them by a linear policy's scores instead (docs/lacam.md, "A learned candidate order").
Imitating a strong planner's moves (`train.rollout_imitate --expert lacam_lns`) learns what that planner
does, not what helps PIBT: its plans keep agents on their goals, and an order that copies that makes PIBT
wait and detour (docs/training.md, "LaCAM's candidate order"). So here the weights are learned against the quantity
itself, by the cross-entropy method: each generation draws `--population` weight vectors from a diagonal
Gaussian, plans every training instance with each (plain LaCAM, seed 0, `--node-limit` configurations),
scores a vector by the mean over the instances of its plan's sum of loss (LaCAM's cost) over the distance
order's (an unsolved instance counts `UNSOLVED`), and moves the Gaussian to the best `--elite` vectors. It starts at
the distance order itself (progress alone; `--start` for another checkpoint), and the best vector seen is
kept, so the result is never worse than the distance order on the training instances.

Training instances: `--instances` fresh scenarios (`train.scenarios.ScenarioSet` from --seed-start, clear of
the suites' seeds; random POGEMA maps of --min-size..--max-size cells a side, --min-density..--max-density,
--min-agents..--max-agents agents, a --labmaze-fraction of 15x15 mazes); the next `--heldout` ones are held
out, and the log reports both. Deterministic given --seed. Writes OUT/model.json (`policies.save_linear`:
what `lacam:order=OUT`, `lacam_lns:order=OUT` and `classic_mamcts:anchor_order=OUT` take) and OUT/log.csv
(one row per generation). An --out that already holds a model.json is refused unless --force; with it the old
model is removed before the new log starts, and the new one is written (to a temporary file, then moved into
place) only at the end, so the folder never shows an old model beside a new run's log. A run takes minutes, so
an interrupted one (Ctrl-C: exit 130, the log so far and no model) is simply run again.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

if __package__ in (None, ""):  # run as `python train/order_search.py`
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from policies.base import PolicyError
from policies.linear_policy import FEATURE_NAMES, NUM_FEATURES, format_weights, load_linear, save_linear
from train.common import (
    SEED_START,
    ScenarioFlags,
    UsageError,
    argv_of,
    check_scenario_flags,
    check_seeds_clear_of_suites,
    run_main,
    scenario_ranges,
)
from train.flags import SEED_BOUNDS, FlagParser, flag, parser_for, redefault
from train.run import CsvLog, command_line, interrupted, progress
from train.scenarios import ScenarioSet

UNSOLVED = 3.0  # an instance the node limit leaves unsolved counts as three times the distance order's cost
LOG_COLUMNS = ("generation", "best_train", "mean_train", "best_heldout", "sigma", "seconds")
MODEL_FILE = "model.json"  # what policies.save_linear writes


def distance_weights() -> np.ndarray:
    """The weights whose order is LaCAM's own: progress alone (docs/lacam.md: draw for draw the same plan)."""
    weights = np.zeros(NUM_FEATURES)
    weights[FEATURE_NAMES.index("progress")] = 1.0
    return weights


class Instances:
    """Scenarios that the distance order solves within the node limit, with its plan cost of each; `score(w)` is
    the mean cost ratio of weights w (the others are left out: they have nothing to compare with)."""

    def __init__(self, scenarios: list, node_limit: int):
        from policies import goal_distances

        self.node_limit = node_limit
        self.scenarios = scenarios
        self.dist = [goal_distances(sc.grid.free, sc.goals) for sc in scenarios]
        base = [self._cost(i, None) for i in range(len(scenarios))]
        keep = [i for i, cost in enumerate(base) if np.isfinite(cost)]
        self.scenarios = [scenarios[i] for i in keep]
        self.dist = [self.dist[i] for i in keep]
        self.base = np.array([max(base[i], 1.0) for i in keep])
        self.left_out = len(scenarios) - len(keep)

    def _cost(self, i: int, weights: np.ndarray | None) -> float:
        from policies import lacam_search

        sc = self.scenarios[i]
        r = lacam_search(
            sc.grid.free, sc.goals, sc.starts, rng=0, node_limit=self.node_limit, dist=self.dist[i], weights=weights
        )
        return float(r.cost) if r.solved else np.inf

    def score(self, weights: np.ndarray) -> float:
        """Mean over the instances of the plan's cost over the distance order's (UNSOLVED if not solved)."""
        ratios = [self._cost(i, weights) / self.base[i] for i in range(len(self.scenarios))]
        return float(np.mean([min(r, UNSOLVED) for r in ratios]))


_TRAIN: Instances | None = None  # the training instances, inherited by the forked workers


def _train_score(weights: np.ndarray) -> float:
    assert _TRAIN is not None
    return _TRAIN.score(weights)


def cross_entropy(
    train: Instances,
    heldout: Instances,
    start: np.ndarray,
    generations: int,
    population: int,
    elite: int,
    sigma: float,
    rng: np.random.Generator,
    workers: int,
    log: CsvLog | None,
    show: bool,
) -> tuple[np.ndarray, float, float]:
    """The best weights found (the start included), their training and held-out scores; each generation's
    vectors are scored in `workers` forked processes (the scores do not depend on how many)."""
    import multiprocessing

    global _TRAIN
    _TRAIN = train
    mean, spread = start.copy(), np.full(NUM_FEATURES, sigma)
    best, best_score = start.copy(), train.score(start)
    began = time.perf_counter()
    pool = multiprocessing.get_context("fork").Pool(workers) if workers > 1 else None
    try:
        for g in progress(range(1, generations + 1), total=generations, desc="generations", disable=not show):
            samples = mean + spread * rng.standard_normal((population, NUM_FEATURES))
            scored = pool.map(_train_score, list(samples)) if pool else [train.score(w) for w in samples]
            mean, spread, best, best_score = _next_generation(samples, np.array(scored), elite, sigma, best, best_score)
            if log is not None:
                log.write(
                    {
                        "generation": g,
                        "best_train": f"{best_score:.5f}",
                        "mean_train": f"{float(np.mean(scored)):.5f}",
                        "best_heldout": f"{heldout.score(best):.5f}",
                        "sigma": f"{float(spread.mean()):.4f}",
                        "seconds": f"{time.perf_counter() - began:.1f}",
                    }
                )
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return best, best_score, heldout.score(best)


def _next_generation(
    samples: np.ndarray, scores: np.ndarray, elite: int, sigma: float, best: np.ndarray, best_score: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The Gaussian fitted to the `elite` best samples (spread at least 5% of the first), and the best so far."""
    order = np.argsort(scores, kind="stable")[:elite]
    if scores[order[0]] < best_score:
        best, best_score = samples[order[0]].copy(), float(scores[order[0]])
    spread = np.maximum(samples[order].std(axis=0), 0.05 * sigma)
    return samples[order].mean(axis=0), spread, best, best_score


@dataclass(frozen=True, kw_only=True)
class Args(ScenarioFlags):
    """train.order_search's flags (`train.flags`: one field, one flag); larger scenarios than the others'."""

    out: Path = flag(help="output folder (model.json, log.csv)")
    force: bool = flag(
        False,
        help="replace the model.json already in --out (refused without it); the old one is removed at the start",
    )
    instances: int = flag(32, help="training instances", bounds=(1, None))
    heldout: int = flag(24, help="held-out instances", bounds=(1, None))
    generations: int = flag(12, help="CEM generations", bounds=(1, None))
    population: int = flag(12, help="weight vectors per generation", bounds=(1, None))
    elite: int = flag(3, help="the best kept per generation", bounds=(1, None))
    sigma: float = flag(0.3, help="first spread of each weight", bounds=(0, None), low_open=True)
    node_limit: int = flag(1000, help="LaCAM's configurations", bounds=(1, None))
    workers: int = flag(2, help="processes scoring a generation", bounds=(1, None))
    start: str | None = flag(None, help="a linear-rollout checkpoint to start at (default: the distance order)")
    seed: int = flag(0, help="draws the scenario parameters and the samples", bounds=SEED_BOUNDS)
    seed_start: int = flag(SEED_START, help="the first scenario seed (must be >= 2000, clear of the suites')")
    labmaze_fraction: float = flag(0.25, help="share of 15x15 mazes", bounds=(0, 1))
    no_progress: bool = flag(False, help="no progress bars")
    min_size: int = redefault(ScenarioFlags, "min_size", 17)
    max_size: int = redefault(ScenarioFlags, "max_size", 24)
    min_agents: int = redefault(ScenarioFlags, "min_agents", 8)
    max_agents: int = redefault(ScenarioFlags, "max_agents", 64)


def build_parser() -> FlagParser[Args]:
    return parser_for(Args, "python -m train.order_search", (__doc__ or "").split("\n\n")[0])


def check(args: Args) -> None:
    check_scenario_flags(args)
    if args.elite > args.population:
        raise UsageError(f"--elite ({args.elite}) must be at most --population ({args.population})")
    check_seeds_clear_of_suites(range(args.seed_start, args.seed_start + args.instances + args.heldout))
    if (Path(args.out) / MODEL_FILE).exists() and not args.force:
        raise UsageError(f"{Path(args.out) / MODEL_FILE} exists: pass --force to replace it, or another --out")


def body(args: Args) -> int:
    try:
        start = distance_weights() if args.start is None else load_linear(args.start)
    except PolicyError as error:
        raise UsageError(f"--start: {error}") from None
    specs = ScenarioSet(
        args.instances + args.heldout, args.seed_start, args.seed, scenario_ranges(args), args.labmaze_fraction
    ).specs()
    scenarios = [spec.scenario() for spec in specs]
    train = Instances(scenarios[: args.instances], args.node_limit)
    heldout = Instances(scenarios[args.instances :], args.node_limit)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MODEL_FILE).unlink(missing_ok=True)  # --force (checked): no old model beside the new log
    show = not args.no_progress
    try:
        with CsvLog(out / "log.csv", LOG_COLUMNS, append=False) as log:
            weights, train_score, held_score = cross_entropy(
                train,
                heldout,
                start,
                args.generations,
                args.population,
                args.elite,
                args.sigma,
                np.random.default_rng(args.seed),
                args.workers,
                log,
                show,
            )
    except KeyboardInterrupt:
        return interrupted(f"interrupted: no model written; {out / 'log.csv'} holds the generations done")
    meta = {
        "trained_by": "train.order_search (cross-entropy method on LaCAM's first-plan sum of loss)",
        "train_cost_ratio": train_score,
        "heldout_cost_ratio": held_score,
        "scenarios": {"seed_start": args.seed_start, "instances": args.instances, "heldout": args.heldout},
        "left_out": {"train": train.left_out, "heldout": heldout.left_out},
        "specs": [spec.record() for spec in specs],
        "command": command_line(),
        "date": time.strftime("%Y-%m-%d"),
    }
    save_linear(out, weights, meta)
    print(format_weights(weights))
    print(
        f"sum of loss over the distance order's: {train_score:.4f} (training), {held_score:.4f} (held out); "
        f"wrote {out / MODEL_FILE}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), argv_of(argv), check, body)


if __name__ == "__main__":
    sys.exit(main())

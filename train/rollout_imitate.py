"""Train the linear rollout policy (`policies.linear_policy`) by imitating an expert's moves.

    python -m train.rollout_imitate --out runs/linear                       # LaCAM's moves, paper rules
    python -m train.rollout_imitate --out runs/linear-pibt --expert pibt --episodes 100     # PIBT's
    python -m train.rollout_imitate --out runs/classic --expert lacam_lns --collision soft --on-target nothing \
        --max-steps 128 --labmaze-fraction 0.3 --min-size 17 --max-size 24 --max-agents 64   # classic MAPF

The expert (PIBT, or LaCAM or LaCAM*+LNS playing its plan) plays `--episodes` fresh training scenarios (seeds from
--seed-start, clear of the suites'); every state gives one sample per agent with two or more legal actions:
its action features (`joint_features`) and the expert's action. The weights maximise the likelihood of the
expert's actions under the policy's softmax (a convex problem: full-batch L-BFGS, `--iterations` steps,
deterministic). The next `--eval-episodes` scenarios are held out: the log reports the share of their samples
where the greedy policy picks the expert's action, and the policy alone (sampling, as it rolls out) plays them
beside the expert (success rate and ISR).

Writes OUT/model.json (`policies.save_linear`; what `SearchConfig.rollout_weights` and `mapf-hybrid eval
--algos linear:checkpoint=OUT` take) and OUT/log.csv (one row per L-BFGS step: loss, train and held-out
agreement). The whole run takes seconds to a minute, so an interrupted run is simply run again.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as `python train/rollout_imitate.py`
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from envs.settings import MAX_EPISODE_STEPS, PAPER_SETTINGS, EnvSettings
from policies.linear_policy import NOBODY, NUM_FEATURES, format_weights, joint_features, save_linear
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
from train.experts import ExpertConfig
from train.flags import SEED_BOUNDS, FlagParser, flag, parser_for
from train.run import CsvLog, command_line, progress, set_torch_threads
from train.scenarios import ScenarioSet, ScenarioSpec

EXPERTS = ("pibt", "lacam", "lacam_lns")
LOG_COLUMNS = ("iteration", "loss", "train_agreement", "heldout_agreement", "seconds")


def play(
    spec: ScenarioSpec, agent_name: str, settings: EnvSettings, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, float]]:
    """Play `spec` with the expert `agent_name` (or, with `weights`, the linear policy sampling); the samples
    (features, legal, expert or policy actions) of the agents with a choice and the episode's metrics."""
    import envs
    from policies.linear_policy import LinearPolicy

    scenario = spec.scenario()
    env = envs.MAPFEnv(scenario, **settings.env_kwargs())
    env.reset(seed=spec.seed)
    if weights is None:
        agent = ExpertConfig(expert=agent_name, seed=spec.seed).make_expert(settings)
    else:
        agent = LinearPolicy(seed=spec.seed, settings=settings, weights=weights)
    world = env.world
    dist = envs.grid_tables.goal_distances(world.free, world.goals)
    occupancy = np.full(world.free.size, NOBODY, dtype=np.int64)
    n = world.num_agents
    rows_f, rows_l, rows_y = [], [], []
    while True:
        state = env.get_state()
        out = np.zeros((n, 5, NUM_FEATURES))
        legal = np.zeros((n, 5), dtype=np.bool_)
        joint_features(world.free, dist, state.positions, world.goals, state.active, occupancy, out, legal)
        actions = agent.act(env)
        choice = legal.sum(axis=1) >= 2
        rows_f.append(out[choice])
        rows_l.append(legal[choice])
        rows_y.append(actions[choice])
        _, _, terminated, truncated, info = env.step(actions)
        if terminated or truncated:
            break
    return (
        np.concatenate(rows_f),
        np.concatenate(rows_l),
        np.concatenate(rows_y).astype(np.int64),
        info["metrics"],
    )


def fit(
    features: np.ndarray,
    legal: np.ndarray,
    labels: np.ndarray,
    iterations: int,
    heldout: tuple[np.ndarray, ...],
    log: CsvLog | None,
    show: bool = False,
) -> np.ndarray:
    """The maximum-likelihood weights (NUM_FEATURES,) of the softmax policy for (features, legal, labels)."""
    import torch

    x = torch.as_tensor(features, dtype=torch.float64)
    mask = torch.as_tensor(legal)
    y = torch.as_tensor(labels)
    hx, hmask, hy = (torch.as_tensor(a) for a in heldout)
    hx = hx.to(torch.float64)
    w = torch.zeros(NUM_FEATURES, dtype=torch.float64, requires_grad=True)
    optimizer = torch.optim.LBFGS([w], lr=1.0, max_iter=1, line_search_fn="strong_wolfe")
    started = time.perf_counter()

    def loss_of(xs: torch.Tensor, ms: torch.Tensor, ys: torch.Tensor) -> torch.Tensor:
        scores = torch.where(ms, xs @ w, torch.tensor(-torch.inf, dtype=torch.float64))
        return torch.nn.functional.cross_entropy(scores, ys)

    def agreement(xs: torch.Tensor, ms: torch.Tensor, ys: torch.Tensor) -> float:
        with torch.no_grad():
            scores = torch.where(ms, xs @ w, torch.tensor(-torch.inf, dtype=torch.float64))
            return float((scores.argmax(dim=1) == ys).double().mean())

    def closure() -> torch.Tensor:
        optimizer.zero_grad()
        loss = loss_of(x, mask, y)
        loss.backward()
        return loss

    for k in progress(range(1, iterations + 1), total=iterations, desc="L-BFGS", disable=not show):
        loss = optimizer.step(closure).detach()
        if not torch.isfinite(loss):
            from train.run import NonFiniteLoss

            raise NonFiniteLoss(f"the imitation loss became {float(loss)} at step {k}")
        if log is not None:
            log.write(
                {
                    "iteration": k,
                    "loss": f"{float(loss):.6f}",
                    "train_agreement": f"{agreement(x, mask, y):.4f}",
                    "heldout_agreement": f"{agreement(hx, hmask, hy):.4f}",
                    "seconds": f"{time.perf_counter() - started:.2f}",
                }
            )
    return w.detach().numpy().copy()


def gather(
    specs: list[ScenarioSpec], expert: str, settings: EnvSettings, desc: str, show: bool
) -> tuple[tuple[np.ndarray, ...], list[dict[str, float]]]:
    """The samples of every spec's expert episode, concatenated, and the episodes' metrics."""
    parts, metrics = [], []
    for spec in progress(specs, total=len(specs), desc=desc, disable=not show):
        *samples, m = play(spec, expert, settings)
        parts.append(samples)
        metrics.append(m)
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3)), metrics


@dataclass(frozen=True, kw_only=True)
class Args(ScenarioFlags):
    """train.rollout_imitate's flags (`train.flags`: one field, one flag)."""

    out: Path = flag(help="output folder (model.json, log.csv)")
    expert: str = flag("lacam", help="whose moves to imitate", choices=EXPERTS)
    episodes: int = flag(200, help="training episodes", bounds=(1, None))
    eval_episodes: int = flag(50, help="held-out episodes", bounds=(1, None))
    iterations: int = flag(60, help="L-BFGS steps", bounds=(1, None))
    seed: int = flag(0, help="draws the scenario parameters", bounds=SEED_BOUNDS)
    seed_start: int = flag(SEED_START, help="the first scenario seed (must be >= 2000, clear of the suites')")
    labmaze_fraction: float = flag(0.5, help="share of 15x15 mazes", bounds=(0, 1))
    collision: str = flag(PAPER_SETTINGS.collision, help="the env's collision rule")
    on_target: str = flag(PAPER_SETTINGS.on_target, help="what an agent on its goal does")
    max_steps: int = flag(PAPER_SETTINGS.max_episode_steps, help="episode length limit", bounds=(1, MAX_EPISODE_STEPS))
    no_progress: bool = flag(False, help="no progress bars")


def build_parser() -> FlagParser[Args]:
    return parser_for(Args, "python -m train.rollout_imitate", (__doc__ or "").split("\n\n")[0])


def check(args: Args) -> None:
    check_scenario_flags(args)
    check_seeds_clear_of_suites(range(args.seed_start, args.seed_start + args.episodes + args.eval_episodes))
    try:
        EnvSettings(collision=args.collision, on_target=args.on_target, max_episode_steps=args.max_steps)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def body(args: Args) -> int:
    set_torch_threads(1)
    settings = EnvSettings(collision=args.collision, on_target=args.on_target, max_episode_steps=args.max_steps)
    ranges = scenario_ranges(args)
    total = args.episodes + args.eval_episodes
    specs = ScenarioSet(total, args.seed_start, args.seed, ranges, args.labmaze_fraction).specs()
    train_specs, held_specs = specs[: args.episodes], specs[args.episodes :]
    show = not args.no_progress
    train, _ = gather(train_specs, args.expert, settings, "expert episodes", show)
    heldout, expert_metrics = gather(held_specs, args.expert, settings, "held-out episodes", show)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with CsvLog(out / "log.csv", LOG_COLUMNS, append=False) as log:
        weights = fit(train[0], train[1], train[2], args.iterations, heldout, log, show)
    alone = [play(spec, args.expert, settings, weights)[3] for spec in held_specs]
    summary: dict[str, Any] = {
        "expert": args.expert,
        "samples": int(len(train[2])),
        "heldout_samples": int(len(heldout[2])),
        "heldout_csr": {
            "expert": float(np.mean([m["CSR"] for m in expert_metrics])),
            "linear": float(np.mean([m["CSR"] for m in alone])),
        },
        "heldout_isr": {
            "expert": float(np.mean([m["ISR"] for m in expert_metrics])),
            "linear": float(np.mean([m["ISR"] for m in alone])),
        },
        "settings": settings.env_kwargs(),
        "scenarios": {"seed_start": args.seed_start, "episodes": args.episodes, "eval_episodes": args.eval_episodes},
        "command": command_line(),
        "date": time.strftime("%Y-%m-%d"),
    }
    save_linear(out, weights, summary)
    print(format_weights(weights))
    print(
        f"held out: CSR {summary['heldout_csr']['linear']:.2f} alone vs {summary['heldout_csr']['expert']:.2f} "
        f"{args.expert}; ISR {summary['heldout_isr']['linear']:.3f} vs {summary['heldout_isr']['expert']:.3f}; "
        f"wrote {out / 'model.json'}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), argv_of(argv), check, body)


if __name__ == "__main__":
    sys.exit(main())

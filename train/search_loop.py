"""Search in the loop (AlphaZero-style expert iteration): network-guided MCTS plays fresh scenarios, and
its root visit distributions and the agents' discounted arrivals train the next network, for a few rounds.

    python -m train.search_loop --out runs/loop --init runs/imitate/epoch_0010 --rounds 3
    python -m train.search_loop --out runs/loop --init runs/imitate/epoch_0010 --rounds 5 --resume  # rounds 4, 5

Round r (1 .. --rounds). The expert is `hybrid.make_planner(--preset, net=<the current net>,
iterations=--iterations, seed=--seed * 1000 + r, gamma=--gamma)`. It plays one episode on each of
--scenarios fresh POGEMA scenarios with seeds --seed-start + (r - 1) * --scenarios + i (i = 0 ..
--scenarios - 1), so no seed repeats across rounds, and none may lie in the suites' seed ranges
(--seed-start below 2000 is refused); sizes, densities and agent counts are drawn from a generator
seeded with (--seed, r). The rows (as in train.imitate: features, the action, the normalised root
visits as policy target where the tree decided, one-hot otherwise, and the agent's own discounted
arrival gamma^k as value target) are saved as OUT/round_RR/dataset.npz. The net (the previous round's
weights, one Adam optimizer kept across rounds) is then trained for --epochs on the rows of the last
--window rounds, and OUT/round_RR/ gets the checkpoint (`policies.save_checkpoint`, with the Adam state
beside it as optimizer.pt). Round 0 is --init (a checkpoint, e.g. train.imitate's; recommended) or an
untrained net seeded with --seed.

Logs: one row per round in OUT/log.csv (CSV_COLUMNS) and TensorBoard scalars under --logdir. --resume
continues after the highest completed round in OUT (its weights, Adam state and the window's datasets;
--rounds is the total, so rerunning the same command with --resume finishes it), reusing a saved
dataset of the interrupted round. Ctrl-C exits with status 130; during training it first saves the
part-trained net to OUT/round_RR/interrupted/ (ignored by --resume, which redoes that round's training
from the previous round). Same flags and --seed give the same datasets and weights.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

if __package__ in (None, ""):  # run as `python train/search_loop.py`: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from envs.settings import GAMMA, PAPER_SETTINGS, EnvSettings
from train.common import (
    DISCOUNT,
    OneLineParser,
    UsageError,
    add_backend_flags,
    add_scenario_flags,
    bounded,
    check_backend_flags,
    check_gamma_and_radius,
    check_scenario_flags,
    check_seeds_clear_of_suites,
    env_settings,
    positive,
    run_main,
    scenario_ranges,
)
from train.data import Rows, concat_rows, expert_episode, load_dataset, save_dataset
from train.run import (
    OPTIMIZER_FILE,
    CsvLog,
    adam,
    command_line,
    interrupted,
    numbered_dirs,
    progress,
    save_with_optimizer,
    set_torch_threads,
    tensorboard_writer,
)
from train.scenarios import ScenarioSet, ScenarioSpec
from train.supervised import epoch_generator, evaluate_losses, to_tensors, train_epoch

if TYPE_CHECKING:
    import torch

    from hybrid.mcts.planner import Planner
    from policies.network import PolicyValueNet

SEED_START = 2_000_000  # clear of the suites' seeds and of train.imitate's default 1,000,000 upward
PRESETS = ("guided_mamcts", "nn_prior_mamcts")
CSV_COLUMNS = (
    "round",
    "samples",
    "train_samples",
    "isr",
    "csr",
    "episode_length",
    "loss_before",
    "loss",
    "policy_loss",
    "value_loss",
    "accuracy",
    "play_seconds",
    "train_seconds",
)
ROUND_PATTERN = re.compile(r"^round_(\d{2,})$")
DATASET_FILE = "dataset.npz"
ROUND_FILES = ("model.pt", "model.json", OPTIMIZER_FILE, DATASET_FILE)  # a completed round's folder
FLAGS = (
    "preset",
    "iterations",
    "scenarios",
    "seed",
    "seed_start",
    "rounds",
    "epochs",
    "window",
    "lr",
    "batch_size",
    "value_weight",
    "gamma",
    "max_steps",
    "collision",
    "init",
)  # recorded in every round's checkpoint
FLAGS_FIXED_ON_RESUME = ("seed", "seed_start", "scenarios")  # they decide the seeds: changing them could repeat one
SAME_PLAY = ("round", "preset", "iterations", "seed", "seed_start", "scenarios", "gamma", "max_steps", "collision")


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), argv, check_args, run)


def run(args: argparse.Namespace) -> int:
    """Rounds after the last completed one (or from round 0) up to --rounds: play, train, checkpoint, log."""
    from policies.network import load_checkpoint

    out = Path(args.out)
    flags = {k: getattr(args, k) for k in FLAGS}
    start, last = resume_point(out, flags) if args.resume else (0, None)
    net = initial_net(args.init, args.radius, args.seed) if last is None else load_checkpoint(last)
    plan = round_plan(args, int(net.config.obs_radius))
    optimizer = adam(net, args.lr, last)
    set_torch_threads(args.threads)
    out.mkdir(parents=True, exist_ok=True)
    window = window_datasets(out, start, args.window, plan.settings.obs_radius)

    writer = tensorboard_writer(out, args.logdir)
    r, phase = start, "play"
    try:
        with CsvLog(out / "log.csv", CSV_COLUMNS, append=args.resume) as log:
            bar = progress(range(start + 1, args.rounds + 1), desc="rounds", unit="round", disable=args.quiet)
            for r in bar:
                phase = "play"
                path = round_dir(out, r) / DATASET_FILE
                began = time.perf_counter()
                found = saved_round(plan, r, path) if args.resume else None
                data, stats = (
                    found
                    if found is not None
                    else play_round(plan, net, r, path, args.quiet, Backend(args.backend, args.workers, args.address))
                )
                play_seconds = time.perf_counter() - began
                window = (window + [data])[-args.window :]
                train_data = concat_rows(window)
                loss_before = evaluate_losses(net, to_tensors(data), value_weight=args.value_weight)[0]

                phase = "train"
                began = time.perf_counter()
                epochs = progress(
                    total=args.epochs, desc=f"round {r} train", unit="epoch", leave=False, disable=args.quiet
                )
                means = train_round(
                    net,
                    optimizer,
                    train_data,
                    r,
                    epochs=args.epochs,
                    batch_size=args.batch_size,
                    value_weight=args.value_weight,
                    seed=args.seed,
                    on_epoch=_advance_bar(epochs),
                )
                epochs.close()
                train_seconds = time.perf_counter() - began

                seeds = np.unique(data["scenario_seed"])
                row = {
                    "round": r,
                    "samples": len(data["action"]),
                    "train_samples": len(train_data["action"]),
                    **stats,
                    "loss_before": loss_before,
                    "loss": means[0],
                    "policy_loss": means[1],
                    "value_loss": means[2],
                    "accuracy": means[3],
                    "play_seconds": play_seconds,
                    "train_seconds": train_seconds,
                }
                meta = {
                    "command": command_line(),
                    "round": r,
                    "flags": flags,
                    "scenario_seeds": [int(seeds.min()), int(seeds.max())],
                    "samples": row["samples"],
                    "train_samples": row["train_samples"],
                    "window_rounds": [max(1, r - args.window + 1), r],
                    "expert": {"preset": args.preset, "iterations": args.iterations, **stats},
                    "losses": {
                        k: float(row[k]) for k in ("loss_before", "loss", "policy_loss", "value_loss", "accuracy")
                    },
                }
                ckpt = save_with_optimizer(round_dir(out, r), net, optimizer, meta)
                shutil.rmtree(ckpt / "interrupted", ignore_errors=True)  # a resumed round's leftover
                log.write({k: _fmt(row[k]) for k in CSV_COLUMNS})
                for key in CSV_COLUMNS[1:]:
                    writer.add_scalar(f"search_loop/{key}", float(row[key]), r)
                writer.flush()
                bar.set_postfix(ISR=f"{stats['isr']:.3f}", loss=f"{means[0]:.4f}")
    except KeyboardInterrupt:
        if phase == "train":  # the round's data is saved; keep the part-trained net for inspection
            path = save_with_optimizer(
                round_dir(out, r) / "interrupted", net, optimizer, {"round": r, "flags": flags, "interrupted": True}
            )
            return interrupted(
                f"interrupted in round {r}'s training: saved {path}; --resume redoes that round's training"
            )
        return interrupted(f"interrupted in round {r}'s play; --resume restarts it")
    finally:
        writer.close()
    if not args.quiet:
        if start >= args.rounds:
            print(f"nothing to do: {out} already holds {start} rounds (--rounds {args.rounds} in all)")
        else:
            print(f"rounds {start + 1}..{args.rounds} done, last checkpoint {round_dir(out, args.rounds)}")
    return 0


# --- rounds ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RoundPlan:
    """What the rounds' play depends on: the net-guided expert, the scenarios, the discount and the rules."""

    preset: str
    iterations: int
    seed: int
    init: str | None
    scenarios: ScenarioSet  # round 1's; later rounds' follow them (`specs`)
    gamma: float
    settings: EnvSettings

    def specs(self, r: int) -> list[ScenarioSpec]:
        """Round r's scenarios: seeds after the previous rounds' (no overlap), sizes drawn from (seed, r)."""
        first = self.scenarios.seed_start + (r - 1) * self.scenarios.count
        return replace(self.scenarios, seed_start=first, rng_seed=(self.seed, r)).specs()

    def make_expert(self, net: PolicyValueNet, r: int) -> Planner:
        """The round's search expert: the preset guided by the current net."""
        import hybrid
        from hybrid.mcts.planner import Planner

        planner = hybrid.make_planner(
            self.preset,
            net=net,
            iterations=self.iterations,
            seed=self.seed * 1000 + r,
            gamma=self.gamma,
            settings=self.settings,
        )
        assert isinstance(planner, Planner)  # a network preset: never anchored
        return planner

    def record(self, r: int) -> dict[str, Any]:
        """Round r's settings as its dataset's metadata records them."""
        s = self.settings
        return {
            "round": r,
            "preset": self.preset,
            "iterations": self.iterations,
            "seed": self.seed,
            "init": self.init,
            "seed_start": self.scenarios.seed_start,
            "scenarios": self.scenarios.count,
            "gamma": self.gamma,
            "radius": s.obs_radius,
            "max_steps": s.max_episode_steps,
            "collision": s.collision,
        }


def round_plan(args: argparse.Namespace, radius: int) -> RoundPlan:
    """The flags' RoundPlan for a net of observation radius `radius`."""
    scenarios = ScenarioSet(
        count=args.scenarios, seed_start=args.seed_start, rng_seed=args.seed, ranges=scenario_ranges(args)
    )
    return RoundPlan(
        preset=args.preset,
        iterations=args.iterations,
        seed=args.seed,
        init=args.init,
        scenarios=scenarios,
        gamma=args.gamma,
        settings=env_settings(args, radius),
    )


def round_dir(out: Path, r: int) -> Path:
    return out / f"round_{r:02d}"


def completed_rounds(out: Path) -> list[int]:
    """Rounds whose checkpoint (weights, config and Adam state) and dataset are complete in OUT, ascending."""
    return [r for r, _ in numbered_dirs(out, ROUND_PATTERN, ROUND_FILES)]


@dataclass(frozen=True)
class Backend:
    """Where a round's episodes are played: here, or as Ray tasks (`hybrid.eval.ray_backend.ray_map`)."""

    name: str = "local"
    workers: int = 1
    address: str | None = None


def _guided_episode(expert: Planner, settings: EnvSettings, gamma: float, spec: ScenarioSpec) -> tuple[Rows, Any]:
    """One scenario's rows and metrics by `expert` (a Ray task; the expert is reset per episode, as here)."""
    return expert_episode(spec, expert, settings, gamma)


def play_round(
    plan: RoundPlan, net: PolicyValueNet, r: int, path: Path, quiet: bool, backend: Backend | None = None
) -> tuple[Rows, dict[str, float]]:
    """Round r's episodes by the net-guided expert: (the rows, saved to `path`; mean ISR, CSR, episode length).
    The same rows whether played here or on Ray (`backend`)."""
    specs = plan.specs(r)
    expert = plan.make_expert(net, r)
    parts, metrics = [], []
    bar = progress(total=len(specs), desc=f"round {r} play", unit="scenario", leave=False, disable=quiet)

    def arrived(result: tuple[Rows, Any]) -> None:
        parts.append(result[0])
        metrics.append(result[1])
        bar.update(1)
        bar.set_postfix(ISR=f"{np.mean([x['ISR'] for x in metrics]):.3f}")

    with bar:
        if backend is not None and backend.name == "ray":
            from hybrid.eval.ray_backend import ray_map

            played = ray_map(
                _guided_episode,
                [(spec,) for spec in specs],
                backend.workers,
                backend.address,
                (expert, plan.settings, plan.gamma),
                arrived,
            )
            parts, metrics = [rows for rows, _ in played], [m for _, m in played]  # in scenario order
        else:
            for spec in specs:
                arrived(expert_episode(spec, expert, plan.settings, plan.gamma))
    data = concat_rows(parts)
    stats = {
        "isr": float(np.mean([m["ISR"] for m in metrics])),
        "csr": float(np.mean([m["CSR"] for m in metrics])),
        "episode_length": float(np.mean([m["steps"] for m in metrics])),
    }
    meta = {**plan.record(r), "stats": stats, "episodes": [{**s.record(), **m} for s, m in zip(specs, metrics)]}
    save_dataset(path, data, meta)
    return data, stats


def saved_round(plan: RoundPlan, r: int, path: Path) -> tuple[Rows, dict[str, float]] | None:
    """A dataset saved earlier for round r by the same settings (resume), or None if there is none that fits."""
    if not path.is_file():
        return None
    data, meta = load_dataset(path, plan.settings.obs_radius)
    keys = SAME_PLAY + (("init",) if r == 1 else ())  # later rounds' expert is the previous round's checkpoint
    wanted = plan.record(r)
    return (data, meta["stats"]) if all(meta.get(k) == wanted[k] for k in keys) else None


def _advance_bar(bar: Any) -> Callable[[int, np.ndarray], None]:
    """An `on_epoch` callback that ticks the epoch bar and shows the epoch's loss."""

    def on_epoch(epoch: int, means: np.ndarray) -> None:
        bar.update()
        bar.set_postfix(loss=f"{means[0]:.4f}")

    return on_epoch


def train_round(
    net: PolicyValueNet,
    optimizer: torch.optim.Optimizer,
    data: Rows,
    r: int,
    *,
    epochs: int,
    batch_size: int,
    value_weight: float,
    seed: int,
    on_epoch: Callable[[int, np.ndarray], Any] | None = None,
) -> np.ndarray:
    """`epochs` of Adam on `data` (the window's rows), batches shuffled from (seed, r, epoch); the last
    epoch's means (loss, policy loss, value loss, accuracy)."""
    tensors = to_tensors(data)
    net.train()
    means = np.full(4, np.nan)
    for epoch in range(epochs):
        means = train_epoch(
            net,
            optimizer,
            tensors,
            batch_size=batch_size,
            value_weight=value_weight,
            generator=epoch_generator(seed * 1_000_003 + r * 1009 + epoch),
        )
        if on_epoch is not None:
            on_epoch(epoch + 1, means)
    return means


# --- round 0 and resuming --------------------------------------------------------------------------
def initial_net(init: str | None, radius: int, seed: int) -> PolicyValueNet:
    """Round 0: the `init` checkpoint or an untrained net of radius `radius` seeded with `seed`."""
    from policies.network import CheckpointError, NetConfig, PolicyValueNet, load_checkpoint

    if init is None:
        return PolicyValueNet(NetConfig(obs_radius=radius), seed=seed)
    try:
        return load_checkpoint(init)
    except CheckpointError as exc:
        raise UsageError(f"--init: {exc}") from None


def resume_point(out: Path, flags: dict[str, Any]) -> tuple[int, Path | None]:
    """(last completed round in OUT, its folder), checking that the seed-deciding flags match; (0, None) for a
    run stopped inside round 1 (it restarts from round 0)."""
    done = completed_rounds(out)
    if not done and (out / "log.csv").is_file():
        return 0, None
    if not done:
        raise UsageError(f"--resume: no completed round_RR checkpoint (nor log.csv) in {out}")
    path = round_dir(out, done[-1])
    saved = json.loads((path / "model.json").read_text()).get("extra", {}).get("flags", {})
    differ = [
        f"--{k.replace('_', '-')} {saved.get(k)} (now {flags[k]})"
        for k in FLAGS_FIXED_ON_RESUME
        if saved.get(k) != flags[k]
    ]
    if differ:
        raise UsageError(f"--resume: {out} was run with {', '.join(differ)}; these decide the scenario seeds")
    return done[-1], path


def window_datasets(out: Path, start: int, window: int, radius: int) -> list[Rows]:
    """The datasets of the last `window` rounds up to round `start` (those the next round trains on too)."""
    datasets = []
    for r in range(max(1, start - window + 1), start + 1):
        path = round_dir(out, r) / DATASET_FILE
        if not path.is_file():
            raise UsageError(f"--resume: {path} (in the --window) is missing")
        datasets.append(load_dataset(path, radius)[0])
    return datasets


def _fmt(value: Any) -> str:
    return str(value) if isinstance(value, (int, np.integer)) else f"{float(value):.6f}"


# --- command line ----------------------------------------------------------------------------------
def build_parser() -> OneLineParser:
    p = OneLineParser(
        prog="python -m train.search_loop",
        description=(__doc__ or "").split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    g = p.add_argument_group("output and resuming")
    g.add_argument(
        "--out", required=True, help="directory for log.csv, tb/ and round_RR/ (checkpoint, optimizer.pt, dataset.npz)"
    )
    g.add_argument(
        "--init",
        help="round-0 checkpoint (e.g. train.imitate's OUT/epoch_NNNN); default an untrained net seeded with --seed",
    )
    g.add_argument("--logdir", help="TensorBoard directory (default OUT/tb)")
    g.add_argument(
        "--resume",
        action="store_true",
        help="continue after the highest completed OUT/round_RR, up to --rounds in all, appending to log.csv",
    )
    g.add_argument("--quiet", action="store_true", help="no progress bars or summary line")
    e = p.add_argument_group("expert (search)")
    e.add_argument(
        "--preset",
        choices=PRESETS,
        default="guided_mamcts",
        help="guided_mamcts: network prior (PUCT) and network leaf value; nn_prior_mamcts: network "
        "prior, PIBT rollouts",
    )
    e.add_argument("--iterations", type=positive(int), default=100, help="search iterations per decision")
    e.add_argument("--rounds", type=positive(int), default=3, help="rounds in all (with --resume too)")
    e.add_argument("--scenarios", type=positive(int), default=20, help="fresh scenarios per round, one episode each")
    e.add_argument(
        "--seed-start",
        type=int,
        default=SEED_START,
        help="round r uses seeds SEED_START + (r-1)*SCENARIOS ..; must be >= 2000 (the suites use "
        "POGEMA seeds 0..1999 and labmaze seeds 0..99)",
    )
    e.add_argument(
        "--seed", type=int, default=0, help="draws scenario sizes; seeds the planner, the batches and an untrained net"
    )
    add_scenario_flags(e)
    e.add_argument(
        "--max-steps", type=positive(int), default=PAPER_SETTINGS.max_episode_steps, help="episode length limit"
    )
    e.add_argument("--collision", default=PAPER_SETTINGS.collision, help="the env's collision rule")
    e.add_argument("--gamma", type=DISCOUNT, default=GAMMA, help="discount of the value target and of the search")
    add_backend_flags(e)
    e.add_argument(
        "--workers",
        type=positive(int),
        default=1,
        help="with --backend ray: CPUs of the local Ray (the local backend plays in this process)",
    )
    t = p.add_argument_group("training")
    t.add_argument("--epochs", type=positive(int), default=5, help="epochs per round")
    t.add_argument("--window", type=positive(int), default=2, help="train on the datasets of the last WINDOW rounds")
    t.add_argument(
        "--radius",
        type=int,
        default=PAPER_SETTINGS.obs_radius,
        help="observation radius of an untrained net (with --init, the checkpoint's)",
    )
    t.add_argument("--batch-size", type=positive(int), default=256)
    t.add_argument("--lr", type=positive(float), default=1e-3, help="Adam learning rate")
    t.add_argument("--value-weight", type=bounded(float, 0.0), default=1.0, help="weight of the value MSE in the loss")
    t.add_argument(
        "--threads", type=int, default=2, help="torch CPU threads for training (the search's forward passes use one)"
    )
    return p


def check_args(args: argparse.Namespace) -> None:
    check_scenario_flags(args)
    check_gamma_and_radius(args)
    if args.init is not None and not Path(args.init).is_dir():
        raise UsageError(f"--init {args.init} is not a checkpoint directory")
    check_seeds_clear_of_suites(range(args.seed_start, args.seed_start + args.rounds * args.scenarios))
    check_backend_flags(args)
    if args.workers > 1 and args.backend != "ray":
        raise UsageError("--workers > 1 needs --backend ray (the local backend plays in this process)")


if __name__ == "__main__":
    sys.exit(main())

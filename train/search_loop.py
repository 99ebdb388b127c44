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

import re
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

if __package__ in (None, ""):  # run as `python train/search_loop.py`: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from envs.settings import GAMMA, MAX_EPISODE_STEPS, PAPER_SETTINGS
from policies.features import MAX_RADIUS
from train.common import (
    BACKEND,
    SCENARIOS,
    BackendFlags,
    ScenarioFlags,
    UsageError,
    check_backend_flags,
    check_scenario_flags,
    check_seeds_clear_of_suites,
    env_settings,
    run_main,
    scenario_ranges,
)
from train.data import Rows, concat_rows, load_dataset
from train.flags import SEED_BOUNDS, FlagParser, flag, parser_for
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
from train.scenarios import ScenarioSet
from train.search_rounds import Backend, RoundPlan, play_round, saved_round
from train.supervised import epoch_generator, evaluate_losses, to_tensors, train_epoch

if TYPE_CHECKING:
    import torch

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


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), argv, check_args, run)


def run(args: Args) -> int:
    """Rounds after the last completed one (or from round 0) up to --rounds: play, train, checkpoint, log."""
    out = Path(args.out)
    flags = {k: getattr(args, k) for k in FLAGS}
    start, last = resume_point(out, flags) if args.resume else (0, None)
    net = initial_net(args.init, args.radius, args.seed) if last is None else initial_net(str(last), 0, 0, "--resume")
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


# --- rounds (their play: train.search_rounds) ------------------------------------------------------
def round_plan(args: Args, radius: int) -> RoundPlan:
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
def initial_net(init: str | None, radius: int, seed: int, flag: str = "--init") -> PolicyValueNet:
    """The `init` checkpoint (--init, or the round a --resume goes on from) or an untrained net of radius `radius`
    seeded with `seed`; a one-line `UsageError` for a checkpoint that does not load."""
    from policies.network import CheckpointError, NetConfig, PolicyValueNet, load_checkpoint

    if init is None:
        return PolicyValueNet(NetConfig(obs_radius=radius), seed=seed)
    try:
        return load_checkpoint(init)
    except CheckpointError as exc:
        raise UsageError(f"{flag}: {exc}") from None


def resume_point(out: Path, flags: dict[str, Any]) -> tuple[int, Path | None]:
    """(last completed round in OUT, its folder), checking that the seed-deciding flags match; (0, None) for a
    run stopped inside round 1 (it restarts from round 0)."""
    done = completed_rounds(out)
    if not done and (out / "log.csv").is_file():
        return 0, None
    if not done:
        raise UsageError(f"--resume: no completed round_RR checkpoint (nor log.csv) in {out}")
    path = round_dir(out, done[-1])
    saved = saved_flags(path)
    differ = [
        f"--{k.replace('_', '-')} {saved.get(k)} (now {flags[k]})"
        for k in FLAGS_FIXED_ON_RESUME
        if saved.get(k) != flags[k]
    ]
    if differ:
        raise UsageError(f"--resume: {out} was run with {', '.join(differ)}; these decide the scenario seeds")
    return done[-1], path


def saved_flags(path: Path) -> dict[str, Any]:
    """The flags a round's checkpoint recorded (its model.json read by `policies.network`'s bounded reader), or
    a one-line `UsageError` for an unreadable, oversized or malformed one."""
    from policies.network import CheckpointError, read_checkpoint_meta

    try:
        extra = read_checkpoint_meta(path).get("extra")
    except CheckpointError as exc:
        raise UsageError(f"--resume: {exc}") from None
    flags = extra.get("flags") if isinstance(extra, dict) else None
    if not isinstance(flags, dict):
        raise UsageError(f"--resume: {path / 'model.json'} records no train.search_loop flags (extra.flags)")
    return flags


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
OUTPUT, EXPERT, TRAINING = "output and resuming", "expert (search)", "training"


@dataclass(frozen=True, kw_only=True)
class Args(ScenarioFlags, BackendFlags):
    """train.search_loop's flags (`train.flags`: one field, one flag)."""

    GROUPS: ClassVar = (OUTPUT, EXPERT, SCENARIOS, BACKEND, TRAINING)

    out: Path = flag(
        help="directory for log.csv, tb/ and round_RR/ (checkpoint, optimizer.pt, dataset.npz)", group=OUTPUT
    )
    init: str | None = flag(
        None,
        help="round-0 checkpoint (e.g. train.imitate's OUT/epoch_NNNN); default an untrained net seeded with --seed",
        group=OUTPUT,
    )
    logdir: str | None = flag(None, help="TensorBoard directory (default OUT/tb)", group=OUTPUT)
    resume: bool = flag(
        False,
        help="continue after the highest completed OUT/round_RR, up to --rounds in all, appending to log.csv",
        group=OUTPUT,
    )
    quiet: bool = flag(False, help="no progress bars or summary line", group=OUTPUT)
    preset: str = flag(
        "guided_mamcts",
        help="guided_mamcts: network prior (PUCT) and network leaf value; nn_prior_mamcts: network "
        "prior, PIBT rollouts",
        choices=PRESETS,
        group=EXPERT,
    )
    iterations: int = flag(100, help="search iterations per decision", bounds=(1, None), group=EXPERT)
    rounds: int = flag(3, help="rounds in all (with --resume too)", bounds=(1, None), group=EXPERT)
    scenarios: int = flag(20, help="fresh scenarios per round, one episode each", bounds=(1, None), group=EXPERT)
    seed_start: int = flag(
        SEED_START,
        help="round r uses seeds SEED_START + (r-1)*SCENARIOS ..; must be >= 2000 (the suites use "
        "POGEMA seeds 0..1999 and labmaze seeds 0..99)",
        group=EXPERT,
    )
    seed: int = flag(
        0,
        help="draws scenario sizes; seeds the planner, the batches and an untrained net",
        bounds=SEED_BOUNDS,
        group=EXPERT,
    )
    max_steps: int = flag(
        PAPER_SETTINGS.max_episode_steps, help="episode length limit", bounds=(1, MAX_EPISODE_STEPS), group=EXPERT
    )
    collision: str = flag(PAPER_SETTINGS.collision, help="the env's collision rule", group=EXPERT)
    gamma: float = flag(GAMMA, help="discount of the value target and of the search", bounds=(0, 1), group=EXPERT)
    workers: int = flag(
        1,
        help="with --backend ray: CPUs of the local Ray (the local backend plays in this process)",
        bounds=(1, None),
        group=BACKEND,
    )
    epochs: int = flag(5, help="epochs per round", bounds=(1, None), group=TRAINING)
    window: int = flag(2, help="train on the datasets of the last WINDOW rounds", bounds=(1, None), group=TRAINING)
    radius: int = flag(
        PAPER_SETTINGS.obs_radius,
        help="observation radius of an untrained net (with --init, the checkpoint's)",
        bounds=(0, MAX_RADIUS),
        group=TRAINING,
    )
    batch_size: int = flag(256, help="minibatch size", bounds=(1, None), group=TRAINING)
    lr: float = flag(1e-3, help="Adam learning rate", bounds=(0, None), low_open=True, group=TRAINING)
    value_weight: float = flag(1.0, help="weight of the value MSE in the loss", bounds=(0, None), group=TRAINING)
    threads: int = flag(
        2,
        help="torch CPU threads for training (the search's forward passes use one)",
        bounds=(1, None),
        group=TRAINING,
    )


def build_parser() -> FlagParser[Args]:
    return parser_for(Args, "python -m train.search_loop", (__doc__ or "").split("\n\n")[0])


def check_args(args: Args) -> None:
    check_scenario_flags(args)
    if args.init is not None and not Path(args.init).is_dir():
        raise UsageError(f"--init {args.init} is not a checkpoint directory")
    check_seeds_clear_of_suites(range(args.seed_start, args.seed_start + args.rounds * args.scenarios))
    check_backend_flags(args)
    if args.workers > 1 and args.backend != "ray":
        raise UsageError("--workers > 1 needs --backend ray (the local backend plays in this process)")


if __name__ == "__main__":
    sys.exit(main())

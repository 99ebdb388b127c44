"""Imitation learning for `policies.PolicyValueNet`: an expert plays fresh POGEMA scenarios, the net learns
its moves (policy target) and the discounted team return (value target).

    python -m train.imitate --out runs/imitate --scenarios 200 --epochs 10
    python -m train.imitate --out runs/imitate --resume --epochs 20      # 10 more epochs

Dataset. Scenario i (i = 0 .. --scenarios - 1) is `envs.pogema_scenario(size=, density=, num_agents=,
seed=--seed-start + i)`; its size (8..20), density (0.1..0.35) and agent count (2..16, at most one agent
per 8 cells) are drawn from a generator seeded with --seed. The seeds start at 1,000,000 and must stay
clear of the evaluation suites' (POGEMA seeds 0..1999, labmaze seeds 0..99; `docs/suites.md`): a
--seed-start below 2000 is refused. The expert ("pibt": `policies.PIBTPolicy`; "lacam": `policies.LaCAMPolicy`; "lacam_lns": `policies.LaCAMLNSPolicy`; "mcts": the planner
--mcts-preset of `hybrid`, default "subgoal_mamcts_plus", whose root visit counts give a soft target)
plays one episode per scenario (in --workers processes; the rows do not depend on how many; with
--roll-in ALGO that algorithm moves the agents and the expert only labels the states, DAgger); for every
active agent at every step we record `policies.features.agent_features`, the expert's action, its
target distribution (one-hot for pibt and lacam, normalised visits for mcts) and the agent's own discounted arrival
reward gamma^k (k: steps until the step in which it reaches its goal; 0 if it never does; gamma 0.9), so
that (1/n) * the sum over the active agents is the team's discounted return. The dataset is saved as a
compressed .npz (OUT/dataset.npz, or --dataset PATH) and reused when that file exists. --add-dataset PATH
(repeatable) trains on the rows of earlier datasets as well: DAgger proper aggregates every round's data.

Training. Cross-entropy of the masked logits against the target distribution plus --value-weight times
the MSE of the value, Adam, shuffled minibatches from a torch.Generator seeded with (--seed, epoch), so a
resumed run draws the same batches as an uninterrupted one. Each epoch appends a row to OUT/log.csv
(epoch, loss, policy_loss, value_loss, accuracy, seconds) and writes TensorBoard scalars under --logdir.
Every --checkpoint-every epochs and at the end, `policies.save_checkpoint` writes OUT/epoch_NNNN/ with the
Adam state beside it (optimizer.pt); --resume continues from the highest epoch there. Ctrl-C saves a
checkpoint (OUT/epoch_NNNN holding the completed epoch count) and exits with status 130.
"""

from __future__ import annotations

import copy
import re
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

if __package__ in (None, ""):  # run as `python train/imitate.py`: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from envs.settings import GAMMA, MAX_EPISODE_STEPS, PAPER_SETTINGS
from policies.features import MAX_LAYER, MAX_RADIUS
from train.common import (
    SCENARIOS,
    SEED_START,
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
from train.data import Rows, aggregate_datasets, load_dataset
from train.experts import EXPERTS, DataConfig, ExpertConfig, build_dataset, dataset_meta
from train.flags import SEED_BOUNDS, FlagParser, flag, parser_for
from train.run import (
    CsvLog,
    adam,
    command_line,
    interrupted,
    latest_checkpoint,
    latest_loadable,
    progress,
    save_with_optimizer,
    set_torch_threads,
    tensorboard_writer,
)
from train.scenarios import ScenarioSet
from train.supervised import Tensors, epoch_generator, evaluate_losses, to_tensors, train_epoch

if TYPE_CHECKING:
    from policies.network import PolicyValueNet

CSV_COLUMNS = (
    "epoch",
    "loss",
    "policy_loss",
    "value_loss",
    "accuracy",
    "seconds",
    "val_loss",
    "val_policy_loss",
    "val_value_loss",
    "val_accuracy",
)  # val_*: blank without --val-scenarios
CHECKPOINT_PATTERN = re.compile(r"^epoch_(\d{4,})$")
DEFAULT_PLAYERS = ExpertConfig()  # the flags' defaults


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), argv, check_args, train)


def train(args: Args) -> int:
    """Build or load the dataset, then train for --epochs, logging and checkpointing each epoch."""
    from policies.network import NetConfig, PolicyValueNet, load_checkpoint

    out = Path(args.out)
    last = latest_checkpoint(out, CHECKPOINT_PATTERN) if args.resume else None
    if args.resume and last is None:  # checked before the dataset is built
        raise UsageError(f"--resume: no epoch_NNNN checkpoint in {out}")
    out.mkdir(parents=True, exist_ok=True)
    config = DataConfig(
        expert_config(args),
        env_settings(args, args.radius),
        args.gamma,
        args.workers,
        args.quiet,
        args.backend,
        args.address,
    )
    dataset_path = Path(args.dataset) if args.dataset else out / "dataset.npz"
    if args.dataset and args.resume and not dataset_path.is_file():
        raise UsageError(f"--dataset {dataset_path} does not exist")
    data, meta = load_or_build(dataset_path, config, training_scenarios(args), "dataset", args.reuse_dataset)
    added = [Path(p) for p in args.add_dataset]
    if added:
        data = aggregate_datasets(data, meta, dataset_path, added, args.radius)
    val_tensors = None
    if args.val_scenarios:
        val_path = dataset_path.with_name(dataset_path.stem + "-val.npz")
        val_data, _ = load_or_build(val_path, config, validation_scenarios(args), "held-out", args.reuse_dataset)
        overlap = np.intersect1d(val_data["scenario_seed"], data.get("scenario_seed", np.empty(0, np.int64)))
        if overlap.size:
            raise UsageError(f"held-out scenario seed {int(overlap[0])} is also in the training data")
        val_tensors = to_tensors(val_data)
    set_torch_threads(args.threads)
    tensors = to_tensors(data)
    size = len(tensors["action"])
    if size == 0:
        raise UsageError(f"{dataset_path} holds no samples")

    if last is None:
        net, start_epoch = (
            PolicyValueNet(
                NetConfig(obs_radius=args.radius, conv_channels=args.conv_channels, hidden=args.hidden),
                seed=args.seed,
            ),
            0,
        )
    else:

        def load(path: Path) -> tuple[PolicyValueNet, Any]:
            net = load_checkpoint(path)
            return net, adam(net, args.lr, path)

        found = latest_loadable(out, CHECKPOINT_PATTERN, load)
        if found is None:
            raise UsageError(f"--resume: no epoch_NNNN checkpoint in {out} loads (see the warnings above)")
        _, start_epoch, (net, optimizer) = found
    if last is None:
        optimizer = adam(net, args.lr)
    net.train()
    base_meta = checkpoint_meta(args, dataset_path, added, data, meta)

    def checkpoint(epoch: int) -> Path:
        return save_with_optimizer(out / f"epoch_{epoch:04d}", net, optimizer, {**base_meta, "epoch": epoch})

    writer = tensorboard_writer(out, args.logdir)
    end = start_epoch + args.epochs
    saved = start_epoch  # the newest checkpoint on disk
    unsaved: tuple[int, dict, dict] | None = None  # the last finished epoch's state, when no checkpoint holds it
    try:
        with CsvLog(out / "log.csv", CSV_COLUMNS, append=args.resume, keep_upto=start_epoch) as log:
            bar = progress(range(start_epoch, end), desc="train", unit="epoch", disable=args.quiet)
            for epoch in bar:
                began = time.perf_counter()
                means = train_epoch(
                    net,
                    optimizer,
                    tensors,
                    batch_size=args.batch_size,
                    value_weight=args.value_weight,
                    generator=epoch_generator(args.seed * 1_000_003 + epoch),
                )
                seconds = time.perf_counter() - began
                held_out = held_out_losses(net, val_tensors, args.value_weight)
                log.write(
                    dict(
                        zip(
                            CSV_COLUMNS,
                            [epoch + 1]
                            + [f"{x:.6f}" for x in means]
                            + [f"{seconds:.3f}"]
                            + [x if x == "" else f"{x:.6f}" for x in held_out],
                        )
                    )
                )
                row = dict(zip(CSV_COLUMNS, [epoch + 1, *means, seconds, *held_out]))
                for key in CSV_COLUMNS[1:5] + (CSV_COLUMNS[6:] if val_tensors is not None else ()):
                    writer.add_scalar(f"imitate/{key}", row[key], epoch + 1)
                bar.set_postfix(
                    loss=f"{means[0]:.4f}",
                    acc=f"{means[3]:.3f}",
                    **({"val_acc": f"{held_out[3]:.3f}"} if val_tensors is not None else {}),
                )
                done = epoch + 1
                if done % args.checkpoint_every == 0 or done == end:
                    checkpoint(done)
                    saved, unsaved = done, None
                else:
                    unsaved = (done, copy.deepcopy(net.state_dict()), copy.deepcopy(optimizer.state_dict()))
    except KeyboardInterrupt:  # the weights may be part-way into an epoch: only finished epochs are saved
        if unsaved is not None:
            net.load_state_dict(unsaved[1])
            optimizer.load_state_dict(unsaved[2])
            return interrupted(f"interrupted: saved {checkpoint(unsaved[0])}, the last finished epoch")
        return interrupted(f"interrupted: {out / f'epoch_{saved:04d}'} holds the last finished epoch")
    finally:
        writer.close()
    if not args.quiet:
        print(f"{size} samples, epochs {start_epoch + 1}..{end}, last checkpoint {out / f'epoch_{end:04d}'}")
    return 0


# --- the dataset -----------------------------------------------------------------------------------
def expert_config(args: Args) -> ExpertConfig:
    """The --expert, --mcts-* and --roll-in flags."""
    return ExpertConfig(
        expert=args.expert,
        seed=args.seed,
        mcts_preset=args.mcts_preset,
        mcts_iterations=args.mcts_iterations,
        mcts_checkpoint=args.mcts_checkpoint,
        roll_in=args.roll_in,
    )


def training_scenarios(args: Args) -> ScenarioSet:
    """The --scenarios training scenarios: seeds --seed-start upward, sizes drawn from --seed."""
    return ScenarioSet(
        count=args.scenarios,
        seed_start=args.seed_start,
        rng_seed=args.seed,
        ranges=scenario_ranges(args),
        labmaze_fraction=args.labmaze_fraction,
    )


def validation_scenarios(args: Args) -> ScenarioSet:
    """The --val-scenarios held-out scenarios: seeds right after the training ones, sizes from --seed + 1."""
    return replace(
        training_scenarios(args),
        count=args.val_scenarios,
        seed_start=args.seed_start + args.scenarios,
        rng_seed=args.seed + 1,
    )


def load_or_build(
    path: Path, config: DataConfig, scenarios: ScenarioSet, label: str, reuse: bool = False
) -> tuple[Rows, dict[str, Any]]:
    """The dataset at `path` if it exists, else the one `config`'s expert makes on `scenarios` (saved there).

    An existing dataset built with other flags (another expert, scenarios, rules, ...: its saved metadata
    against what these flags would build) is refused with a `UsageError` naming the differences, or, with
    `reuse` (--reuse-dataset), used with a warning."""
    specs = scenarios.specs()
    if not path.is_file():
        return build_dataset(config, specs, path, label)
    data, meta = load_dataset(path, config.settings.obs_radius)
    wanted = dataset_meta(config, specs)
    differ = [key for key in wanted if key in meta and meta[key] != wanted[key]]
    if differ:
        shown = (
            ", ".join(
                f"{key}: {_short(meta[key])} there, {_short(wanted[key])} here" for key in differ if key != "specs"
            )
            or "the same flags"
        )
        what = f"{path} was built with other flags ({shown}{'; other scenarios' if 'specs' in differ else ''})"
        if not reuse:
            raise UsageError(f"{what}; pass --reuse-dataset to train on it anyway, or name a new --dataset")
        print(f"warning: {what}; training on it (--reuse-dataset)", file=sys.stderr)
    return data, meta


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


# --- training --------------------------------------------------------------------------------------
def held_out_losses(net: PolicyValueNet, val_tensors: Tensors | None, value_weight: float) -> list[Any]:
    """The val_* columns: the net's losses on the held-out rows (blank without them)."""
    if val_tensors is None:
        return [""] * 4
    net.eval()
    losses = list(evaluate_losses(net, val_tensors, value_weight=value_weight))
    net.train()
    return losses


def checkpoint_meta(
    args: Args, dataset_path: Path, added: list[Path], data: Rows, meta: dict[str, Any]
) -> dict[str, Any]:
    """What every checkpoint's metadata records about the run besides its epoch."""
    seeds = np.unique(data.get("scenario_seed", np.empty(0, np.int64)))
    return {
        "command": command_line(),
        "dataset": str(dataset_path),
        **({"added_datasets": [str(p) for p in added]} if added else {}),
        "dataset_size": len(data["action"]),
        "expert": meta.get("expert"),
        "seed": args.seed,
        "scenario_seeds": [int(seeds.min()), int(seeds.max())] if seeds.size else [],
        "lr": args.lr,
        "batch_size": args.batch_size,
        "value_weight": args.value_weight,
        "labmaze_fraction": args.labmaze_fraction,
        "val_scenarios": args.val_scenarios,
    }


# --- command line ----------------------------------------------------------------------------------
OUTPUT, DATASET, TRAINING = "output and resuming", "dataset", "training"


@dataclass(frozen=True, kw_only=True)
class Args(ScenarioFlags, BackendFlags):
    """train.imitate's flags (`train.flags`: one field, one flag)."""

    GROUPS: ClassVar = (OUTPUT, DATASET, SCENARIOS, TRAINING)

    out: Path = flag(help="directory for dataset.npz, log.csv, tb/ and epoch_NNNN/ checkpoints", group=OUTPUT)
    dataset: str | None = flag(
        None,
        help="dataset .npz: reused when it exists, built and saved there otherwise (default OUT/dataset.npz)",
        group=OUTPUT,
    )
    reuse_dataset: bool = flag(
        False,
        help="train on an existing --dataset even if it was built with other flags (with a warning; default: refuse)",
        group=OUTPUT,
    )
    add_dataset: tuple[str, ...] = flag(
        (),
        help="an existing dataset .npz whose rows join the training data (repeatable; DAgger aggregation)",
        repeat=True,
        metavar="PATH",
        group=OUTPUT,
    )
    logdir: str | None = flag(None, help="TensorBoard directory (default OUT/tb)", group=OUTPUT)
    resume: bool = flag(
        False,
        help="continue from the highest OUT/epoch_NNNN checkpoint, weights and Adam state, appending to log.csv",
        group=OUTPUT,
    )
    checkpoint_every: int = flag(5, help="epochs between checkpoints", bounds=(1, None), group=OUTPUT)
    quiet: bool = flag(False, help="no progress bars or summary line", group=OUTPUT)
    expert: str = flag(
        DEFAULT_PLAYERS.expert,
        help="pibt: policies.PIBTPolicy (fast, one-hot targets); lacam: policies.LaCAMPolicy (a conflict-free "
        "plan to every goal, one-hot targets); mcts: a hybrid planner (--mcts-preset; slow, root visit "
        "distributions as soft targets)",
        choices=EXPERTS,
        group=DATASET,
    )
    mcts_preset: str = flag(
        DEFAULT_PLAYERS.mcts_preset,
        help="the mcts expert's hybrid preset, e.g. nn_prior_mamcts (a network preset: the shipped "
        "checkpoint unless --mcts-checkpoint)",
        group=DATASET,
    )
    mcts_iterations: int | None = flag(
        None, help="override the planner's iterations per step", bounds=(1, None), group=DATASET
    )
    mcts_checkpoint: str | None = flag(None, help="checkpoint directory of a network --mcts-preset", group=DATASET)
    roll_in: str | None = flag(
        None,
        help="DAgger: this algorithm (a `mapf-hybrid eval --algos` spec, e.g. "
        "nn_prior_mamcts:iterations=200) moves the agents and the expert only labels the states",
        metavar="ALGO",
        group=DATASET,
    )
    workers: int = flag(
        1,
        help="processes playing the expert's episodes (the dataset does not depend on it)",
        bounds=(1, None),
        group=DATASET,
    )
    scenarios: int = flag(200, help="fresh scenarios, one episode each", bounds=(1, None), group=DATASET)
    seed_start: int = flag(
        SEED_START,
        help="scenario seeds are SEED_START .. SEED_START + SCENARIOS - 1; must be >= 2000 "
        "(the suites use POGEMA seeds 0..1999 and labmaze seeds 0..99)",
        group=DATASET,
    )
    seed: int = flag(
        0, help="draws scenario sizes, the expert's and net's seeds, batches", bounds=SEED_BOUNDS, group=DATASET
    )
    labmaze_fraction: float = flag(
        0.0,
        help="share of the scenarios that are 15x15 labmaze mazes (the labmaze suite's kind, other seeds)",
        bounds=(0, 1),
        group=DATASET,
    )
    val_scenarios: int = flag(
        0,
        help="held-out scenarios (seeds after the training ones) scored after every epoch (val_* columns)",
        bounds=(0, None),
        group=DATASET,
    )
    max_steps: int = flag(
        PAPER_SETTINGS.max_episode_steps, help="episode length limit", bounds=(1, MAX_EPISODE_STEPS), group=DATASET
    )
    collision: str = flag(PAPER_SETTINGS.collision, help="the env's collision rule", group=DATASET)
    gamma: float = flag(GAMMA, help="discount of the value target", bounds=(0, 1), group=DATASET)
    radius: int = flag(
        PAPER_SETTINGS.obs_radius,
        help="observation radius (NetConfig.obs_radius)",
        bounds=(0, MAX_RADIUS),
        group=TRAINING,
    )
    conv_channels: tuple[int, int] = flag(
        (16, 32),
        help="channels of the two conv layers (NetConfig.conv_channels)",
        bounds=(1, MAX_LAYER),
        metavar=("C1", "C2"),
        group=TRAINING,
    )
    hidden: int = flag(64, help="units of the joint layer (NetConfig.hidden)", bounds=(1, MAX_LAYER), group=TRAINING)
    epochs: int = flag(10, help="epochs to run (more epochs with --resume)", bounds=(1, None), group=TRAINING)
    batch_size: int = flag(256, help="minibatch size", bounds=(1, None), group=TRAINING)
    lr: float = flag(1e-3, help="Adam learning rate", bounds=(0, None), low_open=True, group=TRAINING)
    value_weight: float = flag(1.0, help="weight of the value MSE in the loss", bounds=(0, None), group=TRAINING)
    threads: int = flag(2, help="torch CPU threads", bounds=(1, None), group=TRAINING)


def build_parser() -> FlagParser[Args]:
    return parser_for(Args, "python -m train.imitate", (__doc__ or "").split("\n\n")[0])


def check_args(args: Args) -> None:
    check_scenario_flags(args)
    check_net_size(args)
    check_expert_flags(args)
    check_backend_flags(args)
    check_seeds_clear_of_suites(range(args.seed_start, args.seed_start + args.scenarios + args.val_scenarios))
    check_players_build(args)


def check_net_size(args: Args) -> None:
    """The net --radius, --conv-channels and --hidden describe stays within NetConfig's MAX_PARAMETERS (each size
    is bounded at parse time; together they can still multiply past it)."""
    from policies.network import NetConfig

    try:
        NetConfig(obs_radius=args.radius, conv_channels=args.conv_channels, hidden=args.hidden)
    except ValueError as exc:
        raise UsageError(f"--radius, --conv-channels, --hidden: {exc}") from None


def check_expert_flags(args: Args) -> None:
    """--roll-in is an algorithm spec; --mcts-preset names a hybrid preset; --mcts-checkpoint only with a network
    one (all checked before any play)."""
    if args.roll_in is not None:
        from hybrid.eval.agents import AlgorithmError, parse_spec

        try:
            parse_spec(args.roll_in)
        except AlgorithmError as exc:
            raise UsageError(f"--roll-in: {exc}") from None
    if args.expert != "mcts":
        return
    import hybrid

    if args.mcts_preset not in hybrid.PRESETS:
        raise UsageError(f"--mcts-preset must be one of {list(hybrid.PRESETS)}, got {args.mcts_preset!r}")
    if args.mcts_checkpoint is not None and args.mcts_preset not in hybrid.NETWORK_PRESETS:
        raise UsageError(
            f"--mcts-checkpoint needs a network --mcts-preset ({list(hybrid.NETWORK_PRESETS)}), "
            f"got {args.mcts_preset!r}"
        )


def check_players_build(args: Args) -> None:
    """Build the expert and the roll-in once, so that a bad override or checkpoint is a one-line usage error
    before any play (building a net in the parent is safe for the forked workers; tests/test_guidance.py)."""
    players, settings = expert_config(args), env_settings(args, args.radius)
    try:
        players.make_expert(settings)
        players.make_roll_in(settings)
    except ValueError as exc:  # hybrid's ConfigError / AlgorithmError, policies' CheckpointError
        raise UsageError(str(exc)) from None


if __name__ == "__main__":
    sys.exit(main())

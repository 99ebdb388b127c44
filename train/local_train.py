"""Train `policies.local_net.LocalNet` on a folder of local observation-action pairs (`train.local_shards`),
streaming its shards: the decentralized policy's network (docs/decentralized.md, "Training").

    python -m train.local_train --data /work/data/local-lifelong-v1 --out runs/local-v1 --epochs 2
    python -m train.local_train --data /work/data/local-lifelong-v1 --out runs/local-v1 --epochs 2 --resume

Data. The shards the folder holds when the run starts are split once: shard k with k % --val-every == 0 is
held out for validation, the others train (the first of them in index order up to --max-pairs pairs). The split
is written to OUT/plan.json with the data's card; --resume reads it back, so a folder that has grown since
(a generation still running) does not change the run.

Training. Per batch: cross-entropy of the masked logits against the teacher's action + --value-weight x the MSE
of the value (the agent's discounted arrival), Adam. Batches come from `ShardSet.batches(batch_size, seed,
epoch, skip=...)`, a function of (--seed, epoch) alone. Every --log-every batches a row of OUT/log.csv (and
TensorBoard scalars under OUT/tb) holds the running losses, accuracy and training pairs/s; every
--checkpoint-every batches and at each epoch's end OUT/step_NNNNNNNNN/ holds the net, the Adam state and the
position (epoch, batch); the epoch's end (and every --val-interval batches, and a time box's end) also scores up
to --val-pairs held-out pairs (val_* columns). --epochs is the run's
total: --resume continues from the newest checkpoint that loads to the same batches an uninterrupted run
sees. Ctrl-C (or --max-batches / --max-minutes, a time box) saves a checkpoint at the batch it reached; Ctrl-C
then exits 130.
"""

from __future__ import annotations

import csv
import json
import re
import shlex
import shutil
import signal
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal

if __package__ in (None, ""):  # run as `python train/local_train.py`: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from train.common import UsageError, run_main
from train.flags import SEED_BOUNDS, FlagParser, flag, parser_for
from train.local_shards import Batch, ShardSet, read_card
from train.run import (
    EXIT_INTERRUPTED,
    OPTIMIZER_FILE,
    CsvLog,
    NonFiniteLoss,
    adam,
    command_line,
    latest_loadable,
    numbered_dirs,
    progress,
    set_torch_threads,
    tensorboard_dir,
)

if TYPE_CHECKING:
    import torch

    from policies.local_net import LocalNet, LocalNetConfig

PLAN_FILE = "plan.json"
CHECKPOINT_PATTERN = re.compile(r"^step_(\d{9,})$")
CSV_COLUMNS = (
    "step",
    "epoch",
    "pairs",
    "loss",
    "policy_loss",
    "value_loss",
    "accuracy",
    "pairs_per_s",
    "seconds",
    "val_loss",
    "val_policy_loss",
    "val_value_loss",
    "val_accuracy",
)
# the flags a resumed run must share with the run it continues (they fix its batches and its updates)
RESUME_FIXED = ("batch_size", "lr", "value_weight", "seed", "buffer", "val_every", "max_pairs")
OUTPUT, NET, TRAINING = "output and resuming", "network", "training"


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), argv, check_args, train)


@dataclass
class Position:
    """Where a run stands: `epoch` and `batch` (the next batch to train), `step` batches trained in all, `pairs`."""

    epoch: int = 0
    batch: int = 0
    step: int = 0
    pairs: int = 0


@dataclass
class Running:
    """Sums of the losses over the batches since the last log row."""

    loss: float = 0.0
    policy: float = 0.0
    value: float = 0.0
    correct: int = 0
    pairs: int = 0
    seconds: float = 0.0
    batches: int = 0

    def means(self) -> dict[str, float]:
        n, b = max(self.pairs, 1), max(self.batches, 1)
        return {
            "loss": self.loss / b,
            "policy_loss": self.policy / b,
            "value_loss": self.value / b,
            "accuracy": self.correct / n,
            "pairs_per_s": self.pairs / max(self.seconds, 1e-9),
        }


@dataclass
class Stop:
    """Why a run stops early: Ctrl-C (`interrupted`), or a time box reached."""

    interrupted: bool = False
    reason: str = ""
    deadline: float = float("inf")
    batches_left: float = float("inf")
    old_handler: Any = field(default=None, repr=False)

    def __enter__(self) -> Stop:
        def handler(signum: int, frame: Any) -> None:
            self.interrupted, self.reason = True, "interrupted"
            signal.signal(signal.SIGINT, self.old_handler)  # a second Ctrl-C stops at once

        self.old_handler = signal.signal(signal.SIGINT, handler)
        return self

    def __exit__(self, *exc: Any) -> None:
        signal.signal(signal.SIGINT, self.old_handler)

    def due(self) -> bool:
        """Whether to stop now (after a batch): Ctrl-C, --max-batches or --max-minutes."""
        self.batches_left -= 1
        if not self.interrupted and self.batches_left <= 0:
            self.reason = "--max-batches reached"
        elif not self.interrupted and time.monotonic() >= self.deadline:
            self.reason = "--max-minutes reached"
        return bool(self.reason)


# --- the data split ---------------------------------------------------------------------------------------------


def make_plan(args: Args) -> dict[str, Any]:
    """The run's data: the folder's card, the held-out and the training shard indices (from what exists now)."""
    every = ShardSet(args.data)
    val, train_ = [], []
    taken = 0
    for k, rows in zip(every.indices, every.rows):
        if k % args.val_every == 0:
            val.append(k)
        elif args.max_pairs is None or taken < args.max_pairs:
            train_.append(k)
            taken += rows
    if not train_:
        raise UsageError(
            f"{args.data} holds no training shard (its {len(every.indices)} shards are all held out by "
            f"--val-every {args.val_every})"
        )
    return {"data": str(args.data), "card": every.card, "val": val, "train": train_, "train_pairs": taken}


def read_plan(args: Args, out: Path) -> dict[str, Any]:
    """The plan a resumed run continues, checked against --data's card and this run's fixed flags."""
    path = out / PLAN_FILE
    if not path.is_file():
        raise UsageError(f"--resume: {path} is missing (not a train.local_train run folder)")
    plan = json.loads(path.read_text())
    if plan.get("card") != read_card(args.data):
        raise UsageError(f"--resume: {args.data} holds another data set than the one {out} was trained on")
    for name in RESUME_FIXED:
        if plan["flags"].get(name) != getattr(args, name):
            raise UsageError(
                f"--resume: --{name.replace('_', '-')} was {plan['flags'].get(name)!r} in this run, "
                f"{getattr(args, name)!r} now: resume with the same value"
            )
    return plan


# --- training ---------------------------------------------------------------------------------------------------


def net_config(args: Args) -> LocalNetConfig:
    from policies.local_net import LocalNetConfig

    return LocalNetConfig(
        radius=ShardSet(args.data).radius,
        arch=args.arch,
        channels=args.channels,
        depth=args.depth,
        hidden=args.hidden,
        heads=args.heads,
    )


def losses(net: LocalNet, batch: Any, value_weight: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """(total loss, policy loss, value loss, correct argmax count) of one batch."""
    import torch
    import torch.nn.functional as F

    spatial, scalars = torch.from_numpy(batch.spatial), torch.from_numpy(batch.scalars)
    action = torch.from_numpy(batch.action.astype(np.int64))
    target = torch.from_numpy(batch.value)
    logits, value = net(spatial, scalars)
    policy = F.cross_entropy(logits, action)
    value_loss = F.mse_loss(value, target)
    correct = int((logits.argmax(dim=1) == action).sum())
    return policy + value_weight * value_loss, policy, value_loss, correct


def validate(net: LocalNet, val: ShardSet | None, args: Args) -> dict[str, float]:
    """The losses and accuracy on up to --val-pairs held-out pairs (always the same ones); {} without any."""
    import torch

    if val is None:
        return {}
    net.eval()
    sums, seen = np.zeros(4), 0
    with torch.inference_mode():
        for batch in val.batches(4096, seed=0, epoch=0, buffer=args.buffer):
            if seen >= args.val_pairs:
                break
            keep = args.val_pairs - seen  # exactly --val-pairs pairs, the last batch cut
            batch = Batch(batch.spatial[:keep], batch.scalars[:keep], batch.action[:keep], batch.value[:keep])
            loss, policy, value, correct = losses(net, batch, args.value_weight)
            n = len(batch)
            sums += [loss.item() * n, policy.item() * n, value.item() * n, correct]
            seen += n
    net.train()
    n = max(seen, 1)
    return {
        "val_loss": sums[0] / n,
        "val_policy_loss": sums[1] / n,
        "val_value_loss": sums[2] / n,
        "val_accuracy": sums[3] / n,
    }


def save(out: Path, net: LocalNet, optimizer: torch.optim.Optimizer, at: Position, meta: dict[str, Any]) -> Path:
    """OUT/step_NNNNNNNNN: the net (`save_local`), the Adam state, the position; older ones beyond --keep go."""
    import torch

    from policies.local_net import save_local
    from policies.network import write_atomically

    path = out / f"step_{at.step:09d}"
    extra = {**meta, "epoch": at.epoch, "batch": at.batch, "step": at.step, "pairs_seen": at.pairs}
    save_local(path, net, extra)
    state = optimizer.state_dict()
    write_atomically(path / OPTIMIZER_FILE, lambda tmp: torch.save(state, tmp))
    return path


def prune(out: Path, keep: int) -> None:
    """Delete all but the newest `keep` checkpoints."""
    for _, path in numbered_dirs(out, CHECKPOINT_PATTERN)[:-keep]:
        shutil.rmtree(path, ignore_errors=True)


def load_resumed(out: Path, lr: float) -> tuple[LocalNet, torch.optim.Optimizer, Position]:
    """The newest checkpoint of `out` that loads (net, Adam state, position); older ones are tried in turn."""
    from policies.local_net import load_local

    def load(path: Path) -> tuple[LocalNet, torch.optim.Optimizer, Position]:
        net = load_local(path).train()
        optimizer = adam(net, lr, path)  # the Adam state beside it (its presence is what `needs` asks)
        extra = json.loads((path / "model.json").read_text())["extra"]
        at = Position(int(extra["epoch"]), int(extra["batch"]), int(extra["step"]), int(extra["pairs_seen"]))
        return net, optimizer, at

    found = latest_loadable(out, CHECKPOINT_PATTERN, load, needs=(OPTIMIZER_FILE,))
    if found is None:
        raise UsageError(f"--resume: no step_NNNNNNNNN checkpoint in {out} loads")
    return found[2]


class _NoWriter:
    """TensorBoard's writer where torch.utils.tensorboard is not installed."""

    def add_scalar(self, *args: Any) -> None:
        pass

    def close(self) -> None:
        pass


def tensorboard(out: Path, logdir: str | None) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        print("warning: no tensorboard installed: log.csv only", file=sys.stderr)
        return _NoWriter()
    return SummaryWriter(log_dir=str(tensorboard_dir(out, logdir)))


def epoch_batches(train_set: ShardSet, args: Args, at: Position) -> Iterator[Any]:
    """The batches of `at.epoch` from `at.batch` on (the ones before are skipped unread)."""
    return train_set.batches(args.batch_size, args.seed, at.epoch, buffer=args.buffer, skip=at.batch)


def train(args: Args) -> int:
    """Train from the start (or --resume) to --epochs, logging, checkpointing, validating at each epoch end."""
    import torch

    from policies.local_net import LocalNet

    out = Path(args.out)
    set_torch_threads(args.threads)
    if args.resume:
        plan = read_plan(args, out)
        net, optimizer, at = load_resumed(out, args.lr)
    else:
        if (out / PLAN_FILE).exists():
            raise UsageError(f"{out} already holds a run: pass --resume to continue it, or another --out")
        plan = {**make_plan(args), "flags": {name: getattr(args, name) for name in RESUME_FIXED}}
        out.mkdir(parents=True, exist_ok=True)
        (out / PLAN_FILE).write_text(json.dumps(plan, indent=1, sort_keys=True) + "\n")
        net = LocalNet(net_config(args), seed=args.seed).train()
        optimizer = adam(net, args.lr)
        at = Position()
    train_set = ShardSet(args.data, plan["train"])
    val = ShardSet(args.data, plan["val"]) if plan["val"] else None
    meta = {
        "command": command_line(),
        "data": plan["data"],
        "train_shards": plan["train"],
        "val_shards": plan["val"],
        "train_pairs": len(train_set),
        "val_split": f"shards k with k % {args.val_every} == 0",
        "flags": {name: getattr(args, name) for name in RESUME_FIXED},
        "val_pairs": min(args.val_pairs, len(val) if val else 0),
    }
    if not args.quiet:
        print(
            f"training on {len(train_set):,} pairs ({len(plan['train'])} shards); validation: shards k % "
            f"{args.val_every} == 0, {plan['val']} ({len(val) if val else 0:,} pairs, up to {args.val_pairs:,} "
            f"scored); {net.config.arch} net, {net.num_parameters():,} parameters",
            flush=True,
        )
    if at.epoch >= args.epochs:
        print(f"{out} has trained {at.epoch} epochs already (--epochs {args.epochs})", file=sys.stderr)
        return 0
    writer = tensorboard(out, args.logdir)
    per_epoch = -(-len(train_set) // args.batch_size)
    stop = Stop(deadline=time.monotonic() + 60 * (args.max_minutes or float("inf")))
    stop.batches_left = args.max_batches or float("inf")
    run = Running()
    began, total_pairs = time.perf_counter(), 0
    with CsvLog(out / "log.csv", CSV_COLUMNS, append=args.resume, keep_upto=at.step) as log, stop:
        bar = progress(
            total=per_epoch * args.epochs, initial=at.epoch * per_epoch + at.batch, unit="batch", disable=args.quiet
        )

        def record(validation: dict[str, float]) -> None:
            means = run.means() if run.batches else {}  # an epoch's end right after a row: validation only
            row = {"step": at.step, "epoch": at.epoch, "pairs": at.pairs, **means, **validation,
                   "seconds": f"{time.perf_counter() - began:.1f}"}  # fmt: skip
            log.write({k: f"{v:.6f}" if isinstance(v, float) else v for k, v in row.items()})
            for key, value in row.items():
                if key not in ("step", "epoch", "seconds") and isinstance(value, (int, float)):
                    writer.add_scalar(f"local/{key}", value, at.step)
            if means:
                bar.set_postfix(
                    loss=f"{means['loss']:.3f}", acc=f"{means['accuracy']:.3f}", pps=f"{means['pairs_per_s']:.0f}"
                )

        try:
            while at.epoch < args.epochs:
                tick = time.perf_counter()
                for batch in epoch_batches(train_set, args, at):
                    loss, policy, value, correct = losses(net, batch, args.value_weight)
                    if not torch.isfinite(loss):
                        raise NonFiniteLoss(f"the loss became {loss.item()} at step {at.step + 1}")
                    optimizer.zero_grad()
                    loss.backward()
                    optimizer.step()
                    now = time.perf_counter()
                    run.loss, run.policy, run.value = (
                        run.loss + loss.item(),
                        run.policy + policy.item(),
                        run.value + value.item(),
                    )
                    run.correct, run.pairs, run.batches = run.correct + correct, run.pairs + len(batch), run.batches + 1
                    run.seconds += now - tick
                    tick = now
                    at.batch, at.step, at.pairs = at.batch + 1, at.step + 1, at.pairs + len(batch)
                    total_pairs += len(batch)
                    bar.update(1)
                    if at.step % args.log_every == 0:
                        record({})
                        run = Running()
                    if args.val_interval and at.step % args.val_interval == 0:
                        record(validate(net, val, args))
                        run = Running()
                    if stop.due():
                        if not stop.interrupted:  # a time box: score where it stopped
                            record(validate(net, val, args))
                        path = save(out, net, optimizer, at, meta)
                        prune(out, args.keep)
                        print(f"{stop.reason}: saved {path}; --resume continues from it", file=sys.stderr)
                        return EXIT_INTERRUPTED if stop.interrupted else 0
                    if at.step % args.checkpoint_every == 0:
                        save(out, net, optimizer, at, meta)
                        prune(out, args.keep)
                at.epoch, at.batch = at.epoch + 1, 0
                record(validate(net, val, args))
                run = Running()
                save(out, net, optimizer, at, meta)
                prune(out, args.keep)
        finally:
            bar.close()
            writer.close()
    if not args.quiet:
        seconds = time.perf_counter() - began
        print(f"trained {total_pairs:,} pairs in {seconds:.0f} s ({total_pairs / max(seconds, 1e-9):,.0f} pairs/s); "
              f"{at.epoch} epochs, checkpoint {out / f'step_{at.step:09d}'}")  # fmt: skip
    return 0


def ship(checkpoint: Path, dest: Path, date: str) -> Path:
    """Copy a run's checkpoint (model.pt, model.json) and its log.csv to `dest` with a card.json: the training
    command, the data folder's card, the shards and pairs used, the last held-out scores and training pairs/s."""
    from policies.local_net import load_local

    checkpoint, dest = Path(checkpoint), Path(dest)
    run_dir = checkpoint.parent
    net = load_local(checkpoint)  # checked before anything is copied
    extra = json.loads((checkpoint / "model.json").read_text())["extra"]
    plan = json.loads((run_dir / PLAN_FILE).read_text())
    rows = list(csv.DictReader(open(run_dir / "log.csv")))
    scored = [r for r in rows if r["val_accuracy"] and int(r["step"]) <= extra["step"]]
    speeds = [float(r["pairs_per_s"]) for r in rows if r["pairs_per_s"]]
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("model.pt", "model.json"):
        shutil.copyfile(checkpoint / name, dest / name)
    shutil.copyfile(run_dir / "log.csv", dest / "log.csv")  # the training curve
    argv = shlex.split(extra["command"])
    card = {
        "name": dest.name,
        "date": date,
        "what": "policies.local_net.LocalNet of decentralized_policy (policies.local_policy), trained by imitation",
        "command": shlex.join(["python", "-m", "train.local_train", *argv[2:]]),
        "data": plan["data"],
        "data_card": plan["card"],
        "train_shards": plan["train"],
        "val_shards": plan["val"],
        "val_split": extra["val_split"],
        "pairs_used": plan["train_pairs"],
        "pairs_seen": extra["pairs_seen"],
        "position": {"epoch": extra["epoch"], "batch": extra["batch"], "step": extra["step"]},
        "val_accuracy": float(scored[-1]["val_accuracy"]) if scored else None,
        "val_policy_loss": float(scored[-1]["val_policy_loss"]) if scored else None,
        "val_value_loss": float(scored[-1]["val_value_loss"]) if scored else None,
        "val_pairs_scored": extra.get("val_pairs"),
        "training_pairs_per_s": round(sum(speeds) / len(speeds), 1) if speeds else None,
        "config": net.config.to_dict(),
        "parameters": net.num_parameters(),
    }
    (dest / "card.json").write_text(json.dumps(card, indent=1, sort_keys=True) + "\n")
    return dest


# --- command line -----------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Args:
    """train.local_train's flags (`train.flags`: one field, one flag)."""

    GROUPS: ClassVar = (OUTPUT, NET, TRAINING)

    data: Path = flag(help="a folder of local pairs (train.local_shards: card.json, shard_NNNNN/)", group=OUTPUT)
    out: Path = flag(help="run folder: plan.json, log.csv, tb/, step_NNNNNNNNN/ checkpoints", group=OUTPUT)
    resume: bool = flag(False, help="continue the run in --out from its newest checkpoint that loads", group=OUTPUT)
    checkpoint_every: int = flag(2000, help="batches between checkpoints", bounds=(1, None), group=OUTPUT)
    keep: int = flag(3, help="checkpoints kept (the newest)", bounds=(1, None), group=OUTPUT)
    log_every: int = flag(200, help="batches between log.csv rows", bounds=(1, None), group=OUTPUT)
    logdir: str | None = flag(None, help="TensorBoard directory (default OUT/tb)", group=OUTPUT)
    quiet: bool = flag(False, help="no progress bar or summary lines", group=OUTPUT)
    arch: Literal["conv", "mlp", "transformer"] = flag("mlp", help="the network (policies.local_net)", group=NET)
    channels: int = flag(16, help="conv channels / transformer token width", bounds=(1, 1024), group=NET)
    depth: int = flag(3, help="conv, MLP or encoder layers", bounds=(1, 8), group=NET)
    hidden: int = flag(
        512, help="units of the MLP's layers / of the layer before the heads", bounds=(1, 1024), group=NET
    )
    heads: int = flag(4, help="a transformer's attention heads", bounds=(1, 64), group=NET)
    epochs: int = flag(1, help="the run's epochs in all (--resume continues to it)", bounds=(1, None), group=TRAINING)
    batch_size: int = flag(512, help="minibatch size", bounds=(1, 1 << 20), group=TRAINING)
    lr: float = flag(1e-3, help="Adam learning rate", bounds=(0, 1), low_open=True, group=TRAINING)
    value_weight: float = flag(0.5, help="weight of the value MSE in the loss", bounds=(0, None), group=TRAINING)
    seed: int = flag(0, help="the net's initial weights and the batch order", bounds=SEED_BOUNDS, group=TRAINING)
    buffer: int = flag(4, help="shards read and shuffled together", bounds=(1, 256), group=TRAINING)
    val_every: int = flag(20, help="shard k is held out when k %% VAL_EVERY == 0", bounds=(2, None), group=TRAINING)
    val_pairs: int = flag(
        50_000, help="held-out pairs scored (the same ones each time)", bounds=(1, None), group=TRAINING
    )
    val_interval: int | None = flag(
        None, help="batches between held-out scores (default: at each epoch end and time box only)", bounds=(1, None),
        group=TRAINING,
    )  # fmt: skip
    max_pairs: int | None = flag(
        None, help="train on the first training shards (index order) up to this many pairs", bounds=(1, None),
        group=TRAINING,
    )  # fmt: skip
    max_batches: int | None = flag(
        None, help="stop after this many batches of this invocation (saved; --resume continues)", bounds=(1, None),
        group=TRAINING,
    )  # fmt: skip
    max_minutes: float | None = flag(
        None, help="stop after this many minutes of this invocation (saved; --resume continues)",
        bounds=(0, None), low_open=True, group=TRAINING,
    )  # fmt: skip
    threads: int = flag(1, help="torch CPU threads", bounds=(1, 64), group=TRAINING)


def build_parser() -> FlagParser[Args]:
    return parser_for(Args, "python -m train.local_train", (__doc__ or "").split("\n\n")[0])


def check_args(args: Args) -> None:
    """The folder is a data set and the net fits its radius (before anything is written)."""
    read_card(args.data)
    if args.resume and not (Path(args.out) / PLAN_FILE).is_file():
        raise UsageError(f"--resume: {Path(args.out) / PLAN_FILE} is missing (not a train.local_train run folder)")
    try:
        net_config(args)
    except ValueError as exc:
        raise UsageError(f"--arch, --channels, --depth, --hidden, --heads: {exc}") from None


if __name__ == "__main__":
    sys.exit(main())

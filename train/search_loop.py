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
import csv
import json
import re
import shlex
import shutil
import sys
import time
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as `python train/search_loop.py`: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from train.common import (EXIT_INTERRUPTED, OneLineParser, UsageError, add_scenario_flags, check_gamma_and_radius,
                          check_scenario_flags, check_seeds_clear_of_suites, positive, run_main)
from train.imitate import (OPTIMIZER_FILE, ScenarioSpec, evaluate_losses, expert_episode, load_dataset,
                           scenario_specs, to_tensors, train_epoch, vars_of)

SEED_START = 2_000_000  # clear of the suites' seeds and of train.imitate's default 1,000,000 upward
PRESETS = ("guided_mamcts", "nn_prior_mamcts")
CSV_COLUMNS = ("round", "samples", "train_samples", "isr", "csr", "episode_length", "loss_before", "loss",
               "policy_loss", "value_loss", "accuracy", "play_seconds", "train_seconds")
ROUND_PATTERN = re.compile(r"^round_(\d{2,})$")
DATASET_FILE = "dataset.npz"
FLAGS_FIXED_ON_RESUME = ("seed", "seed_start", "scenarios")  # they decide the seeds: changing them could repeat one


def round_dir(out: Path, r: int) -> Path:
    return out / f"round_{r:02d}"


def round_seed_start(args, r: int) -> int:
    """First scenario seed of round r: the rounds' seed ranges follow each other without overlap."""
    return args.seed_start + (r - 1) * args.scenarios


def round_specs(args, r: int) -> list[ScenarioSpec]:
    """Round r's scenarios: fresh seeds (see round_seed_start), sizes drawn from (--seed, r)."""
    return scenario_specs(args, seed_start=round_seed_start(args, r), rng_seed=[args.seed, r])


def completed_rounds(out: Path) -> list[int]:
    """Rounds whose checkpoint (weights, config and Adam state) is complete in OUT, ascending."""
    found = []
    for path in out.glob("round_*"):
        m = ROUND_PATTERN.match(path.name)
        if m and all((path / f).is_file() for f in ("model.pt", "model.json", OPTIMIZER_FILE, DATASET_FILE)):
            found.append(int(m.group(1)))
    return sorted(found)


# --- one round -------------------------------------------------------------------------------------
def make_expert(args, net, r: int):
    """The round's search expert: the preset guided by the current net."""
    import hybrid

    return hybrid.make_planner(args.preset, net=net, iterations=args.iterations, seed=args.seed * 1000 + r,
                               gamma=args.gamma)


def play_round(args, net, r: int, radius: int, path: Path) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Round r's episodes by the net-guided expert: (the rows, saved to `path`; mean ISR, CSR, episode length)."""
    from tqdm import tqdm

    specs = round_specs(args, r)
    expert = make_expert(args, net, r)
    parts, metrics = [], []
    bar = tqdm(specs, desc=f"round {r} play", unit="scenario", leave=False, disable=args.quiet)
    for spec in bar:
        rows, m = expert_episode(spec, expert, radius=radius, gamma=args.gamma, max_steps=args.max_steps,
                                 collision=args.collision)
        parts.append(rows)
        metrics.append(m)
        bar.set_postfix(ISR=f"{np.mean([x['ISR'] for x in metrics]):.3f}")
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    stats = {"isr": float(np.mean([m["ISR"] for m in metrics])), "csr": float(np.mean([m["CSR"] for m in metrics])),
             "episode_length": float(np.mean([m["steps"] for m in metrics]))}
    meta = {"round": r, "preset": args.preset, "iterations": args.iterations, "seed": args.seed, "init": args.init,
            "seed_start": args.seed_start, "scenarios": args.scenarios, "gamma": args.gamma, "radius": radius,
            "max_steps": args.max_steps, "collision": args.collision, "stats": stats,
            "episodes": [{**vars_of(s), **m} for s, m in zip(specs, metrics)]}
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), **data)
    return data, stats


def saved_round(args, r: int, path: Path, radius: int) -> tuple[dict[str, np.ndarray], dict[str, float]] | None:
    """A dataset saved earlier for round r by the same settings (resume), or None if there is none that fits."""
    if not path.is_file():
        return None
    data, meta = load_dataset(path, radius)
    keys = ("round", "preset", "iterations", "seed", "seed_start", "scenarios", "gamma", "max_steps", "collision")
    keys += ("init",) if r == 1 else ()  # later rounds' expert is the previous round's checkpoint
    same = {k: meta.get(k) for k in keys}
    wanted = {k: (r if k == "round" else getattr(args, k)) for k in keys}
    return (data, meta["stats"]) if same == wanted else None


def concat(datasets: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([d[k] for d in datasets]) for k in datasets[0]}


def train_round(args, net, optimizer, data: dict[str, np.ndarray], r: int, on_epoch=None) -> np.ndarray:
    """--epochs of Adam on `data` (the window's rows), batches shuffled from (--seed, r, epoch); the last
    epoch's means (loss, policy loss, value loss, accuracy)."""
    import torch

    tensors = to_tensors(data)
    net.train()
    means = np.full(4, np.nan)
    for epoch in range(args.epochs):
        generator = torch.Generator().manual_seed(args.seed * 1_000_003 + r * 1009 + epoch)
        means = train_epoch(net, optimizer, tensors, batch_size=args.batch_size, value_weight=args.value_weight,
                            generator=generator)
        if on_epoch is not None:
            on_epoch(epoch + 1, means)
    return means


# --- the loop --------------------------------------------------------------------------------------
def initial_net(args):
    """Round 0: --init's checkpoint or an untrained net seeded with --seed."""
    from policies.network import CheckpointError, NetConfig, PolicyValueNet, load_checkpoint

    if args.init is None:
        return PolicyValueNet(NetConfig(obs_radius=args.radius), seed=args.seed)
    try:
        return load_checkpoint(args.init)
    except CheckpointError as exc:
        raise UsageError(f"--init: {exc}") from None


def resume_state(args, out: Path) -> tuple[int, Any, dict | None]:
    """(last completed round, its net, the Adam state) from OUT, checking the seed-deciding flags match;
    a run stopped inside round 1 restarts from round 0 (--init or the untrained net)."""
    import torch

    from policies.network import load_checkpoint

    done = completed_rounds(out)
    if not done and (out / "log.csv").is_file():
        return 0, initial_net(args), None
    if not done:
        raise UsageError(f"--resume: no completed round_RR checkpoint (nor log.csv) in {out}")
    last = done[-1]
    path = round_dir(out, last)
    extra = json.loads((path / "model.json").read_text()).get("extra", {})
    differ = [f"--{k.replace('_', '-')} {extra.get('flags', {}).get(k)} (now {getattr(args, k)})"
              for k in FLAGS_FIXED_ON_RESUME if extra.get("flags", {}).get(k) != getattr(args, k)]
    if differ:
        raise UsageError(f"--resume: {out} was run with {', '.join(differ)}; these decide the scenario seeds")
    return last, load_checkpoint(path), torch.load(path / OPTIMIZER_FILE, weights_only=True)


def run(args) -> int:
    import torch
    from tqdm import tqdm
    from torch.utils.tensorboard import SummaryWriter

    from policies.network import save_checkpoint

    out = Path(args.out)
    start = 0
    if args.resume:
        start, net, optimizer_state = resume_state(args, out)
    else:
        net, optimizer_state = initial_net(args), None
    radius = int(net.config.obs_radius)
    optimizer = torch.optim.Adam(net.parameters(), lr=args.lr)
    if optimizer_state is not None:
        optimizer.load_state_dict(optimizer_state)
    torch.set_num_threads(max(1, args.threads))
    out.mkdir(parents=True, exist_ok=True)
    window: list[dict[str, np.ndarray]] = []  # the datasets of the last --window rounds
    for r in range(max(1, start - args.window + 1), start + 1):
        path = round_dir(out, r) / DATASET_FILE
        if not path.is_file():
            raise UsageError(f"--resume: {path} (in the --window) is missing")
        window.append(load_dataset(path, radius)[0])

    flags = {k: getattr(args, k) for k in ("preset", "iterations", "scenarios", "seed", "seed_start", "rounds",
                                            "epochs", "window", "lr", "batch_size", "value_weight", "gamma",
                                            "max_steps", "collision", "init")}
    log_path = out / "log.csv"
    new_log = not args.resume or not log_path.is_file()
    writer = SummaryWriter(log_dir=str(Path(args.logdir) if args.logdir else out / "tb"))
    r, phase = start, "play"
    try:
        with open(log_path, "w" if new_log else "a", newline="") as handle:
            log = csv.writer(handle)
            if new_log:
                log.writerow(CSV_COLUMNS)
            bar = tqdm(range(start + 1, args.rounds + 1), desc="rounds", unit="round", disable=args.quiet)
            for r in bar:
                phase = "play"
                path = round_dir(out, r) / DATASET_FILE
                began = time.perf_counter()
                found = saved_round(args, r, path, radius) if args.resume else None
                data, stats = found if found is not None else play_round(args, net, r, radius, path)
                play_seconds = time.perf_counter() - began
                window = (window + [data])[-args.window:]
                train_data = concat(window)
                loss_before = evaluate_losses(net, to_tensors(data), value_weight=args.value_weight)[0]

                phase = "train"
                began = time.perf_counter()
                epochs = tqdm(total=args.epochs, desc=f"round {r} train", unit="epoch", leave=False,
                              disable=args.quiet)
                means = train_round(args, net, optimizer, train_data, r,
                                    on_epoch=lambda e, m: (epochs.update(), epochs.set_postfix(loss=f"{m[0]:.4f}")))
                epochs.close()
                train_seconds = time.perf_counter() - began

                seeds = np.unique(data["scenario_seed"])
                row = {"round": r, "samples": len(data["action"]), "train_samples": len(train_data["action"]),
                       **stats, "loss_before": loss_before, "loss": means[0], "policy_loss": means[1],
                       "value_loss": means[2], "accuracy": means[3], "play_seconds": play_seconds,
                       "train_seconds": train_seconds}
                meta = {"command": shlex.join([sys.executable] + sys.argv), "round": r, "flags": flags,
                        "scenario_seeds": [int(seeds.min()), int(seeds.max())], "samples": row["samples"],
                        "train_samples": row["train_samples"], "window_rounds": [max(1, r - args.window + 1), r],
                        "expert": {"preset": args.preset, "iterations": args.iterations, **stats},
                        "losses": {k: float(row[k]) for k in ("loss_before", "loss", "policy_loss", "value_loss",
                                                              "accuracy")}}
                ckpt = save_checkpoint(round_dir(out, r), net, extra_meta=meta)
                torch.save(optimizer.state_dict(), ckpt / OPTIMIZER_FILE)
                shutil.rmtree(ckpt / "interrupted", ignore_errors=True)  # a resumed round's leftover
                log.writerow([_fmt(row[k]) for k in CSV_COLUMNS])
                handle.flush()
                for key in CSV_COLUMNS[1:]:
                    writer.add_scalar(f"search_loop/{key}", float(row[key]), r)
                writer.flush()
                bar.set_postfix(ISR=f"{stats['isr']:.3f}", loss=f"{means[0]:.4f}")
    except KeyboardInterrupt:
        if phase == "train":  # the round's data is saved; keep the part-trained net for inspection
            path = save_checkpoint(round_dir(out, r) / "interrupted", net,
                                   extra_meta={"round": r, "flags": flags, "interrupted": True})
            torch.save(optimizer.state_dict(), path / OPTIMIZER_FILE)
            print(f"interrupted in round {r}'s training: saved {path}; --resume redoes that round's training",
                  file=sys.stderr)
        else:
            print(f"interrupted in round {r}'s play; --resume restarts it", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        writer.close()
    if not args.quiet:
        if start >= args.rounds:
            print(f"nothing to do: {out} already holds {start} rounds (--rounds {args.rounds} in all)")
        else:
            print(f"rounds {start + 1}..{args.rounds} done, last checkpoint {round_dir(out, args.rounds)}")
    return 0


def _fmt(value) -> str:
    return str(value) if isinstance(value, (int, np.integer)) else f"{float(value):.6f}"


# --- command line ----------------------------------------------------------------------------------
def build_parser() -> OneLineParser:
    p = OneLineParser(prog="python -m train.search_loop", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    g = p.add_argument_group("output and resuming")
    g.add_argument("--out", required=True, help="directory for log.csv, tb/ and round_RR/ (checkpoint, optimizer.pt, "
                                                "dataset.npz)")
    g.add_argument("--init", help="round-0 checkpoint (e.g. train.imitate's OUT/epoch_NNNN); default an untrained "
                                  "net seeded with --seed")
    g.add_argument("--logdir", help="TensorBoard directory (default OUT/tb)")
    g.add_argument("--resume", action="store_true", help="continue after the highest completed OUT/round_RR, up to "
                                                         "--rounds in all, appending to log.csv")
    g.add_argument("--quiet", action="store_true", help="no progress bars or summary line")
    e = p.add_argument_group("expert (search)")
    e.add_argument("--preset", choices=PRESETS, default="guided_mamcts",
                   help="guided_mamcts: network prior (PUCT) and network leaf value; nn_prior_mamcts: network "
                        "prior, PIBT rollouts")
    e.add_argument("--iterations", type=positive(int), default=100, help="search iterations per decision")
    e.add_argument("--rounds", type=positive(int), default=3, help="rounds in all (with --resume too)")
    e.add_argument("--scenarios", type=positive(int), default=20, help="fresh scenarios per round, one episode each")
    e.add_argument("--seed-start", type=int, default=SEED_START,
                   help="round r uses seeds SEED_START + (r-1)*SCENARIOS ..; must be >= 2000 (the suites use "
                        "POGEMA seeds 0..1999 and labmaze seeds 0..99)")
    e.add_argument("--seed", type=int, default=0, help="draws scenario sizes; seeds the planner, the batches and "
                                                      "an untrained net")
    add_scenario_flags(e)
    e.add_argument("--max-steps", type=positive(int), default=64, help="episode length limit")
    e.add_argument("--collision", default="random_priority", help="the env's collision rule")
    e.add_argument("--gamma", type=float, default=0.9, help="discount of the value target and of the search")
    t = p.add_argument_group("training")
    t.add_argument("--epochs", type=positive(int), default=5, help="epochs per round")
    t.add_argument("--window", type=positive(int), default=2, help="train on the datasets of the last WINDOW rounds")
    t.add_argument("--radius", type=int, default=5, help="observation radius of an untrained net (with --init, "
                                                          "the checkpoint's)")
    t.add_argument("--batch-size", type=positive(int), default=256)
    t.add_argument("--lr", type=positive(float), default=1e-3, help="Adam learning rate")
    t.add_argument("--value-weight", type=float, default=1.0, help="weight of the value MSE in the loss")
    t.add_argument("--threads", type=int, default=2, help="torch CPU threads for training (the search's forward "
                                                          "passes use one)")
    return p


def check_args(args) -> None:
    check_scenario_flags(args)
    check_gamma_and_radius(args)
    if args.init is not None and not Path(args.init).is_dir():
        raise UsageError(f"--init {args.init} is not a checkpoint directory")
    check_seeds_clear_of_suites(range(args.seed_start, args.seed_start + args.rounds * args.scenarios))


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), argv, check_args, run)


if __name__ == "__main__":
    sys.exit(main())

"""Imitation learning for `policies.PolicyValueNet`: an expert plays fresh POGEMA scenarios, the net learns
its moves (policy target) and the discounted team return (value target).

    python -m train.imitate --out runs/imitate --scenarios 200 --epochs 10
    python -m train.imitate --out runs/imitate --resume --epochs 20      # 10 more epochs

Dataset. Scenario i (i = 0 .. --scenarios - 1) is `envs.pogema_scenario(size=, density=, num_agents=,
seed=--seed-start + i)`; its size (8..20), density (0.1..0.35) and agent count (2..16, at most one agent
per 8 cells) are drawn from a generator seeded with --seed. The seeds start at 1,000,000 and must stay
clear of the evaluation suites' (POGEMA seeds 0..1999, labmaze seeds 0..99; `docs/suites.md`): a
--seed-start below 2000 is refused. The expert ("pibt": `policies.PIBTPolicy`; "mcts": the planner
--mcts-preset of `hybrid`, default "subgoal_mamcts_plus", whose root visit counts give a soft target)
plays one episode per scenario (in --workers processes; the rows do not depend on how many; with
--roll-in ALGO that algorithm moves the agents and the expert only labels the states, DAgger); for every
active agent at every step we record `policies.features.agent_features`, the expert's action, its
target distribution (one-hot for pibt, normalised visits for mcts) and the agent's own discounted arrival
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

import argparse
import csv
import json
import re
import shlex
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

if __package__ in (None, ""):  # run as `python train/imitate.py`: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from train.common import (EXIT_INTERRUPTED, SEED_START, OneLineParser, UsageError, add_scenario_flags,  # noqa: F401
                          check_gamma_and_radius, check_scenario_flags, check_seeds_clear_of_suites, positive, run_main)

EXPERTS = ("pibt", "mcts")
LABMAZE_SIZE, LABMAZE_MAX_AGENTS = 15, 16  # the paper's mazes (envs.generators.labmaze_maps) and its most agents
CSV_COLUMNS = ("epoch", "loss", "policy_loss", "value_loss", "accuracy", "seconds",
               "val_loss", "val_policy_loss", "val_value_loss", "val_accuracy")  # val_*: blank without --val-scenarios
CHECKPOINT_PATTERN = re.compile(r"^epoch_(\d{4,})$")
OPTIMIZER_FILE = "optimizer.pt"


# --- dataset ---------------------------------------------------------------------------------------
MAP_KINDS = ("pogema", "labmaze")


@dataclass(frozen=True)
class ScenarioSpec:
    seed: int
    size: int
    density: float
    num_agents: int
    kind: str = "pogema"  # "pogema": random obstacles of `density`; "labmaze": a 15x15 maze of the paper's kind

    def scenario(self):
        """The scenario this spec names (the labmaze maze and placement both seeded with `seed`)."""
        import envs

        if self.kind == "labmaze":
            from envs.generators.labmaze_maps import labmaze_scenario
            return labmaze_scenario(self.seed, num_agents=self.num_agents)
        return envs.pogema_scenario(size=self.size, density=self.density, num_agents=self.num_agents, seed=self.seed)


def scenario_specs(args, seed_start: int | None = None, rng_seed=None, count: int | None = None) -> list[ScenarioSpec]:
    """`count` (default --scenarios) scenario parameters, drawn from `rng_seed` (default --seed); seeds
    `seed_start` (default --seed-start) upward; a --labmaze-fraction of them mazes. train.search_loop passes
    its own per round."""
    rng = np.random.default_rng(args.seed if rng_seed is None else rng_seed)
    first = args.seed_start if seed_start is None else seed_start
    mazes = float(getattr(args, "labmaze_fraction", 0.0))
    specs = []
    for i in range(count if count is not None else args.scenarios):
        size = int(rng.integers(args.min_size, args.max_size + 1))
        density = float(rng.uniform(args.min_density, args.max_density))
        agents = int(rng.integers(args.min_agents, args.max_agents + 1))
        if mazes > 0 and rng.uniform() < mazes:  # no extra draw without mazes: old datasets stay reproducible
            specs.append(ScenarioSpec(first + i, LABMAZE_SIZE, 0.0, max(1, min(agents, LABMAZE_MAX_AGENTS)), "labmaze"))
            continue
        specs.append(ScenarioSpec(first + i, size, round(density, 4), max(1, min(agents, size * size // 8))))
    check_seeds_clear_of_suites(s.seed for s in specs)
    return specs


def make_expert(args):
    if args.expert == "pibt":
        from policies import PIBTPolicy
        return PIBTPolicy(seed=args.seed)
    import hybrid  # optional and slow: only for --expert mcts
    overrides = {"seed": args.seed}
    if args.mcts_iterations is not None:
        overrides["iterations"] = args.mcts_iterations
    if args.mcts_checkpoint is not None:
        overrides["checkpoint"] = args.mcts_checkpoint
    return hybrid.make_planner(args.mcts_preset, **overrides)


def make_roll_in(args):
    """The --roll-in agent that moves the agents while the expert labels the states, or None (the expert moves)."""
    if args.roll_in is None:
        return None
    from hybrid.eval.agents import make_agent  # the registry of `mapf-hybrid eval`'s algorithm specs

    return make_agent(args.roll_in, seed=args.seed)


_WORKER: dict = {}  # a --workers process's args and, from its first episode on, its expert and roll-in


def _start_worker(args) -> None:
    _WORKER.update(args=args)


def _play_in_worker(spec: ScenarioSpec) -> dict[str, np.ndarray]:
    args = _WORKER["args"]
    if "expert" not in _WORKER:  # built in the first task, not the initializer: an error there reaches the parent
        _WORKER.update(expert=make_expert(args), roll_in=make_roll_in(args))
    return play_episode(spec, _WORKER["expert"], args, _WORKER["roll_in"])


def play_all(specs: list[ScenarioSpec], args, label: str) -> list[dict[str, np.ndarray]]:
    """Every spec's episode rows, in order, from --workers processes (each with its own expert). The expert is
    reset before every episode (its generator back to its seed), so the rows do not depend on --workers."""
    from tqdm import tqdm

    bar = dict(desc=f"{label} ({args.expert})", unit="scenario", total=len(specs), disable=args.quiet)
    if args.workers <= 1:
        expert, roll_in = make_expert(args), make_roll_in(args)
        return [play_episode(spec, expert, args, roll_in) for spec in tqdm(specs, **bar)]
    import multiprocessing

    # fork: the workers need no pickling of the expert; nets are built and run on one torch thread
    # (policies.network.torch_threads), so no torch thread pool is forked
    with multiprocessing.get_context("fork").Pool(args.workers, _start_worker, (args,)) as pool:
        return list(tqdm(pool.imap(_play_in_worker, specs), **bar))


def play_episode(spec: ScenarioSpec, expert, args, roll_in=None) -> dict[str, np.ndarray]:
    """One expert episode on `spec`: the per-(step, active agent) rows of the dataset."""
    return expert_episode(spec, expert, radius=args.radius, gamma=args.gamma, max_steps=args.max_steps,
                          collision=args.collision, roll_in=roll_in)[0]


def expert_episode(spec: ScenarioSpec, expert, *, radius: int, gamma: float, max_steps: int,
                   collision: str, roll_in=None) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """One expert episode on `spec`: (the dataset rows, `envs.metrics.episode_metrics` of the episode).

    Rows: for every active agent at every step, its features, the expert's action, the target
    distribution (one-hot, or the normalised root visits where an MCTS expert's tree decided) and its
    discounted arrival value; shared by train.imitate and train.search_loop. With `roll_in` (an agent
    with reset/act), it moves the agents instead of the expert (DAgger: the expert labels the states
    the roll-in policy reaches; the arrivals, hence the values, are the roll-in's).
    """
    import envs
    from envs.grid_tables import goal_distances
    from envs.metrics import episode_metrics
    from policies.features import agent_features

    scenario = spec.scenario()
    env = envs.MAPFEnv(scenario, collision=collision, max_episode_steps=max_steps, obs_radius=radius)
    env.reset(seed=spec.seed)
    expert.reset()
    if roll_in is not None:
        roll_in.reset()
    dist = goal_distances(env.world.free, env.world.goals)
    rows = {k: [] for k in ("obs", "extra", "legal", "action", "target")}
    step_of_row, agent_of_row = [], []
    arrival = np.full(env.world.num_agents, -1, dtype=np.int64)  # step in which each agent reached its goal
    t, done = 0, False
    while not done:
        state = env.get_state()
        obs, extra, legal = agent_features(env.world, state, radius, dist)
        action = np.asarray(expert.act(env), dtype=np.int64)
        target = np.zeros((len(action), 5), dtype=np.float32)
        target[np.arange(len(action)), action] = 1.0
        result = getattr(expert, "last_result", None)
        if result is not None:  # mcts: the root visit distribution where the tree decided
            visits = result.visit_counts.astype(np.float32)
            use = result.decided & (visits.sum(axis=1) > 0)
            target[use] = visits[use] / visits[use].sum(axis=1, keepdims=True)
        moved = action if roll_in is None else np.asarray(roll_in.act(env), dtype=np.int64)
        active = np.asarray(state.active, dtype=bool)
        for key, value in (("obs", obs), ("extra", extra), ("legal", legal), ("action", action), ("target", target)):
            rows[key].append(value[active])
        step_of_row.append(np.full(int(active.sum()), t, dtype=np.int64))
        agent_of_row.append(np.flatnonzero(active))
        _, _, terminated, truncated, _ = env.step(moved)
        arrival[active & ~np.asarray(env.get_state().active, dtype=bool)] = t
        t, done = t + 1, terminated or truncated
    out = {k: np.concatenate(v) for k, v in rows.items()}
    out["obs"] = out["obs"].astype(np.uint8)  # 0/1 planes: a quarter of the bytes, compresses well
    out["value"] = arrival_values(arrival, np.concatenate(agent_of_row), np.concatenate(step_of_row), gamma)
    out["scenario_seed"] = np.full(len(out["action"]), spec.seed, dtype=np.int64)
    final = env.get_state()
    return out, episode_metrics(final.arrival, final.step, max_steps)


def arrival_values(arrival: np.ndarray, agent: np.ndarray, step: np.ndarray, gamma: float) -> np.ndarray:
    """Per-row value target: gamma ** (arrival step - row step) of the row's agent, 0 if it never arrived."""
    when = arrival[agent]
    return np.where(when >= 0, float(gamma) ** np.maximum(when - step, 0), 0.0).astype(np.float32)


def validation_specs(args) -> list[ScenarioSpec]:
    """The --val-scenarios held-out scenarios: seeds right after the training ones, sizes from --seed + 1."""
    return scenario_specs(args, seed_start=args.seed_start + args.scenarios, rng_seed=args.seed + 1,
                          count=args.val_scenarios)


def build_dataset(args, path: Path, specs: list[ScenarioSpec] | None = None,
                  label: str = "dataset") -> tuple[dict[str, np.ndarray], dict]:
    """Play `specs` (default: the --scenarios training ones) with the expert, save the rows to `path` and
    return them with the metadata saved beside them (what `load_dataset` reads back)."""
    specs = scenario_specs(args) if specs is None else specs
    parts = play_all(specs, args, label)
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    meta = {"expert": args.expert, "seed": args.seed, "seed_start": specs[0].seed, "scenarios": len(specs),
            "mcts_preset": args.mcts_preset, "mcts_iterations": args.mcts_iterations,
            "mcts_checkpoint": args.mcts_checkpoint, "roll_in": args.roll_in,
            "gamma": args.gamma, "radius": args.radius, "max_steps": args.max_steps, "collision": args.collision,
            "specs": [vars_of(s) for s in specs]}
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), **data)
    return data, meta


def vars_of(spec: ScenarioSpec) -> dict:
    return {"seed": spec.seed, "size": spec.size, "density": spec.density, "num_agents": spec.num_agents,
            "kind": spec.kind}


def load_dataset(path: Path, radius: int) -> tuple[dict[str, np.ndarray], dict]:
    try:
        with np.load(path) as npz:
            data = {k: npz[k] for k in npz.files if k != "meta"}
            meta = json.loads(str(npz["meta"])) if "meta" in npz.files else {}
    except (OSError, ValueError, TypeError, AttributeError, zipfile.BadZipFile) as exc:  # not an .npz archive
        raise UsageError(f"{path} is not an imitation dataset (.npz): cannot read it ({type(exc).__name__})") from None
    missing = {"obs", "extra", "legal", "action", "target", "value"} - set(data)
    if missing:
        raise UsageError(f"{path} is not an imitation dataset: missing arrays {sorted(missing)}")
    if data["obs"].shape[-1] != 2 * radius + 1:
        raise UsageError(f"{path} holds radius-{(data['obs'].shape[-1] - 1) // 2} views, but --radius is {radius}")
    check_seeds_clear_of_suites(np.unique(data.get("scenario_seed", np.empty(0, np.int64))))
    return data, meta


def aggregate_datasets(data: dict[str, np.ndarray], meta: dict, path: Path, added: list[Path],
                       radius: int) -> dict[str, np.ndarray]:
    """`data` (read from or built at `path`, described by `meta`) with the rows of the `added` datasets appended.

    Every file must exist, appear once, hold the same arrays and share `meta`'s discount (the value targets of
    two discounts do not mix); their scenarios may overlap (another roll-in visits other states)."""
    parts = [data]
    seen = {path.resolve()}
    for extra in added:
        if not extra.is_file():
            raise UsageError(f"--add-dataset {extra} does not exist")
        if extra.resolve() in seen:
            raise UsageError(f"--add-dataset {extra} is named twice (or is --dataset itself)")
        seen.add(extra.resolve())
        rows, extra_meta = load_dataset(extra, radius)
        if set(rows) != set(data):
            raise UsageError(f"--add-dataset {extra} holds arrays {sorted(rows)}, {path} holds {sorted(data)}")
        gammas = (meta.get("gamma"), extra_meta.get("gamma"))
        if None not in gammas and gammas[0] != gammas[1]:
            raise UsageError(f"--add-dataset {extra} has value targets for gamma {gammas[1]}, {path} for {gammas[0]}")
        parts.append(rows)
    return {key: np.concatenate([part[key] for part in parts]) for key in data}


# --- training --------------------------------------------------------------------------------------
TENSOR_KEYS = ("obs", "extra", "legal", "target", "action", "value")


def to_tensors(data: dict[str, np.ndarray]) -> dict:
    """The dataset arrays the training reads, as torch tensors of the dtypes the net and losses need."""
    import torch

    dtypes = {"obs": np.float32, "extra": np.float32, "legal": bool, "target": np.float32, "action": np.int64,
              "value": np.float32}
    return {k: torch.from_numpy(data[k].astype(dtypes[k])) for k in TENSOR_KEYS}


def batch_losses(net, tensors: dict, idx, value_weight: float):
    """(loss, policy loss, value loss, correct count) of the rows `idx`: cross-entropy of the masked logits
    against the target distribution + value_weight * MSE of the value."""
    import torch

    logits, predicted = net(tensors["obs"][idx], tensors["extra"][idx], tensors["legal"][idx])
    policy_loss = -(tensors["target"][idx] * torch.log_softmax(logits, dim=1)).sum(dim=1).mean()
    value_loss = torch.mean((predicted - tensors["value"][idx]) ** 2)
    correct = (logits.argmax(dim=1) == tensors["action"][idx]).float().sum()
    return policy_loss + value_weight * value_loss, policy_loss, value_loss, correct


def train_epoch(net, optimizer, tensors: dict, *, batch_size: int, value_weight: float, generator) -> np.ndarray:
    """One pass over the dataset in minibatches shuffled by `generator`, one Adam step each; returns the
    sample-weighted means (loss, policy loss, value loss, accuracy) over the epoch's minibatches."""
    import torch

    size = len(tensors["action"])
    order = torch.randperm(size, generator=generator)
    sums = np.zeros(4)
    for lo in range(0, size, batch_size):
        idx = order[lo:lo + batch_size]
        loss, policy_loss, value_loss, correct = batch_losses(net, tensors, idx, value_weight)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        n = len(idx)
        sums += [loss.item() * n, policy_loss.item() * n, value_loss.item() * n, correct.item()]
    return sums / size


def evaluate_losses(net, tensors: dict, *, value_weight: float, batch_size: int = 4096) -> np.ndarray:
    """(loss, policy loss, value loss, accuracy) of `net` on the whole dataset, without training."""
    import torch

    size = len(tensors["action"])
    sums = np.zeros(4)
    with torch.no_grad():
        for lo in range(0, size, batch_size):
            idx = torch.arange(lo, min(lo + batch_size, size))
            loss, policy_loss, value_loss, correct = batch_losses(net, tensors, idx, value_weight)
            n = len(idx)
            sums += [loss.item() * n, policy_loss.item() * n, value_loss.item() * n, correct.item()]
    return sums / max(size, 1)


def latest_checkpoint(out: Path) -> tuple[Path, int] | None:
    found = [(int(m.group(1)), p) for p in out.glob("epoch_*") if (m := CHECKPOINT_PATTERN.match(p.name)) and p.is_dir()]
    if not found:
        return None
    epoch, path = max(found)
    return path, epoch


def train(args) -> int:
    import torch
    from tqdm import tqdm
    from torch.utils.tensorboard import SummaryWriter

    from policies.network import NetConfig, PolicyValueNet, load_checkpoint, save_checkpoint

    out = Path(args.out)
    if args.resume and latest_checkpoint(out) is None:  # checked before the dataset is built
        raise UsageError(f"--resume: no epoch_NNNN checkpoint in {out}")
    out.mkdir(parents=True, exist_ok=True)
    dataset_path = Path(args.dataset) if args.dataset else out / "dataset.npz"
    if dataset_path.is_file():
        data, meta = load_dataset(dataset_path, args.radius)
    else:
        if args.dataset and args.resume:
            raise UsageError(f"--dataset {dataset_path} does not exist")
        data, meta = build_dataset(args, dataset_path)
    added = [Path(p) for p in args.add_dataset or []]
    if added:
        data = aggregate_datasets(data, meta, dataset_path, added, args.radius)
    val_tensors = None
    if args.val_scenarios:
        val_path = dataset_path.with_name(dataset_path.stem + "-val.npz")
        if val_path.is_file():
            val_data, _ = load_dataset(val_path, args.radius)
        else:
            val_data, _ = build_dataset(args, val_path, validation_specs(args), label="held-out")
        overlap = np.intersect1d(val_data["scenario_seed"], data.get("scenario_seed", np.empty(0, np.int64)))
        if overlap.size:
            raise UsageError(f"held-out scenario seed {int(overlap[0])} is also in the training data")
        val_tensors = to_tensors(val_data)
    torch.set_num_threads(max(1, args.threads))
    tensors = to_tensors(data)
    size = len(tensors["action"])
    if size == 0:
        raise UsageError(f"{dataset_path} holds no samples")

    start_epoch = 0
    net = PolicyValueNet(NetConfig(obs_radius=args.radius, conv_channels=tuple(args.conv_channels), hidden=args.hidden),
                         seed=args.seed)
    optimizer = torch.optim.Adam(net.parameters(), lr=args.lr)
    if args.resume:
        last = latest_checkpoint(out)
        if last is None:
            raise UsageError(f"--resume: no epoch_NNNN checkpoint in {out}")
        path, start_epoch = last
        net = load_checkpoint(path)
        optimizer = torch.optim.Adam(net.parameters(), lr=args.lr)
        if (path / OPTIMIZER_FILE).is_file():
            optimizer.load_state_dict(torch.load(path / OPTIMIZER_FILE, weights_only=True))
    net.train()

    scenario_seeds = np.unique(data.get("scenario_seed", np.empty(0, np.int64)))
    base_meta = {"command": shlex.join([sys.executable] + sys.argv), "dataset": str(dataset_path),
                 **({"added_datasets": [str(p) for p in added]} if added else {}),
                 "dataset_size": size, "expert": meta.get("expert"), "seed": args.seed,
                 "scenario_seeds": [int(scenario_seeds.min()), int(scenario_seeds.max())] if scenario_seeds.size else [],
                 "lr": args.lr, "batch_size": args.batch_size, "value_weight": args.value_weight,
                 "labmaze_fraction": args.labmaze_fraction, "val_scenarios": args.val_scenarios}

    def checkpoint(epoch: int) -> Path:
        path = save_checkpoint(out / f"epoch_{epoch:04d}", net, extra_meta={**base_meta, "epoch": epoch})
        torch.save(optimizer.state_dict(), path / OPTIMIZER_FILE)
        return path

    log_path = out / "log.csv"
    new_log = not log_path.is_file() or not args.resume
    writer = SummaryWriter(log_dir=str(Path(args.logdir) if args.logdir else out / "tb"))
    epoch = start_epoch
    end = start_epoch + args.epochs
    try:
        with open(log_path, "w" if new_log else "a", newline="") as handle:
            log = csv.writer(handle)
            if new_log:
                log.writerow(CSV_COLUMNS)
            bar = tqdm(range(start_epoch, end), desc="train", unit="epoch", disable=args.quiet)
            for epoch in bar:
                began = time.perf_counter()
                generator = torch.Generator().manual_seed(args.seed * 1_000_003 + epoch)
                means = train_epoch(net, optimizer, tensors, batch_size=args.batch_size,
                                    value_weight=args.value_weight, generator=generator)
                seconds = time.perf_counter() - began
                held_out = [""] * 4
                if val_tensors is not None:
                    net.eval()
                    held_out = list(evaluate_losses(net, val_tensors, value_weight=args.value_weight))
                    net.train()
                row = dict(zip(CSV_COLUMNS, [epoch + 1, *means, seconds, *held_out]))
                log.writerow([epoch + 1] + [f"{x:.6f}" for x in means] + [f"{seconds:.3f}"]
                             + [x if x == "" else f"{x:.6f}" for x in held_out])
                handle.flush()
                for key in CSV_COLUMNS[1:5] + (CSV_COLUMNS[6:] if val_tensors is not None else ()):
                    writer.add_scalar(f"imitate/{key}", row[key], epoch + 1)
                bar.set_postfix(loss=f"{means[0]:.4f}", acc=f"{means[3]:.3f}",
                                **({"val_acc": f"{held_out[3]:.3f}"} if val_tensors is not None else {}))
                done = epoch + 1
                if done % args.checkpoint_every == 0 or done == end:
                    checkpoint(done)
            epoch = end
    except KeyboardInterrupt:
        path = checkpoint(epoch)  # `epoch` epochs completed (weights may be part-way into the next)
        print(f"interrupted: saved {path}", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        writer.close()
    if not args.quiet:
        print(f"{size} samples, epochs {start_epoch + 1}..{end}, last checkpoint {out / f'epoch_{end:04d}'}")
    return 0


# --- command line ----------------------------------------------------------------------------------
def build_parser() -> OneLineParser:
    p = OneLineParser(prog="python -m train.imitate", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    g = p.add_argument_group("output and resuming")
    g.add_argument("--out", required=True, help="directory for dataset.npz, log.csv, tb/ and epoch_NNNN/ checkpoints")
    g.add_argument("--dataset", help="dataset .npz: reused when it exists, built and saved there otherwise "
                                     "(default OUT/dataset.npz)")
    g.add_argument("--add-dataset", action="append", metavar="PATH",
                   help="an existing dataset .npz whose rows join the training data (repeatable; DAgger aggregation)")
    g.add_argument("--logdir", help="TensorBoard directory (default OUT/tb)")
    g.add_argument("--resume", action="store_true", help="continue from the highest OUT/epoch_NNNN checkpoint, "
                                                         "weights and Adam state, appending to log.csv")
    g.add_argument("--checkpoint-every", type=positive(int), default=5, help="epochs between checkpoints")
    g.add_argument("--quiet", action="store_true", help="no progress bars or summary line")
    d = p.add_argument_group("dataset")
    d.add_argument("--expert", choices=EXPERTS, default="pibt",
                   help="pibt: policies.PIBTPolicy (fast, one-hot targets); mcts: a hybrid planner (--mcts-preset; "
                        "slow, root visit distributions as soft targets)")
    d.add_argument("--mcts-preset", default="subgoal_mamcts_plus",
                   help="the mcts expert's hybrid preset, e.g. nn_prior_mamcts (a network preset: the shipped "
                        "checkpoint unless --mcts-checkpoint)")
    d.add_argument("--mcts-iterations", type=positive(int), help="override the planner's iterations per step")
    d.add_argument("--mcts-checkpoint", help="checkpoint directory of a network --mcts-preset")
    d.add_argument("--roll-in", metavar="ALGO",
                   help="DAgger: this algorithm (a `mapf-hybrid eval --algos` spec, e.g. "
                        "nn_prior_mamcts:iterations=200) moves the agents and the expert only labels the states")
    d.add_argument("--workers", type=positive(int), default=1,
                   help="processes playing the expert's episodes (the dataset does not depend on it)")
    d.add_argument("--scenarios", type=positive(int), default=200, help="fresh scenarios, one episode each")
    d.add_argument("--seed-start", type=int, default=SEED_START,
                   help="scenario seeds are SEED_START .. SEED_START + SCENARIOS - 1; must be >= 2000 "
                        "(the suites use POGEMA seeds 0..1999 and labmaze seeds 0..99)")
    d.add_argument("--seed", type=int, default=0, help="draws scenario sizes, the expert's and net's seeds, batches")
    add_scenario_flags(d)
    d.add_argument("--labmaze-fraction", type=float, default=0.0,
                   help="share of the scenarios that are 15x15 labmaze mazes (the labmaze suite's kind, other seeds)")
    d.add_argument("--val-scenarios", type=int, default=0,
                   help="held-out scenarios (seeds after the training ones) scored after every epoch (val_* columns)")
    d.add_argument("--max-steps", type=positive(int), default=64, help="episode length limit")
    d.add_argument("--collision", default="random_priority", help="the env's collision rule")
    d.add_argument("--gamma", type=float, default=0.9, help="discount of the value target")
    t = p.add_argument_group("training")
    t.add_argument("--radius", type=int, default=5, help="observation radius (NetConfig.obs_radius)")
    t.add_argument("--conv-channels", type=positive(int), nargs=2, default=[16, 32], metavar=("C1", "C2"),
                   help="channels of the two conv layers (NetConfig.conv_channels)")
    t.add_argument("--hidden", type=positive(int), default=64, help="units of the joint layer (NetConfig.hidden)")
    t.add_argument("--epochs", type=positive(int), default=10, help="epochs to run (more epochs with --resume)")
    t.add_argument("--batch-size", type=positive(int), default=256)
    t.add_argument("--lr", type=positive(float), default=1e-3, help="Adam learning rate")
    t.add_argument("--value-weight", type=float, default=1.0, help="weight of the value MSE in the loss")
    t.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    return p


def check_args(args) -> None:
    check_scenario_flags(args)
    check_gamma_and_radius(args)
    if not 0.0 <= args.labmaze_fraction <= 1.0:
        raise UsageError(f"--labmaze-fraction must be in [0, 1], got {args.labmaze_fraction}")
    if args.val_scenarios < 0:
        raise UsageError(f"--val-scenarios must be >= 0, got {args.val_scenarios}")
    check_expert_flags(args)
    check_seeds_clear_of_suites(range(args.seed_start, args.seed_start + args.scenarios + args.val_scenarios))
    check_players_build(args)


def check_expert_flags(args) -> None:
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
        raise UsageError(f"--mcts-checkpoint needs a network --mcts-preset ({list(hybrid.NETWORK_PRESETS)}), "
                         f"got {args.mcts_preset!r}")


def check_players_build(args) -> None:
    """Build the expert and the roll-in once, so that a bad override or checkpoint is a one-line usage error
    before any play (building a net in the parent is safe for the forked workers; tests/test_guidance.py)."""
    try:
        make_expert(args)
        make_roll_in(args)
    except ValueError as exc:  # hybrid's ConfigError / AlgorithmError, policies' CheckpointError
        raise UsageError(str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), argv, check_args, train)


if __name__ == "__main__":
    sys.exit(main())

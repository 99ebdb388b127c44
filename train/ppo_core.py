"""What train.ppo's two trainers share (train.ppo_single, train.ppo_shared): the flags (`Args`, checked by
`check_args`), the run folder's checkpoints (`Trainer.checkpoint`: the exported net, ppo.zip and the mode's own
state), the resume point, the logs (log.csv through `AppendingCSV`, TensorBoard, eval.csv) and the run itself
(`Trainer.train`: build or resume the model, evaluate, learn with checkpoints and Ctrl-C handling, evaluate
again). A trainer says only what differs: its env, its evaluation and what a checkpoint holds beyond the net."""

from __future__ import annotations

import re
import shlex
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, cast

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter, Logger, TensorBoardOutputFormat, filter_excluded_keys

from envs.rules import COLLISION_RULES
from envs.settings import GAMMA, MAX_EPISODE_STEPS, PAPER_SETTINGS, EnvSettings
from policies.features import MAX_RADIUS
from policies.network import PolicyValueNet
from train.common import (
    SCENARIOS,
    SEED_START,
    ScenarioFlags,
    UsageError,
    check_scenario_flags,
    check_seeds_clear_of_suites,
    env_settings,
    scenario_ranges,
)
from train.flags import SEED_BOUNDS, flag
from train.ppo_model import SB3_FILE, export_net, import_net, load_weights, new_model, read_resume_meta
from train.run import CsvLog, interrupted, latest_loadable, progress, set_torch_threads, tensorboard_dir
from train.scenarios import ScenarioRanges

OTHERS = ("pibt", "random")
CHECKPOINT_PATTERN = re.compile(r"^step_(\d{8,})$")
CSV_COLUMNS = (
    "time/total_timesteps",
    "time/iterations",
    "time/fps",
    "time/time_elapsed",
    "rollout/ep_rew_mean",
    "rollout/ep_len_mean",
    "rollout/success_rate",
    "train/loss",
    "train/policy_gradient_loss",
    "train/value_loss",
    "train/entropy_loss",
    "train/approx_kl",
    "train/clip_fraction",
    "train/explained_variance",
    "train/learning_rate",
)
# The flags left None default to the trainer's (a --shared rollout is 32 steps of every slot)
SINGLE_DEFAULTS = {"n_steps": 512, "batch_size": 64, "threads": 1}
SHARED_DEFAULTS = {"n_steps": 32, "batch_size": 2048, "threads": 2}


# --- the flags -------------------------------------------------------------------------------------
OUTPUT, ENVIRONMENT = "output and resuming", "environment"
PPO_GROUP = "PPO (ignored with --resume: the run's own, from its model.json, are used)"


@dataclass(frozen=True, kw_only=True)
class Args(ScenarioFlags):
    """train.ppo's flags (`train.flags`: one field, one flag). n_steps, batch_size, threads and radius left
    None take the trainer's defaults (`Trainer.defaults`) or the --init / resumed net's radius."""

    GROUPS: ClassVar = (OUTPUT, ENVIRONMENT, SCENARIOS, PPO_GROUP)

    out: Path = flag(help="directory for log.csv, eval.csv, tb/ and step_NNNNNNNN/ checkpoints", group=OUTPUT)
    logdir: str | None = flag(None, help="TensorBoard directory (default OUT/tb)", group=OUTPUT)
    timesteps: int = flag(
        50_000,
        help="env steps to train (more with --resume); rounded up to whole rollouts of --n-steps",
        bounds=(1, None),
        group=OUTPUT,
    )
    resume: bool = flag(
        False,
        help=f"continue from the highest complete OUT/step_NNNNNNNN/ (with {SB3_FILE}; newer incomplete ones are "
        "passed over with a warning), appending to log.csv",
        group=OUTPUT,
    )
    init: str | None = flag(
        None, help="start from this PolicyValueNet checkpoint (e.g. from train.imitate)", group=OUTPUT
    )
    checkpoint_every: int = flag(10_000, help="timesteps between checkpoints", bounds=(1, None), group=OUTPUT)
    eval_episodes: int = flag(
        50,
        help="greedy evaluation episodes on held-out scenarios before and after training (0: none)",
        bounds=(0, None),
        group=OUTPUT,
    )
    quiet: bool = flag(False, help="no progress bar or summary lines", group=OUTPUT)
    others: str = flag("pibt", help="policy of the agents that do not learn", choices=OTHERS, group=ENVIRONMENT)
    shared: bool = flag(False, help="every agent learns one shared policy (module docstring)", group=ENVIRONMENT)
    slots: int = flag(256, help="--shared: agents stepped together (VecEnv slots)", bounds=(1, None), group=ENVIRONMENT)
    curriculum: int = flag(
        0,
        help="--shared: timesteps over which agents and map side grow (0: off)",
        bounds=(0, None),
        group=ENVIRONMENT,
    )
    labmaze_fraction: float = flag(0.0, help="--shared: share of 15x15 maze episodes", bounds=(0, 1), group=ENVIRONMENT)
    eval_maps: int = flag(
        10,
        help="--shared: maps of each paper suite evaluated (16 agents; 0: none)",
        bounds=(0, None),
        group=ENVIRONMENT,
    )
    seed_start: int = flag(
        SEED_START,
        help="training scenario seeds are SEED_START .. SEED_START + SEED_COUNT - 1, evaluation ones the "
        "next SEED_COUNT; must be >= 2000 (the suites use POGEMA seeds 0..1999, labmaze 0..99)",
        group=ENVIRONMENT,
    )
    seed_count: int = flag(1_000_000, help="size of the training seed block", bounds=(1, None), group=ENVIRONMENT)
    seed: int = flag(
        0, help="seeds PPO, the env's draws and the other agents' policy", bounds=SEED_BOUNDS, group=ENVIRONMENT
    )
    max_steps: int = flag(
        PAPER_SETTINGS.max_episode_steps, help="episode length limit", bounds=(1, MAX_EPISODE_STEPS), group=ENVIRONMENT
    )
    collision: str = flag(
        PAPER_SETTINGS.collision, help="the env's collision rule", choices=tuple(COLLISION_RULES), group=ENVIRONMENT
    )
    shaping: float = flag(
        0.0,
        help="reward shaping * (BFS distance before - after) per step, added to the arrival reward",
        group=ENVIRONMENT,
    )
    radius: int | None = flag(
        None,
        help="observation radius (default 5, or the --init / resumed net's)",
        bounds=(0, MAX_RADIUS),
        group=ENVIRONMENT,
    )
    n_steps: int | None = flag(
        None, help="env steps per rollout (default 512; --shared: 32)", bounds=(2, None), group=PPO_GROUP
    )
    batch_size: int | None = flag(
        None, help="minibatch (default 64; --shared: 2048)", bounds=(2, None), group=PPO_GROUP
    )
    n_epochs: int = flag(4, help="passes over each rollout", bounds=(1, None), group=PPO_GROUP)
    lr: float = flag(3e-4, help="Adam learning rate", bounds=(0, None), low_open=True, group=PPO_GROUP)
    gamma: float = flag(GAMMA, help="discount (0.9 as train.imitate's value target)", bounds=(0, 1), group=PPO_GROUP)
    gae_lambda: float = flag(0.95, help="GAE's lambda", bounds=(0, 1), group=PPO_GROUP)
    ent_coef: float = flag(0.01, help="entropy bonus", bounds=(0, None), group=PPO_GROUP)
    clip_range: float = flag(0.2, help="PPO's clip range", bounds=(0, None), low_open=True, group=PPO_GROUP)
    threads: int | None = flag(
        None, help="torch CPU threads (default 1; --shared: 2)", bounds=(1, None), group=PPO_GROUP
    )


def check_args(args: Args) -> None:
    """The checks between flags (each flag's own range is checked at parse time)."""
    check_scenario_flags(args)
    if args.resume and args.init:
        raise UsageError("--resume and --init exclude each other (a resumed run keeps its own weights)")
    defaults = SHARED_DEFAULTS if args.shared else SINGLE_DEFAULTS
    n_steps, batch = args.n_steps or defaults["n_steps"], args.batch_size or defaults["batch_size"]
    rollout = n_steps * (args.slots if args.shared else 1)
    if args.shared and args.slots < args.max_agents:
        raise UsageError(f"--slots ({args.slots}) must hold an episode's agents (--max-agents {args.max_agents})")
    if batch > rollout:
        shown = f"--n-steps * slots ({n_steps} * {args.slots})" if args.shared else f"--n-steps ({n_steps})"
        raise UsageError(f"need --batch-size <= {shown}, got {batch}")
    check_seeds_clear_of_suites([args.seed_start])


# --- env, logs, checkpoints ------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainingEnv:
    """What the single-agent env is built from: the other agents' policy and seed, the scenario ranges, the
    size of the scenario seed block, the episodes' rules and the reward shaping."""

    others: str
    seed: int
    ranges: ScenarioRanges
    seed_count: int
    settings: EnvSettings
    shaping: float


class AppendingCSV(KVWriter):
    """SB3 logger output: one row per dump with fixed columns, appended (SB3's own CSV writer truncates).

    A resumed run (`start`: its first timestep) first drops the rows of timesteps after `start`, which the run
    it resumes wrote after its checkpoint and this one writes again; `iteration()` numbers each row across the
    runs (SB3 counts from 1 in each `learn`, which would number a resumed run's rows again from 1)."""

    def __init__(self, path: Path, append: bool, start: int, iteration: Callable[[], int]) -> None:
        self.log = CsvLog(path, CSV_COLUMNS, append, keep_upto=start)
        self.iteration = iteration

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        row = filter_excluded_keys(key_values, key_excluded, "csv")
        if "time/iterations" in row:
            row["time/iterations"] = self.iteration()
        self.log.write(row)

    def close(self) -> None:
        self.log.close()


class ProgressAndCheckpoints(BaseCallback):
    """A tqdm bar over this run's timesteps, and a checkpoint every `every` timesteps: at once, or (`boundary`)
    at the start of the next rollout, after an update, where `reseed(timesteps)` also re-seeds every generator
    so that a run resumed from there goes on exactly as this one (--shared)."""

    def __init__(
        self,
        every: int,
        save: Callable[[int], Path],
        quiet: bool,
        boundary: bool = False,
        reseed: Callable[[int], None] | None = None,
    ) -> None:
        super().__init__()
        self.every, self.save, self.quiet = every, save, quiet
        self.boundary, self.reseed = boundary, reseed
        self.bar: Any = None

    def _on_training_start(self) -> None:
        rollout = cast(PPO, self.model).n_steps * self.training_env.num_envs  # learn() stops after a whole rollout
        total = -(-(self.locals["total_timesteps"] - self.model.num_timesteps) // rollout) * rollout
        self.bar = progress(total=total, desc="ppo", unit="step", disable=self.quiet)
        self.next = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_rollout_start(self) -> None:
        if self.boundary and self.num_timesteps >= self.next:
            self.save(self.num_timesteps)
            self.next = (self.num_timesteps // self.every + 1) * self.every
        if self.reseed is not None:
            self.reseed(self.num_timesteps)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        if not self.boundary and self.num_timesteps >= self.next:
            self.save(self.num_timesteps)
            self.next += self.every
        return True

    def _on_rollout_end(self) -> None:
        episodes = self.model.ep_info_buffer
        if episodes:
            self.bar.set_postfix(
                ep_rew=f"{np.mean([e['r'] for e in episodes]):.3f}",
                success=f"{np.mean(self.model.ep_success_buffer or [0]):.2f}",
            )

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def resume_point(out: Path, extra_files: tuple[str, ...] = ()) -> tuple[Path, dict[str, Any], int]:
    """The checkpoint a --resume goes on from: the newest complete one (each newer one a killed save left
    incomplete is passed over with a warning line), its model.json and its net's observation radius (the
    env's), the config checked (policies.NetConfig's bounds) before anything is built; a one-line
    `UsageError` otherwise."""
    from policies.network import CONFIG_FILE, WEIGHTS_FILE, CheckpointError, read_checkpoint_meta, read_net_config

    needs = [CONFIG_FILE, WEIGHTS_FILE, SB3_FILE, *extra_files]
    found = latest_loadable(out, CHECKPOINT_PATTERN, lambda path: None, needs=needs)
    if found is None:
        raise UsageError(f"--resume: no complete step_NNNNNNNN checkpoint ({', '.join(needs)}) in {out}")
    path = found[0]
    try:
        return path, read_checkpoint_meta(path), read_net_config(path).obs_radius
    except CheckpointError as exc:
        raise UsageError(f"--resume: {exc}") from None


def observation_radius(flag: int | None, init: int | None, saved: int | None) -> int:
    """The env's observation radius: --radius (bounded by MAX_RADIUS at parse time; the nets' are bounded by
    NetConfig), which must match the --init net's and the resumed one's; without it theirs, else the paper's."""
    if flag is not None and init is not None and flag != init:
        raise UsageError(f"--radius {flag} differs from the --init checkpoint's obs_radius {init}")
    flag = init if init is not None else flag
    if flag is not None and saved is not None and flag != saved:
        raise UsageError(f"--radius {flag} differs from the checkpoint's obs_radius {saved}")
    return next((r for r in (saved, flag) if r is not None), PAPER_SETTINGS.obs_radius)


def load_init(path: str | None) -> PolicyValueNet | None:
    """The --init net, or None without --init; a one-line `UsageError` if it does not load."""
    from policies.network import CheckpointError, load_checkpoint

    if path is None:
        return None
    try:
        return load_checkpoint(path)
    except CheckpointError as exc:
        raise UsageError(f"--init: {exc}") from None


# --- the run -----------------------------------------------------------------------------------------
class Trainer:
    """One train.ppo run; `train.ppo_single.SingleTrainer` and `train.ppo_shared.SharedTrainer` fill in the env
    (`make_env`), what a checkpoint holds beside the net and ppo.zip (`extra_files`, `save_state`,
    `restore_state`), the evaluation (`evaluate`) and their own callbacks and metadata."""

    shared: ClassVar[bool]
    defaults: ClassVar[dict[str, int]]  # n_steps, batch_size, threads
    eval_columns: ClassVar[tuple[str, ...]]  # eval.csv's
    extra_files: ClassVar[tuple[str, ...]] = ()  # a complete checkpoint's files beside the net and ppo.zip

    def __init__(self, args: Args, argv: list[str]) -> None:
        self.args, self.argv, self.out = args, argv, Path(args.out)
        self.config: TrainingEnv
        self.env: Any
        self.model: PPO
        self.tensorboard: TensorBoardOutputFormat

    # --- what a trainer fills in
    def make_env(self) -> Any:
        """The training env (a gymnasium env or a VecEnv) for `self.config`."""
        raise NotImplementedError

    def restore_state(self, last: Path) -> None:
        """After a resume loaded the weights and counts from `last`: the rest of the run's state."""

    def save_state(self, path: Path) -> None:
        """A checkpoint's state beyond the net and ppo.zip (written last: a killed save leaves it missing)."""

    def evaluate(self) -> None:
        """Evaluate the current policy into eval.csv and TensorBoard (before training, at the end, ...)."""
        raise NotImplementedError

    def callbacks(self) -> list[BaseCallback]:
        """SB3 callbacks besides the progress and checkpoint one."""
        return []

    def prepare(self) -> None:
        """After the model and the logs are set up, before the first evaluation (e.g. the evaluation env)."""

    def reseed(self, timesteps: int) -> None:
        """--shared: re-seed every generator at each rollout's start (`ProgressAndCheckpoints.reseed`)."""

    def after_checkpoint(self) -> None:
        """Right after a checkpoint during training."""

    def meta(self) -> dict[str, Any]:
        """The mode's own entries in every checkpoint's metadata."""
        return {}

    def speed(self, seconds: float) -> str:
        """Extra words for the summary line."""
        return ""

    # --- the run both modes share
    def train(self) -> int:
        """Build or resume the PPO model, evaluate, learn for --timesteps with checkpoints, evaluate again."""
        args = self.args
        set_torch_threads(args.threads or self.defaults["threads"])
        last, saved_meta, saved_radius = resume_point(self.out, self.extra_files) if args.resume else (None, {}, None)
        init_net = load_init(args.init)
        radius = observation_radius(args.radius, None if init_net is None else init_net.config.obs_radius, saved_radius)
        self.config = TrainingEnv(
            others=args.others,
            seed=args.seed,
            ranges=scenario_ranges(args),
            seed_count=args.seed_count,
            settings=env_settings(args, radius),
            shaping=args.shaping,
        )
        self.out.mkdir(parents=True, exist_ok=True)
        self.env = self.make_env()
        if last is not None:
            settings = self.resume(last, saved_meta, radius)
        else:
            settings = self.settings()
            self.model = new_model(self.env, settings, radius, args.seed)
            if init_net is not None:
                import_net(self.model, init_net)
        start = self.model.num_timesteps
        self.open_logs(start)
        self.base_meta = self.run_meta(settings)
        self.prepare()
        return self.learn(start)

    def settings(self) -> dict[str, Any]:
        """A new run's PPO settings (the keys of `train.ppo_model.PPO_SETTINGS`) from the flags."""
        args = self.args
        return {
            "learning_rate": args.lr,
            "n_steps": args.n_steps or self.defaults["n_steps"],
            "batch_size": args.batch_size or self.defaults["batch_size"],
            "n_epochs": args.n_epochs,
            "gamma": args.gamma,
            "gae_lambda": args.gae_lambda,
            "ent_coef": args.ent_coef,
            "clip_range": args.clip_range,
        }

    def resume(self, last: Path, saved_meta: dict[str, Any], radius: int) -> dict[str, Any]:
        """The model as the checkpoint `last` left it (its own PPO settings, weights, counts and state)."""
        if bool(saved_meta.get("extra", {}).get("shared", False)) != self.shared:
            mode = "with" if self.shared else "without"
            raise UsageError(f"--resume {mode} --shared: the run in {self.out} was trained the other way")
        settings, timesteps, updates = read_resume_meta(saved_meta, last)
        self.model = new_model(self.env, settings, radius, self.args.seed)
        load_weights(self.model, last / SB3_FILE)
        self.model.num_timesteps, self.model._n_updates = timesteps, updates
        self.restore_state(last)
        return settings

    def open_logs(self, start: int) -> None:
        """log.csv (rows after `start` dropped on a resume, as eval.csv's) and TensorBoard, as SB3's logger."""
        out, model = self.out, self.model
        if self.args.resume:  # the evaluations the resumed run made after its checkpoint are made again
            CsvLog(out / "eval.csv", self.eval_columns, True, keep_upto=start).close()
        self.tensorboard = TensorBoardOutputFormat(str(tensorboard_dir(out, self.args.logdir)))
        rollout = model.n_steps * model.n_envs  # a row's iteration: the rollout its timestep count ends in
        csv_log = AppendingCSV(out / "log.csv", self.args.resume, start, lambda: -(-model.num_timesteps // rollout))
        model.set_logger(Logger(folder=None, output_formats=[csv_log, self.tensorboard]))

    def run_meta(self, settings: dict[str, Any]) -> dict[str, Any]:
        """What every checkpoint's metadata records besides its timesteps and update count."""
        args = self.args
        return {
            "command": shlex.join(["python", "-m", "train.ppo", *self.argv]),
            "seed": args.seed,
            "others": args.others,
            "init": args.init,
            "scenario_seeds": [args.seed_start, args.seed_start + args.seed_count - 1],
            "gamma": self.model.gamma,
            "shaping": args.shaping,
            "trainer": "train.ppo",
            "ppo": settings,
            "shared": self.shared,
            **self.meta(),
        }

    def checkpoint(self, timesteps: int) -> Path:
        """OUT/step_NNNNNNNN: the exported net with the run's metadata, then ppo.zip, then the mode's state."""
        from policies.network import save_checkpoint, write_atomically

        meta = {**self.base_meta, "timesteps": timesteps, "n_updates": self.model._n_updates}
        path = save_checkpoint(self.out / f"step_{timesteps:08d}", export_net(self.model), extra_meta=meta)
        write_atomically(path / SB3_FILE, self.model.save)  # before the mode's state: a killed save leaves it missing
        self.save_state(path)
        return path

    def saving(self, timesteps: int) -> Path:
        """A checkpoint during training (`ProgressAndCheckpoints.save`)."""
        path = self.checkpoint(timesteps)
        self.after_checkpoint()
        return path

    def learn(self, start: int) -> int:
        """Evaluate (a new run), learn up to --timesteps more, checkpoint and evaluate at the end; Ctrl-C saves a
        checkpoint and exits 130."""
        args, model = self.args, self.model
        reseed = self.reseed if self.shared else None
        callback = ProgressAndCheckpoints(args.checkpoint_every, self.saving, args.quiet, self.shared, reseed)
        callbacks: list[BaseCallback] = [callback, *self.callbacks()]
        began = time.perf_counter()
        try:
            if start == 0:
                self.evaluate()
            model.learn(total_timesteps=args.timesteps, callback=callbacks, log_interval=1, reset_num_timesteps=False)
        except KeyboardInterrupt:
            callback.close()
            path = self.checkpoint(model.num_timesteps)
            model.logger.close()
            return interrupted(f"interrupted: saved {path}")
        seconds = time.perf_counter() - began
        final = self.out / f"step_{model.num_timesteps:08d}"
        if not (final / SB3_FILE).is_file():
            self.checkpoint(model.num_timesteps)
        try:
            self.evaluate()
        finally:
            model.logger.close()
        if not args.quiet:
            done = model.num_timesteps - start
            print(
                f"timesteps {start}..{model.num_timesteps} ({done / seconds:.0f}/s{self.speed(seconds)}), "
                f"last checkpoint {final}"
            )
        return 0

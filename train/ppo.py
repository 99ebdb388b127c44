"""PPO (Stable-Baselines3) for `policies.PolicyValueNet`: one agent learns in `train.single_agent.SingleAgentMAPFEnv`
while the others follow PIBT (or random moves), or (`--shared`) every agent of many episodes learns one shared
policy in `train.agent_slots.AgentSlotsVecEnv`; the result exports to a checkpoint the planners load.

    python -m train.ppo --out runs/ppo --timesteps 50000
    python -m train.ppo --out runs/ppo --resume --timesteps 20000        # 20000 more
    python -m train.ppo --out runs/ppo2 --init runs/imitate/epoch_0010   # fine-tune an imitation net
    python -m train.ppo --out runs/shared --shared --timesteps 2000000 --curriculum 1000000

Shared mode (`--shared`, docs/ppo.md). The agents of as many episodes as fit in `--slots` VecEnv slots step
together, one slot per agent (parameter sharing; a finished agent's slot goes to the next episode's agents, see
train.agent_slots), so a timestep is one agent-step of one slot and the reward is each agent's own arrival
(plus --shaping). With `--curriculum T` the largest agent count and map side drawn grow from the ranges'
low ends to their high ends over the first T timesteps. Its evaluation (before training, at every checkpoint and at the end) plays the
exported net alone, greedy, for every agent: --eval-episodes held-out training-distribution scenarios and the
first --eval-maps maps of the paper's two suites at 16 agents (never trained on), into eval.csv (CSR, ISR,
EL per set), TensorBoard and curve.png (the learning curve, redrawn each time: train.curves). Checkpoints
fall on rollout boundaries and hold the VecEnv's state (slots.json), so a resumed run ends exactly as an
uninterrupted one. The PPO defaults differ (--n-steps 32, --batch-size 2048, --threads 2: a rollout of
32 * slots timesteps).

Model. SB3's PPO with `MaskedPolicy` (a `MultiInputActorCriticPolicy`): the features extractor
`PolicyValueExtractor` is the net's own conv, extra and joint modules, the policy and value MLPs are
empty (net_arch pi=[], vf=[]), so SB3's action_net and value_net are exactly the net's policy_head and
value_head and the export (`export_net`) is a weight copy. Illegal moves are masked inside the SB3
policy too (logit ILLEGAL_LOGIT), so the exported net acts as the trained policy did.

Scenarios. Training scenario seeds are drawn from --seed-start .. --seed-start + --seed-count - 1
(default 1,000,000 .. 1,999,999; below 2000 is refused: the suites use POGEMA seeds 0..1999, labmaze
0..99); the evaluation episodes (--eval-episodes, greedy actions, before and after training) use the
next block, --seed-start + --seed-count upward, so they are held out. Everything is seeded by --seed.

Outputs under --out: log.csv (one row per PPO iteration, the CSV_COLUMNS of SB3's logger), tb/
(TensorBoard), eval.csv, and every --checkpoint-every timesteps and at the end step_NNNNNNNN/ holding the
exported PolicyValueNet (`policies.save_checkpoint`, extra_meta: command, timesteps, seed, ...) and
ppo.zip (the SB3 model, for --resume). Ctrl-C saves a checkpoint and exits with status 130.
"""

from __future__ import annotations

import argparse
import math
import re
import shlex
import sys
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, cast

if __package__ in (None, ""):  # run as `python train/ppo.py`: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.distributions import Distribution
from stable_baselines3.common.logger import KVWriter, Logger, TensorBoardOutputFormat, filter_excluded_keys
from stable_baselines3.common.policies import MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from envs.rules import COLLISION_RULES
from envs.settings import GAMMA, PAPER_SETTINGS, EnvSettings
from policies.network import ILLEGAL_LOGIT, NetConfig, PolicyValueNet
from train.common import (
    DISCOUNT,
    FINITE,
    FRACTION,
    SEED_START,
    OneLineParser,
    UsageError,
    add_scenario_flags,
    argv_of,
    bounded,
    check_scenario_flags,
    check_seeds_clear_of_suites,
    env_settings,
    positive,
    run_main,
    scenario_ranges,
)
from train.run import CsvLog, interrupted, latest_checkpoint, progress, set_torch_threads, tensorboard_dir
from train.scenarios import ScenarioRanges
from train.single_agent import SingleAgentMAPFEnv

OTHERS = ("pibt", "random")
SB3_FILE = "ppo.zip"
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
EVAL_COLUMNS = ("timesteps", "episodes", "mean_reward", "success_rate", "mean_length")
SHARED_EVAL_COLUMNS = ("timesteps", "set", "episodes", "CSR", "ISR", "EL")
SHARED_EVAL_SUITES = ("cooperative-16x16", "labmaze-15x15")  # held out: the paper's suites at 16 agents
SHARED_DEFAULTS = {"n_steps": 32, "batch_size": 2048}
SINGLE_DEFAULTS = {"n_steps": 512, "batch_size": 64}
EVAL_SEED = 777  # the evaluation env's reset seed: the same episodes before and after training


# --- the model -------------------------------------------------------------------------------------
class PolicyValueExtractor(BaseFeaturesExtractor):
    """The PolicyValueNet trunk (conv, extra, joint) as SB3 features: Dict obs -> (B, hidden).

    It also keeps the last batch's legal-move mask (`self.legal`) for `MaskedPolicy`, which reads it
    right after this forward pass in every SB3 code path.
    """

    def __init__(self, observation_space: spaces.Dict, config: dict[str, Any] | None = None) -> None:
        self.config = NetConfig(**(config or {}))
        super().__init__(observation_space, features_dim=self.config.hidden)
        net = PolicyValueNet(self.config, seed=None)
        self.conv, self.extra, self.joint = net.conv, net.extra, net.joint
        self.size = 2 * self.config.obs_radius + 1
        self.legal: torch.Tensor | None = None

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        obs = observations["obs"].reshape(-1, self.config.obs_channels, self.size, self.size)
        self.legal = observations["legal"] > 0.5
        return self.joint(torch.cat([self.conv(obs), self.extra(observations["extra"])], dim=1))


class MaskedPolicy(MultiInputActorCriticPolicy):
    """SB3's Dict-observation actor-critic with illegal moves' logits set to ILLEGAL_LOGIT, as the net does."""

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Distribution:
        legal = cast(PolicyValueExtractor, self.features_extractor).legal
        assert legal is not None, "the features extractor runs first"
        logits = self.action_net(latent_pi).masked_fill(~legal, ILLEGAL_LOGIT)
        return self.action_dist.proba_distribution(action_logits=logits)


def policy_kwargs(config: NetConfig) -> dict[str, Any]:
    """SB3 policy_kwargs for MaskedPolicy: the net's trunk as the shared features extractor, empty MLPs."""
    return dict(
        features_extractor_class=PolicyValueExtractor,
        features_extractor_kwargs={"config": config.to_dict()},
        net_arch=dict(pi=[], vf=[]),
        share_features_extractor=True,
    )


def export_net(model: PPO) -> PolicyValueNet:
    """A PolicyValueNet holding a copy of the SB3 policy's weights (trunk, action_net, value_net)."""
    extractor = cast(PolicyValueExtractor, model.policy.features_extractor)
    net = PolicyValueNet(extractor.config, seed=None)
    for ours, theirs in _paired_layers(model, net):
        ours.load_state_dict(theirs.state_dict())
    return net.eval()


def import_net(model: PPO, net: PolicyValueNet) -> None:
    """Load `net`'s weights into the SB3 policy (the inverse of `export_net`), for --init."""
    for ours, theirs in _paired_layers(model, net):
        theirs.load_state_dict(ours.state_dict())


def _paired_layers(model: PPO, net: PolicyValueNet) -> list[tuple[nn.Module, nn.Module]]:
    """(net's layer, the SB3 policy's layer) for every layer the two share."""
    policy = model.policy
    extractor = cast(PolicyValueExtractor, policy.features_extractor)
    return [
        (net.conv, extractor.conv),
        (net.extra, extractor.extra),
        (net.joint, extractor.joint),
        (net.policy_head, policy.action_net),
        (net.value_head, policy.value_net),
    ]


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


def make_env(config: TrainingEnv, seed_start: int) -> SingleAgentMAPFEnv:
    """The single-agent view with `config`'s scenario distribution, seeds from `seed_start`."""
    from policies import PIBTPolicy, RandomPolicy

    r, s = config.ranges, config.settings
    scripted = PIBTPolicy if config.others == "pibt" else RandomPolicy
    others = scripted(seed=config.seed, settings=replace(s, on_target="finish"))
    return SingleAgentMAPFEnv(
        others=others,
        size=(r.min_size, r.max_size),
        density=(r.min_density, r.max_density),
        num_agents=(r.min_agents, r.max_agents),
        seed_start=seed_start,
        seed_count=config.seed_count,
        obs_radius=s.obs_radius,
        collision=s.collision,
        max_episode_steps=s.max_episode_steps,
        shaping=config.shaping,
    )


def make_shared_env(config: TrainingEnv, args: argparse.Namespace) -> Any:
    """The agent-slots VecEnv of `--shared`: --slots slots for the agents of the running episodes."""
    from train.agent_slots import AgentSlotsVecEnv

    return AgentSlotsVecEnv(
        args.slots,
        config.ranges,
        replace(config.settings, on_target="finish"),
        seed_start=args.seed_start,
        seed_count=args.seed_count,
        seed=config.seed,
        shaping=config.shaping,
        labmaze_fraction=args.labmaze_fraction,
    )


def evaluate_shared(net: PolicyValueNet, config: TrainingEnv, args: argparse.Namespace) -> list[dict[str, Any]]:
    """The net alone (greedy, every agent) on --eval-episodes held-out training scenarios (the seed block after
    training's) and on the first --eval-maps maps of the paper's suites at 16 agents: CSR, ISR, EL per set."""
    import envs
    from hybrid.eval.evaluate import run_episode
    from policies.learned import LearnedPolicy
    from train.scenarios import ScenarioSet

    settings = replace(config.settings, on_target="finish")
    agent = LearnedPolicy(net=net, settings=settings)
    sets: dict[str, list[Any]] = {}
    if args.eval_episodes:
        specs = ScenarioSet(args.eval_episodes, args.seed_start + args.seed_count, args.seed, config.ranges).specs()
        sets["held-out scenarios"] = [spec.scenario() for spec in specs]
    for name in SHARED_EVAL_SUITES if args.eval_maps else ():
        suite = envs.load_suite(name)
        sets[name] = [sc.first(16) for sc in suite.scenarios[: args.eval_maps]]
    rows = []
    for name, scenarios in sets.items():
        metrics = [run_episode(sc, agent, settings.env_kwargs(), 0).metrics for sc in scenarios]
        rows.append(
            {
                "set": name,
                "episodes": len(metrics),
                **{key: float(np.mean([m[key] for m in metrics])) for key in ("CSR", "ISR", "EL")},
            }
        )
    return rows


SLOTS_FILE = "slots.json"  # --shared: the agent-slots env and the rollout's last dones, beside ppo.zip


def save_slots(env: Any, model: PPO, path: Path) -> None:
    """Write the agent-slots env's state and SB3's last episode starts to `path`/slots.json (plain JSON)."""
    import json

    body = {"env": env.state_dict(), "episode_starts": np.asarray(model._last_episode_starts).tolist()}
    (path / SLOTS_FILE).write_text(json.dumps(body))


def load_slots(env: Any, path: Path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Restore `save_slots`' state into `env`; (the observations now, SB3's last episode starts), or a one-line
    `UsageError`."""
    import json

    try:
        body = json.loads((path / SLOTS_FILE).read_text())
        obs = env.load_state_dict(body["env"])
        starts = np.asarray(body["episode_starts"], dtype=bool)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"--resume: {path / SLOTS_FILE}: {exc}") from None
    if starts.shape != (env.num_envs,):
        raise UsageError(
            f"--resume: {path / SLOTS_FILE} was saved with {starts.shape[0]} slots, --slots is {env.num_envs}"
        )
    return obs, starts


class Curriculum(BaseCallback):
    """`--curriculum T`: the agent-slots env's difficulty follows the timesteps, 0 at 0 and 1 from T on."""

    def __init__(self, span: int) -> None:
        super().__init__()
        self.span = span

    def _on_rollout_start(self) -> None:
        cast(Any, self.training_env).set_difficulty(min(1.0, self.model.num_timesteps / self.span))

    def _on_step(self) -> bool:
        return True


class AppendingCSV(KVWriter):
    """SB3 logger output: one row per dump with fixed columns, appended (SB3's own CSV writer truncates)."""

    def __init__(self, path: Path, append: bool) -> None:
        self.log = CsvLog(path, CSV_COLUMNS, append)

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        self.log.write(filter_excluded_keys(key_values, key_excluded, "csv"))

    def close(self) -> None:
        self.log.close()


def evaluate(model: PPO, env: SingleAgentMAPFEnv, episodes: int) -> dict[str, float]:
    """Greedy (argmax) episodes of the SB3 policy on `env`, reset with EVAL_SEED first."""
    rewards, lengths, successes = [], [], []
    obs, _ = env.reset(seed=EVAL_SEED)
    for _ in range(episodes):
        total, length, done = 0.0, 0, False
        info: dict[str, Any] = {}
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(int(action))
            total, length, done = total + reward, length + 1, terminated or truncated
        rewards.append(float(total))
        lengths.append(length)
        successes.append(bool(info.get("is_success")))
        obs, _ = env.reset()
    return {
        "episodes": episodes,
        "mean_reward": float(np.mean(rewards)),
        "success_rate": float(np.mean(successes)),
        "mean_length": float(np.mean(lengths)),
    }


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


def train(args: argparse.Namespace, argv: list[str]) -> int:
    """Build or resume the PPO model, evaluate, learn for --timesteps with checkpoints, evaluate again."""
    from policies.network import CheckpointError, load_checkpoint, read_checkpoint_meta, save_checkpoint

    set_torch_threads(args.threads or (2 if args.shared else 1))
    out = Path(args.out)
    needs = [SB3_FILE, SLOTS_FILE] if args.shared else [SB3_FILE]
    last = latest_checkpoint(out, CHECKPOINT_PATTERN, needs=needs) if args.resume else None
    if args.resume and last is None:
        raise UsageError(f"--resume: no step_NNNNNNNN/{SB3_FILE} checkpoint in {out}")
    init_net = None
    if args.init:
        try:
            init_net = load_checkpoint(args.init)
        except CheckpointError as exc:
            raise UsageError(f"--init: {exc}") from None
    # the exported net beside ppo.zip records the radius the env must match
    saved_radius = None if last is None else int(read_checkpoint_meta(last[0])["config"]["obs_radius"])
    radius = observation_radius(args.radius, None if init_net is None else init_net.config.obs_radius, saved_radius)
    config = TrainingEnv(
        others=args.others,
        seed=args.seed,
        ranges=scenario_ranges(args),
        seed_count=args.seed_count,
        settings=env_settings(args, radius),
        shaping=args.shaping,
    )

    out.mkdir(parents=True, exist_ok=True)
    env = make_shared_env(config, args) if args.shared else make_env(config, args.seed_start)
    if last is not None:
        saved_meta = read_checkpoint_meta(last[0])
        if bool(saved_meta.get("extra", {}).get("shared", False)) != args.shared:
            mode = "with" if args.shared else "without"
            raise UsageError(f"--resume {mode} --shared: the run in {out} was trained the other way")
        settings, timesteps, updates = read_resume_meta(saved_meta, last[0])
        model = new_model(env, settings, radius, args.seed)
        load_weights(model, last[0] / SB3_FILE)
        model.num_timesteps, model._n_updates = timesteps, updates
        if args.shared:  # the env and the rollout's state as they were: the run goes on exactly
            model._last_obs, model._last_episode_starts = load_slots(env, last[0])
        else:
            model.set_random_seed(args.seed + model.num_timesteps)  # fresh scenarios after the resume point
    else:
        defaults = SHARED_DEFAULTS if args.shared else SINGLE_DEFAULTS
        settings = {
            "learning_rate": args.lr,
            "n_steps": args.n_steps or defaults["n_steps"],
            "batch_size": args.batch_size or defaults["batch_size"],
            "n_epochs": args.n_epochs,
            "gamma": args.gamma,
            "gae_lambda": args.gae_lambda,
            "ent_coef": args.ent_coef,
            "clip_range": args.clip_range,
        }
        model = new_model(env, settings, radius, args.seed)
        if init_net is not None:
            import_net(model, init_net)
    start = model.num_timesteps

    tensorboard = TensorBoardOutputFormat(str(tensorboard_dir(out, args.logdir)))
    model.set_logger(
        Logger(folder=None, output_formats=[AppendingCSV(out / "log.csv", append=args.resume), tensorboard])
    )
    base_meta = {
        "command": shlex.join(["python", "-m", "train.ppo", *argv]),
        "seed": args.seed,
        "others": args.others,
        "init": args.init,
        "scenario_seeds": [args.seed_start, args.seed_start + args.seed_count - 1],
        "gamma": model.gamma,
        "shaping": args.shaping,
        "trainer": "train.ppo",
        "ppo": settings,
        "shared": args.shared,
    }
    if args.shared:
        base_meta.update(slots=args.slots, curriculum=args.curriculum)

    def checkpoint(timesteps: int) -> Path:
        meta = {**base_meta, "timesteps": timesteps, "n_updates": model._n_updates}
        path = save_checkpoint(out / f"step_{timesteps:08d}", export_net(model), extra_meta=meta)
        model.save(path / SB3_FILE)
        if args.shared:
            save_slots(env, model, path)
        return path

    eval_env = make_env(config, args.seed_start + args.seed_count) if args.eval_episodes and not args.shared else None
    evaluated = [-1]  # the timesteps of the last shared evaluation (one row set per checkpoint)

    def run_eval() -> None:
        if args.shared:
            run_shared_eval()
            return
        if eval_env is None:
            return
        result = {"timesteps": model.num_timesteps, **evaluate(model, eval_env, args.eval_episodes)}
        with CsvLog(out / "eval.csv", EVAL_COLUMNS, append=True) as log:
            log.write(result)
        for key in ("mean_reward", "success_rate", "mean_length"):
            tensorboard.writer.add_scalar(f"eval/{key}", result[key], model.num_timesteps)
        tensorboard.writer.flush()
        if not args.quiet:
            print(
                f"eval at {result['timesteps']} timesteps: mean reward {result['mean_reward']:.3f}, "
                f"success {result['success_rate']:.3f}, length {result['mean_length']:.1f} "
                f"({args.eval_episodes} episodes)",
                file=sys.stderr,
            )

    def run_shared_eval() -> None:
        if evaluated[0] == model.num_timesteps:
            return
        evaluated[0] = model.num_timesteps
        rows = evaluate_shared(export_net(model), config, args)
        if not rows:  # --eval-episodes 0 and --eval-maps 0: nothing to evaluate
            return
        with CsvLog(out / "eval.csv", SHARED_EVAL_COLUMNS, append=True) as log:
            for row in rows:
                log.write({"timesteps": model.num_timesteps, **row})
                for key in ("CSR", "ISR", "EL"):
                    tensorboard.writer.add_scalar(f"eval/{row['set']}/{key}", row[key], model.num_timesteps)
        tensorboard.writer.flush()
        from train.curves import plot_eval

        plot_eval(out / "eval.csv", out / "curve.png", title=f"train.ppo --shared: {out.name}")
        if not args.quiet:
            shown = "; ".join(f"{r['set']} CSR {r['CSR']:.2f} ISR {r['ISR']:.3f}" for r in rows)
            print(f"eval at {model.num_timesteps} timesteps: {shown}", file=sys.stderr)

    def saving(timesteps: int) -> Path:
        path = checkpoint(timesteps)
        if args.shared:
            run_shared_eval()
        return path

    def reseed(timesteps: int) -> None:
        from stable_baselines3.common.utils import set_random_seed

        set_random_seed(args.seed + timesteps)

    callbacks: list[BaseCallback] = [
        ProgressAndCheckpoints(
            args.checkpoint_every, saving, args.quiet, boundary=args.shared, reseed=reseed if args.shared else None
        )
    ]
    if args.shared and args.curriculum:
        callbacks.append(Curriculum(args.curriculum))
    callback = cast(ProgressAndCheckpoints, callbacks[0])
    began = time.perf_counter()
    try:
        if start == 0:
            run_eval()
        model.learn(total_timesteps=args.timesteps, callback=callbacks, log_interval=1, reset_num_timesteps=False)
    except KeyboardInterrupt:
        callback.close()
        path = checkpoint(model.num_timesteps)
        model.logger.close()
        return interrupted(f"interrupted: saved {path}")
    seconds = time.perf_counter() - began
    final = out / f"step_{model.num_timesteps:08d}"
    if not (final / SB3_FILE).is_file():
        checkpoint(model.num_timesteps)
    try:
        run_eval()
    finally:
        model.logger.close()
    if not args.quiet:
        done = model.num_timesteps - start
        live = f", {cast(Any, env).agent_steps / seconds:.0f} live agent-steps/s" if args.shared else ""
        print(f"timesteps {start}..{model.num_timesteps} ({done / seconds:.0f}/s{live}), last checkpoint {final}")
    return 0


# The PPO settings a run records in its checkpoints' model.json ("extra": {"ppo": ...}) and a resume rebuilds
# the model from: name -> (type, lowest, highest); a learning rate or clip range of 0 is refused too.
PPO_SETTINGS: dict[str, tuple[type, float, float]] = {
    "learning_rate": (float, 0.0, 1.0),
    "n_steps": (int, 2, 10**7),
    "batch_size": (int, 2, 10**7),
    "n_epochs": (int, 1, 10**4),
    "gamma": (float, 0.0, 1.0),
    "gae_lambda": (float, 0.0, 1.0),
    "ent_coef": (float, 0.0, 1e3),
    "clip_range": (float, 0.0, 1e3),
}
# What an SB3 ppo.zip of ours holds; a resume reads only the weights (.pth, with weights_only=True).
SB3_MEMBERS = {
    "data",
    "policy.pth",
    "policy.optimizer.pth",
    "pytorch_variables.pth",
    "_stable_baselines3_version",
    "system_info.txt",
}


def read_resume_meta(meta: dict[str, Any], where: Path) -> tuple[dict[str, Any], int, int]:
    """The PPO settings, timesteps and update count a checkpoint's model.json records, each checked (type and
    range), or a one-line `UsageError`: a resume rebuilds the model from these, never from ppo.zip's pickles."""
    extra = meta.get("extra")
    if not isinstance(extra, dict):
        extra = {}
    saved = extra.get("ppo")
    if not isinstance(saved, dict):
        raise UsageError(
            f"--resume: {where / 'model.json'} records no PPO settings (a run of an older version, or not a "
            "train.ppo run); start a new run, or pass its net with --init"
        )
    settings: dict[str, Any] = {}
    for name, (kind, low, high) in PPO_SETTINGS.items():
        value = saved.get(name)
        number = float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan
        if (
            not math.isfinite(number)
            or (kind is int and not isinstance(value, int))
            or not low <= number <= high
            or (name in ("learning_rate", "clip_range") and number == 0)
        ):
            raise UsageError(
                f"--resume: {where / 'model.json'}: ppo.{name} must be {'an integer' if kind is int else 'a number'} in "
                f"[{low:g}, {high:g}], got {value!r}"
            )
        settings[name] = kind(value)
    counts = []
    for key in ("timesteps", "n_updates"):
        count = extra.get(key)
        if not isinstance(count, int) or isinstance(count, bool) or not 0 <= count < 2**53:
            raise UsageError(f"--resume: {where / 'model.json'}: {key} must be an integer >= 0, got {count!r}")
        counts.append(count)
    return settings, counts[0], counts[1]


def new_model(env: Any, settings: dict[str, Any], radius: int, seed: int) -> PPO:
    """A fresh PPO model of our masked policy with `settings` (the keys of `PPO_SETTINGS`)."""
    return PPO(
        MaskedPolicy,
        env,
        **settings,
        policy_kwargs=policy_kwargs(NetConfig(obs_radius=radius)),
        seed=seed,
        device="cpu",
        verbose=0,
    )


def load_weights(model: PPO, path: Path) -> None:
    """The policy's and optimizer's weights from an SB3 zip, read with torch's weights_only loader; a zip with
    other members, truncated or not a zip, or weights of other shapes: a one-line `UsageError`."""
    try:
        with zipfile.ZipFile(path) as archive:
            members = set(archive.namelist())
            broken = archive.testzip()
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        raise UsageError(f"--resume: {path} is not a readable zip file ({exc})") from None
    if broken is not None or not members <= SB3_MEMBERS or "policy.pth" not in members:
        what = f"a damaged member {broken!r}" if broken else f"members {sorted(members)}"
        raise UsageError(f"--resume: {path} is not a ppo.zip of train.ppo ({what})")
    try:
        model.set_parameters(str(path), exact_match=True, device="cpu")
    except Exception as exc:  # torch's weights_only unpickler and load_state_dict raise many types
        raise UsageError(
            f"--resume: {path}: its weights do not fit this run's model ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None


def observation_radius(flag: int | None, init: int | None, saved: int | None) -> int:
    """The env's observation radius: --radius, which must match the --init net's and the resumed one's;
    without it theirs, else the paper's."""
    if flag is not None and init is not None and flag != init:
        raise UsageError(f"--radius {flag} differs from the --init checkpoint's obs_radius {init}")
    flag = init if init is not None else flag
    if flag is not None and saved is not None and flag != saved:
        raise UsageError(f"--radius {flag} differs from the checkpoint's obs_radius {saved}")
    radius = next((r for r in (saved, flag) if r is not None), PAPER_SETTINGS.obs_radius)
    if radius < 0:
        raise UsageError(f"--radius must be >= 0, got {radius}")
    return radius


# --- command line ----------------------------------------------------------------------------------
def build_parser() -> OneLineParser:
    p = OneLineParser(
        prog="python -m train.ppo",
        description=(__doc__ or "").split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    g = p.add_argument_group("output and resuming")
    g.add_argument("--out", required=True, help="directory for log.csv, eval.csv, tb/ and step_NNNNNNNN/ checkpoints")
    g.add_argument("--logdir", help="TensorBoard directory (default OUT/tb)")
    g.add_argument(
        "--timesteps",
        type=positive(int),
        default=50_000,
        help="env steps to train (more with --resume); rounded up to whole rollouts of --n-steps",
    )
    g.add_argument(
        "--resume",
        action="store_true",
        help=f"continue from the highest OUT/step_NNNNNNNN/{SB3_FILE}, appending to log.csv",
    )
    g.add_argument("--init", help="start from this PolicyValueNet checkpoint (e.g. from train.imitate)")
    g.add_argument("--checkpoint-every", type=positive(int), default=10_000, help="timesteps between checkpoints")
    g.add_argument(
        "--eval-episodes",
        type=int,
        default=50,
        help="greedy evaluation episodes on held-out scenarios before and after training (0: none)",
    )
    g.add_argument("--quiet", action="store_true", help="no progress bar or summary lines")
    e = p.add_argument_group("environment")
    e.add_argument("--others", choices=OTHERS, default="pibt", help="policy of the agents that do not learn")
    e.add_argument("--shared", action="store_true", help="every agent learns one shared policy (module docstring)")
    e.add_argument("--slots", type=positive(int), default=256, help="--shared: agents stepped together (VecEnv slots)")
    e.add_argument(
        "--curriculum", type=int, default=0, help="--shared: timesteps over which agents and map side grow (0: off)"
    )
    e.add_argument("--labmaze-fraction", type=FRACTION, default=0.0, help="--shared: share of 15x15 maze episodes")
    e.add_argument(
        "--eval-maps", type=int, default=10, help="--shared: maps of each paper suite evaluated (16 agents; 0: none)"
    )
    e.add_argument(
        "--seed-start",
        type=int,
        default=SEED_START,
        help="training scenario seeds are SEED_START .. SEED_START + SEED_COUNT - 1, evaluation ones the "
        "next SEED_COUNT; must be >= 2000 (the suites use POGEMA seeds 0..1999, labmaze 0..99)",
    )
    e.add_argument("--seed-count", type=positive(int), default=1_000_000, help="size of the training seed block")
    e.add_argument("--seed", type=int, default=0, help="seeds PPO, the env's draws and the other agents' policy")
    add_scenario_flags(e)
    e.add_argument(
        "--max-steps", type=positive(int), default=PAPER_SETTINGS.max_episode_steps, help="episode length limit"
    )
    e.add_argument(
        "--collision", default=PAPER_SETTINGS.collision, choices=tuple(COLLISION_RULES), help="the env's collision rule"
    )
    e.add_argument(
        "--shaping",
        type=FINITE,
        default=0.0,
        help="reward shaping * (BFS distance before - after) per step, added to the arrival reward",
    )
    e.add_argument("--radius", type=int, help="observation radius (default 5, or the --init / resumed net's)")
    t = p.add_argument_group("PPO (ignored with --resume: the run's own, from its model.json, are used)")
    t.add_argument("--n-steps", type=positive(int), help="env steps per rollout (default 512; --shared: 32)")
    t.add_argument("--batch-size", type=positive(int), help="minibatch (default 64; --shared: 2048)")
    t.add_argument("--n-epochs", type=positive(int), default=4, help="passes over each rollout")
    t.add_argument("--lr", type=positive(float), default=3e-4, help="Adam learning rate")
    t.add_argument("--gamma", type=DISCOUNT, default=GAMMA, help="discount (0.9 as train.imitate's value target)")
    t.add_argument("--gae-lambda", type=FRACTION, default=0.95)
    t.add_argument("--ent-coef", type=bounded(float, 0.0), default=0.01, help="entropy bonus")
    t.add_argument("--clip-range", type=positive(float), default=0.2)
    t.add_argument("--threads", type=positive(int), help="torch CPU threads (default 1; --shared: 2)")
    return p


def check_args(args: argparse.Namespace) -> None:
    check_scenario_flags(args, min_size=2)
    if args.resume and args.init:
        raise UsageError("--resume and --init exclude each other (a resumed run keeps its own weights)")
    if not 0.0 <= args.gamma <= 1.0 or not 0.0 <= args.gae_lambda <= 1.0:
        raise UsageError(f"--gamma and --gae-lambda must be in [0, 1], got {args.gamma}, {args.gae_lambda}")
    if args.eval_episodes < 0:
        raise UsageError(f"--eval-episodes must be >= 0, got {args.eval_episodes}")
    defaults = SHARED_DEFAULTS if args.shared else SINGLE_DEFAULTS
    n_steps, batch = args.n_steps or defaults["n_steps"], args.batch_size or defaults["batch_size"]
    if args.shared:
        slots = args.slots
        if slots < args.max_agents:
            raise UsageError(f"--slots ({slots}) must hold an episode's agents (--max-agents {args.max_agents})")
        if n_steps < 2 or not 2 <= batch <= n_steps * slots:
            raise UsageError(f"need 2 <= --batch-size <= --n-steps * slots ({n_steps} * {slots}), got {batch}")
        if args.curriculum < 0 or args.eval_maps < 0:
            raise UsageError(f"--curriculum and --eval-maps must be >= 0, got {args.curriculum}, {args.eval_maps}")
    elif n_steps < 2 or not 2 <= batch <= n_steps:
        raise UsageError(f"need 2 <= --batch-size <= --n-steps, got {n_steps}, {batch}")
    check_seeds_clear_of_suites([args.seed_start])


def main(argv: list[str] | None = None) -> int:
    arguments = argv_of(argv)  # recorded in the checkpoints' metadata
    return run_main(build_parser(), arguments, check_args, lambda args: train(args, arguments))


if __name__ == "__main__":
    from train.ppo import main as _main  # the classes must live in `train.ppo`, not `__main__`, for ppo.zip to load

    sys.exit(_main())

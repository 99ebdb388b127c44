"""train.ppo's single-agent trainer: one agent learns in `train.single_agent.SingleAgentMAPFEnv` while the others
follow PIBT (or random moves); its evaluation plays --eval-episodes greedy episodes of the held-out seed block
(eval.csv: mean reward, success rate, mean length)."""

from __future__ import annotations

import sys
from dataclasses import replace
from typing import Any

import numpy as np
from stable_baselines3 import PPO

from train.ppo_core import SINGLE_DEFAULTS, Trainer, TrainingEnv
from train.run import CsvLog
from train.single_agent import SingleAgentMAPFEnv

EVAL_COLUMNS = ("timesteps", "episodes", "mean_reward", "success_rate", "mean_length")
EVAL_SEED = 777  # the evaluation env's reset seed: the same episodes before and after training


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


class SingleTrainer(Trainer):
    """One learning agent among scripted others (`Trainer` does the rest)."""

    shared = False
    defaults = SINGLE_DEFAULTS
    eval_columns = EVAL_COLUMNS

    def make_env(self) -> SingleAgentMAPFEnv:
        return make_env(self.config, self.args.seed_start)

    def restore_state(self, last: Any) -> None:
        self.model.set_random_seed(self.args.seed + self.model.num_timesteps)  # fresh scenarios after the resume

    def prepare(self) -> None:
        args = self.args  # the held-out seed block after training's
        self.eval_env = make_env(self.config, args.seed_start + args.seed_count) if args.eval_episodes else None

    def evaluate(self) -> None:
        if self.eval_env is None:
            return
        args, model, writer = self.args, self.model, self.tensorboard.writer
        result = {"timesteps": model.num_timesteps, **evaluate(model, self.eval_env, args.eval_episodes)}
        with CsvLog(self.out / "eval.csv", EVAL_COLUMNS, append=True) as log:
            log.write(result)
        for key in ("mean_reward", "success_rate", "mean_length"):
            writer.add_scalar(f"eval/{key}", result[key], model.num_timesteps)
        writer.flush()
        if not args.quiet:
            print(
                f"eval at {result['timesteps']} timesteps: mean reward {result['mean_reward']:.3f}, "
                f"success {result['success_rate']:.3f}, length {result['mean_length']:.1f} "
                f"({args.eval_episodes} episodes)",
                file=sys.stderr,
            )

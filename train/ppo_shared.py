"""train.ppo's shared trainer (`--shared`): every agent of as many episodes as fit in --slots learns one shared
policy in `train.agent_slots.AgentSlotsVecEnv`. Checkpoints fall on rollout boundaries and hold the VecEnv's
state (slots.json) with every generator re-seeded there, so a resumed run ends exactly as an uninterrupted one;
the evaluation (before training, at every checkpoint and at the end) plays the exported net alone, greedy, on
held-out training-distribution scenarios and on the paper's two suites at 16 agents (eval.csv, curve.png)."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from policies.network import PolicyValueNet
from train.common import UsageError
from train.ppo_core import SHARED_DEFAULTS, Args, Trainer, TrainingEnv
from train.ppo_model import export_net
from train.run import CsvLog

SHARED_EVAL_COLUMNS = ("timesteps", "set", "episodes", "CSR", "ISR", "EL")
SHARED_EVAL_SUITES = ("cooperative-16x16", "labmaze-15x15")  # held out: the paper's suites at 16 agents


def make_shared_env(config: TrainingEnv, args: Args) -> Any:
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


def evaluate_shared(net: PolicyValueNet, config: TrainingEnv, args: Args) -> list[dict[str, Any]]:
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
        metrics = [run_episode(sc, agent, settings, 0).metrics for sc in scenarios]
        rows.append(
            {
                "set": name,
                "episodes": len(metrics),
                **{key: float(np.mean([m[key] for m in metrics])) for key in ("CSR", "ISR", "EL")},
            }
        )
    return rows


SLOTS_FILE = "slots.json"  # --shared: the agent-slots env and the rollout's last dones, beside ppo.zip
SLOTS_BYTES = 2**14  # the most bytes of slots.json a slot may take (an episode's record and an agent's state)


def save_slots(env: Any, model: PPO, path: Path) -> None:
    """Write the agent-slots env's state and SB3's last episode starts to `path`/slots.json (plain JSON)."""
    import json

    from policies.network import write_atomically

    body = json.dumps({"env": env.state_dict(), "episode_starts": np.asarray(model._last_episode_starts).tolist()})
    write_atomically(path / SLOTS_FILE, lambda tmp: tmp.write_text(body))


def load_slots(env: Any, path: Path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Restore `save_slots`' state into `env`; (the observations now, SB3's last episode starts), or a one-line
    `UsageError`."""
    import json

    try:
        size, limit = (path / SLOTS_FILE).stat().st_size, SLOTS_BYTES * (1 + env.num_envs)
        if size > limit:  # read before anything else: a few hundred bytes per slot
            raise ValueError(f"it holds {size:,} bytes, more than {env.num_envs} slots can need ({limit:,})")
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


class SharedTrainer(Trainer):
    """Every agent learns one policy in the agent-slots VecEnv (`Trainer` does the rest)."""

    shared = True
    defaults = SHARED_DEFAULTS
    eval_columns = SHARED_EVAL_COLUMNS
    extra_files = (SLOTS_FILE,)
    evaluated = -1  # the timesteps of the last evaluation (one row set per checkpoint)

    def make_env(self) -> Any:
        return make_shared_env(self.config, self.args)

    def restore_state(self, last: Path) -> None:  # the env and the rollout's state as they were: the run goes on
        self.model._last_obs, self.model._last_episode_starts = load_slots(self.env, last)

    def save_state(self, path: Path) -> None:
        save_slots(self.env, self.model, path)

    def callbacks(self) -> list[BaseCallback]:
        return [Curriculum(self.args.curriculum)] if self.args.curriculum else []

    def reseed(self, timesteps: int) -> None:
        from stable_baselines3.common.utils import set_random_seed

        set_random_seed(self.args.seed + timesteps)

    def after_checkpoint(self) -> None:
        self.evaluate()

    def meta(self) -> dict[str, Any]:
        return {"slots": self.args.slots, "curriculum": self.args.curriculum}

    def speed(self, seconds: float) -> str:
        return f", {cast(Any, self.env).agent_steps / seconds:.0f} live agent-steps/s"

    def evaluate(self) -> None:
        model, out, writer = self.model, self.out, self.tensorboard.writer
        if self.evaluated == model.num_timesteps:
            return
        self.evaluated = model.num_timesteps
        rows = evaluate_shared(export_net(model), self.config, self.args)
        if not rows:  # --eval-episodes 0 and --eval-maps 0: nothing to evaluate
            return
        with CsvLog(out / "eval.csv", SHARED_EVAL_COLUMNS, append=True) as log:
            for row in rows:
                log.write({"timesteps": model.num_timesteps, **row})
                for key in ("CSR", "ISR", "EL"):
                    writer.add_scalar(f"eval/{row['set']}/{key}", row[key], model.num_timesteps)
        writer.flush()
        from train.curves import plot_eval

        plot_eval(out / "eval.csv", out / "curve.png", title=f"train.ppo --shared: {out.name}")
        if not self.args.quiet:
            shown = "; ".join(f"{r['set']} CSR {r['CSR']:.2f} ISR {r['ISR']:.3f}" for r in rows)
            print(f"eval at {model.num_timesteps} timesteps: {shown}", file=sys.stderr)

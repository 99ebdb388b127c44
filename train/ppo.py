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

Code: the flags and the run both modes share are train.ppo_core (`Args`, `Trainer`), the SB3 side
train.ppo_model; the two trainers are train.ppo_single (`SingleTrainer`) and train.ppo_shared (`SharedTrainer`).

Outputs under --out: log.csv (one row per PPO iteration, the CSV_COLUMNS of SB3's logger), tb/
(TensorBoard), eval.csv, and every --checkpoint-every timesteps and at the end step_NNNNNNNN/ holding the
exported PolicyValueNet (`policies.save_checkpoint`, extra_meta: command, timesteps, seed, ...) and
ppo.zip (the SB3 model, for --resume). Ctrl-C saves a checkpoint and exits with status 130.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as `python train/ppo.py`: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from train.common import argv_of, run_main
from train.flags import FlagParser, parser_for
from train.ppo_core import CHECKPOINT_PATTERN, CSV_COLUMNS, Args, ProgressAndCheckpoints, Trainer, check_args
from train.ppo_model import SB3_FILE, MaskedPolicy, export_net, import_net, policy_kwargs

__all__ = [  # what the tests and tools use from here
    "CHECKPOINT_PATTERN",
    "CSV_COLUMNS",
    "SB3_FILE",
    "Args",
    "MaskedPolicy",
    "ProgressAndCheckpoints",
    "build_parser",
    "export_net",
    "import_net",
    "main",
    "policy_kwargs",
]


def build_parser() -> FlagParser[Args]:
    return parser_for(Args, "python -m train.ppo", (__doc__ or "").split("\n\n")[0])


def trainer(args: Args, argv: list[str]) -> Trainer:
    """The trainer --shared chooses."""
    if args.shared:
        from train.ppo_shared import SharedTrainer

        return SharedTrainer(args, argv)
    from train.ppo_single import SingleTrainer

    return SingleTrainer(args, argv)


def main(argv: list[str] | None = None) -> int:
    arguments = argv_of(argv)  # recorded in the checkpoints' metadata
    return run_main(build_parser(), arguments, check_args, lambda args: trainer(args, arguments).train())


if __name__ == "__main__":
    sys.exit(main())

"""A `policies.PolicyValueNet` in the search: `NetworkEvaluator` as the prior (`PriorFn`) and leaf value
(`ValueFn`), `NetworkRollout` as a leaf value that rolls out with the net's policy.

Both take a `hybrid.LeafBatch` of B joint states of n agents. The features of all B * n agents are
stacked into one batch and the net runs once (`torch.inference_mode`):

- prior (B, n, 5) float64: the softmax of the masked logits (moves into walls get probability 0);
- value (B,) float64: `r_target / n * sum(per-agent value over the active agents)` (0 when none is
  active). The search's reward is (1/n) r_target per arrival, so a per-agent value that estimates
  the agent's own discounted arrival reward (in units of r_target) sums to the joint return on the
  search's scale; `train/imitate.py` trains the per-agent value on exactly that target.

Torch is imported when an evaluator is built, so `import hybrid` works without it; without torch the
constructor raises an ImportError naming `pip install mapf-hybrid[learn]`. The presets that use them
("nn_prior_mamcts", "guided_mamcts", "nn_rollout_mamcts", "dagger_mamcts") are built by
`hybrid.make_planner(name)` with `checkpoint=PATH`, `net=...` or else a shipped checkpoint; see docs/guidance.md.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from hybrid.errors import ConfigError
from hybrid.mcts.config import ROLLOUT, NetworkSlot, SearchConfig
from hybrid.mcts.parts import LeafBatch


def _learn_modules() -> tuple[Any, Any]:
    """(torch, policies.network), or an ImportError naming the optional extra."""
    try:
        import torch

        from policies import network
    except ImportError as exc:
        raise ImportError(
            f"the network-guided planners need torch, an optional extra: pip install mapf-hybrid[learn] ({exc})"
        ) from exc
    return torch, network


class NetworkEvaluator:
    """One network, two injected parts: `prior` (a PriorFn) and `value` (a ValueFn), one forward pass per call.

    Give a `net` (a policies.PolicyValueNet) or a `checkpoint` directory (policies.load_checkpoint; a
    CheckpointError says what is wrong with it). `r_target` scales the value to the search's return.
    `threads`: torch threads for the forward pass (torch's own setting is restored after each call;
    None leaves it alone). `prior_only`: the value will not be asked for, so only the rows of
    `batch.prior_agents` (the tree's levels) go through the net; the values it returns are then 0. The batches are small (B * n rows), and on a loaded machine torch's default
    of one thread per core is over 100 times slower than one thread (docs/guidance.md).
    """

    def __init__(
        self,
        net: Any = None,
        *,
        checkpoint: str | os.PathLike | None = None,
        r_target: float = 1.0,
        threads: int | None = 1,
        prior_only: bool = False,
    ):
        _, network = _learn_modules()
        if (net is None) == (checkpoint is None):
            raise ConfigError(
                "a NetworkEvaluator needs exactly one of net= (a policies.PolicyValueNet) "
                "and checkpoint= (a checkpoint directory)"
            )
        if checkpoint is not None:
            if not isinstance(checkpoint, (str, os.PathLike)):
                raise ConfigError(f"checkpoint must be a path to a checkpoint directory, got {checkpoint!r}")
            net = network.load_checkpoint(checkpoint)
        if not isinstance(net, network.PolicyValueNet):
            raise ConfigError(f"net must be a policies.PolicyValueNet, got {type(net).__name__}")
        self.net = net.eval()
        self.r_target = float(r_target)
        self.radius = int(net.config.obs_radius)
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ConfigError(f"threads must be None or an integer >= 1, got {threads!r}")
        self.threads = threads
        self.prior_only = bool(prior_only)
        self._last: tuple[LeafBatch, tuple[np.ndarray, np.ndarray]] | None = None

    def evaluate(self, batch: LeafBatch) -> tuple[np.ndarray, np.ndarray]:
        """(priors (B, n, 5) float64, values (B,) float64) of the batch's states, from one forward pass.

        The last batch's result is kept, so `prior(batch)` then `value(batch)` (what the search calls
        when the net is both) cost one pass."""
        if self._last is not None and self._last[0] is batch:
            return self._last[1]
        from policies.features import batch_features

        size, n = batch.positions.shape[0], batch.positions.shape[1]
        obs, extra, legal = batch_features(batch.world, batch.positions, batch.active, self.radius, batch.dist)
        rows = None  # every agent's row; with prior_only, just the agents the search reads priors of
        if self.prior_only and batch.prior_agents is not None:
            rows = (np.arange(size)[:, None] * n + np.asarray(batch.prior_agents)[None, :]).reshape(-1)
            obs, extra, legal = obs[rows], extra[rows], legal[rows]
        torch, network = _learn_modules()  # imported once; not kept on the evaluator, which must pickle
        with network.torch_threads(self.threads), torch.inference_mode():
            logits, value = self.net(torch.from_numpy(obs), torch.from_numpy(extra), torch.from_numpy(legal))
            probs = torch.softmax(logits.double(), dim=1).numpy()
            values = value.double().numpy()
        if rows is None:
            priors, per_agent = probs.reshape(size, n, 5), values.reshape(size, n)
        else:  # the other agents' priors are never read: uniform; no value is asked for: 0
            priors, per_agent = np.full((size * n, 5), 0.2), np.zeros(size * n)
            priors[rows] = probs
            priors, per_agent = priors.reshape(size, n, 5), per_agent.reshape(size, n)
        active = np.asarray(batch.active, dtype=bool)
        values = self.r_target / n * np.where(active, per_agent, 0.0).sum(axis=1)
        self._last = (batch, (priors, values))
        return priors, values

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_last": None}  # the cached batch is the search's, not the evaluator's

    def prior(self, batch: LeafBatch) -> np.ndarray:
        """PriorFn: (B, n, 5) action distributions."""
        return self.evaluate(batch)[0]

    def value(self, batch: LeafBatch) -> np.ndarray:
        """ValueFn: (B,) joint-state values."""
        return self.evaluate(batch)[1]

    def __repr__(self) -> str:
        return f"NetworkEvaluator({self.net.num_parameters()} parameters, radius {self.radius})"


class NetworkRollout:
    """ValueFn: the return of a rollout in which the net's policy moves every active agent.

    From each state of the batch, up to `batch.budget` joint steps (the search's rollout_depth, less the
    fill step) of the env's rules with each active agent's action drawn from the net's softmax, scored
    with the search's reward (target and subgoal rewards, discount gamma, the `rollout_tail`), as the
    compiled rollout does with its default policy. All states of the batch step together: one forward pass per step.
    The draws come from a generator seeded by `batch.rng`, so the search stays reproducible.
    """

    def __init__(self, evaluator: NetworkEvaluator, config: SearchConfig):
        self.evaluator, self.config = evaluator, config
        self._world: tuple[Any, Any, Any] | None = None  # (world, dist, SimWorld) of the last call

    def _sim_world(self, batch: LeafBatch):
        from hybrid.mcts.sim import make_sim_world

        if self._world is None or self._world[0] is not batch.world or self._world[1] is not batch.dist:
            self._world = (batch.world, batch.dist, make_sim_world(batch.world.free, batch.world.goals, batch.dist))
        return self._world[2]

    def __call__(self, batch: LeafBatch) -> np.ndarray:
        from envs.core import make_workspace
        from envs.random import random_u64
        from hybrid.mcts.rollouts import distance_tail
        from hybrid.mcts.sim import sim_state, simulate_step

        world, size = batch.world, batch.size
        n, (rows, cols) = world.num_agents, world.free.shape
        sim_world, params = self._sim_world(batch), self.config.params(world)
        draws = np.random.default_rng(int(random_u64(batch.rng)))
        states = [
            sim_state(batch.positions[b], batch.active[b], batch.subgoals[b], int(batch.step[b])) for b in range(size)
        ]
        ws, arrived, hit, counters = (
            make_workspace(rows, cols, n),
            np.zeros(n, np.bool_),
            np.zeros(n, np.bool_),
            np.zeros(2, np.int64),
        )
        returns, discount = np.zeros(size), np.ones(size)
        for t in range(int(batch.budget.max(initial=0))):
            live = [
                b
                for b in range(size)
                if batch.budget[b] > t and states[b].active.any() and states[b].step[0] < params.max_episode_steps
            ]
            if not live:
                break
            view = LeafBatch(
                world=world,
                dist=batch.dist,
                positions=np.stack([states[b].positions for b in live]),
                active=np.stack([states[b].active for b in live]),
                subgoals=batch.subgoals[:0],
                step=batch.step[:0],
                rng=batch.rng,
                budget=batch.budget[:0],
            )
            probs = self.evaluator.prior(view)  # (L, n, 5), moves into walls at probability 0
            cumulative = probs.cumsum(axis=2)
            u = draws.random((len(live), n, 1)) * cumulative[:, :, -1:]
            actions = np.minimum((cumulative <= u).sum(axis=2), 4).astype(np.int64)
            for k, b in enumerate(live):
                step_actions = np.where(states[b].active, actions[k], 0)
                reward = simulate_step(
                    sim_world, params, states[b], step_actions, batch.rng, ws, arrived, hit, counters
                )
                returns[b] += discount[b] * reward
                discount[b] *= params.gamma
        if params.rollout_tail:
            for b, state in enumerate(states):
                returns[b] += discount[b] * distance_tail(
                    sim_world.dist, state.positions, state.active, state.step[0], params
                )
        return returns


def attach_network(config: SearchConfig, name: str, checkpoint: Any = None, net: Any = None) -> SearchConfig:
    """`config` with its NetworkSlots filled by one `NetworkEvaluator` of `checkpoint` or `net`, or else of the
    shipped checkpoint the preset names (`NetworkSlot.checkpoint`, guided-v1 unless set; policies.shipped; a
    ConfigError if this install lacks it)."""
    if checkpoint is None and net is None:
        from policies.shipped import shipped_checkpoint

        slots = [slot for slot in (config.prior_fn, config.value_fn) if isinstance(slot, NetworkSlot)]
        checkpoint = shipped_checkpoint(slots[0].checkpoint)
        if checkpoint is None:
            raise ConfigError(
                f"planner {name!r} needs a network: pass checkpoint=PATH (a policies.save_checkpoint "
                f"directory) or net=PolicyValueNet (this install lacks the shipped checkpoint)"
            )
    if checkpoint is not None and net is not None:
        raise ConfigError(f"planner {name!r}: give checkpoint= or net=, not both")
    value_slot = config.value_fn if isinstance(config.value_fn, NetworkSlot) else None
    evaluator = NetworkEvaluator(
        net,
        checkpoint=checkpoint,
        r_target=config.r_target,
        prior_only=value_slot is None or value_slot.role == ROLLOUT,
    )
    fields = {}
    if isinstance(config.prior_fn, NetworkSlot):
        fields["prior_fn"] = evaluator.prior
    if value_slot is not None:
        fields["value_fn"] = NetworkRollout(evaluator, config) if value_slot.role == ROLLOUT else evaluator.value
    return config.replace(**fields)

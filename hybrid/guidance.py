"""`NetworkEvaluator`: a `policies.PolicyValueNet` as the search's prior (`PriorFn`) and leaf value (`ValueFn`).

Both take a `hybrid.LeafBatch` of B joint states of n agents. The features of all B * n agents are
stacked into one batch and the net runs once (`torch.inference_mode`):

- prior (B, n, 5) float64: the softmax of the masked logits (moves into walls get probability 0);
- value (B,) float64: `r_target / n * sum(per-agent value over the active agents)` (0 when none is
  active). The search's reward is (1/n) r_target per arrival, so a per-agent value that estimates
  the agent's own discounted arrival reward (in units of r_target) sums to the joint return on the
  search's scale; `train/imitate.py` trains the per-agent value on exactly that target.

Torch is imported when an evaluator is built, so `import hybrid` works without it; without torch the
constructor raises an ImportError naming `pip install mapf-hybrid[learn]`. The presets that use it
("guided_mamcts", "nn_prior_mamcts") are built by `hybrid.make_planner(name, checkpoint=PATH)` or
`net=...`; see docs/guidance.md.
"""

from __future__ import annotations

import os
from typing import Any, NamedTuple

import numpy as np

from hybrid.config import NetworkSlot, SearchConfig
from hybrid.errors import ConfigError
from hybrid.parts import LeafBatch


def _learn_modules() -> tuple[Any, Any]:
    """(torch, policies.network), or an ImportError naming the optional extra."""
    try:
        import torch

        from policies import network
    except ImportError as exc:
        raise ImportError(f"the network-guided planners need torch, an optional extra: "
                          f"pip install mapf-hybrid[learn] ({exc})") from exc
    return torch, network


class _AgentsView(NamedTuple):
    """What `policies.features.agent_features` reads of a state: the agents' cells and active flags."""

    positions: np.ndarray  # (n, 2) int64
    active: np.ndarray  # (n,) bool


class NetworkEvaluator:
    """One network, two injected parts: `prior` (a PriorFn) and `value` (a ValueFn), one forward pass per call.

    Give a `net` (a policies.PolicyValueNet) or a `checkpoint` directory (policies.load_checkpoint; a
    CheckpointError says what is wrong with it). `r_target` scales the value to the search's return.
    `threads`: torch threads for the forward pass (torch's own setting is restored after each call;
    None leaves it alone). The batches are small (B * n rows), and on a loaded machine torch's default
    of one thread per core is over 100 times slower than one thread (docs/guidance.md).
    """

    def __init__(self, net: Any = None, *, checkpoint: str | os.PathLike | None = None, r_target: float = 1.0,
                 threads: int | None = 1):
        torch, network = _learn_modules()
        if (net is None) == (checkpoint is None):
            raise ConfigError("a NetworkEvaluator needs exactly one of net= (a policies.PolicyValueNet) "
                              "and checkpoint= (a checkpoint directory)")
        if checkpoint is not None:
            if not isinstance(checkpoint, (str, os.PathLike)):
                raise ConfigError(f"checkpoint must be a path to a checkpoint directory, got {checkpoint!r}")
            net = network.load_checkpoint(checkpoint)
        if not isinstance(net, network.PolicyValueNet):
            raise ConfigError(f"net must be a policies.PolicyValueNet, got {type(net).__name__}")
        self._torch = torch
        self.net = net.eval()
        self.r_target = float(r_target)
        self.radius = int(net.config.obs_radius)
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ConfigError(f"threads must be None or an integer >= 1, got {threads!r}")
        self.threads = threads

    def evaluate(self, batch: LeafBatch) -> tuple[np.ndarray, np.ndarray]:
        """(priors (B, n, 5) float64, values (B,) float64) of the batch's states, from one forward pass."""
        from policies.features import agent_features

        size, n = batch.positions.shape[0], batch.positions.shape[1]
        parts = [agent_features(batch.world, _AgentsView(batch.positions[b], batch.active[b]), self.radius,
                                batch.dist) for b in range(size)]
        obs, extra, legal = (np.concatenate([p[k] for p in parts]) for k in range(3))  # (B * n, ...)
        torch = self._torch
        saved = torch.get_num_threads()
        if self.threads is not None:
            torch.set_num_threads(self.threads)
        try:
            with torch.inference_mode():
                logits, value = self.net(torch.from_numpy(obs), torch.from_numpy(extra), torch.from_numpy(legal))
                priors = torch.softmax(logits.double(), dim=1).numpy().reshape(size, n, 5)
                per_agent = value.double().numpy().reshape(size, n)
        finally:
            torch.set_num_threads(saved)
        active = np.asarray(batch.active, dtype=bool)
        values = self.r_target / n * np.where(active, per_agent, 0.0).sum(axis=1)
        return priors, values

    def prior(self, batch: LeafBatch) -> np.ndarray:
        """PriorFn: (B, n, 5) action distributions."""
        return self.evaluate(batch)[0]

    def value(self, batch: LeafBatch) -> np.ndarray:
        """ValueFn: (B,) joint-state values."""
        return self.evaluate(batch)[1]

    def __repr__(self) -> str:
        return f"NetworkEvaluator({self.net.num_parameters()} parameters, radius {self.radius})"


def attach_network(config: SearchConfig, name: str, checkpoint: Any = None, net: Any = None) -> SearchConfig:
    """`config` with its NetworkSlots filled by one `NetworkEvaluator` (ConfigError if neither source is given)."""
    if checkpoint is None and net is None:
        raise ConfigError(f"planner {name!r} needs a network: pass checkpoint=PATH (a policies.save_checkpoint "
                          f"directory) or net=PolicyValueNet; no trained checkpoint ships yet")
    if checkpoint is not None and net is not None:
        raise ConfigError(f"planner {name!r}: give checkpoint= or net=, not both")
    evaluator = NetworkEvaluator(net, checkpoint=checkpoint, r_target=config.r_target)
    fields = {}
    if isinstance(config.prior_fn, NetworkSlot):
        fields["prior_fn"] = evaluator.prior
    if isinstance(config.value_fn, NetworkSlot):
        fields["value_fn"] = evaluator.value
    return config.replace(**fields)

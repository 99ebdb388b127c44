"""`LearnedPolicy`: a `PolicyValueNet` acting on its own, one forward pass for all agents per step (needs torch)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from envs.grid_tables import goal_distances
from envs.settings import EnvSettings
from envs.state import EnvState, World
from policies.base import Continuity, EpisodeTracker, PolicyError, check_seed
from policies.features import agent_features
from policies.interface import AgentInput, AgentInterface
from policies.network import PolicyValueNet, load_checkpoint, torch_threads


class LearnedPolicy(AgentInterface):
    """Actions from a network: argmax of the masked logits (`greedy`) or a seeded softmax sample.

    Give a `checkpoint` directory or a `net`; with neither, an untrained net initialised from `seed`
    is used (its actions are still always legal). Inactive agents get 0 (wait).
    """

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        net: PolicyValueNet | None = None,
        seed: int = 0,
        greedy: bool = True,
        settings: EnvSettings | None = None,
    ):
        if checkpoint is not None and net is not None:
            raise PolicyError("give LearnedPolicy a checkpoint or a net, not both")
        self.seed = check_seed(seed)
        self._input = AgentInput(settings)
        if checkpoint is not None:
            net = load_checkpoint(checkpoint)
        elif net is None:
            net = PolicyValueNet(seed=self.seed)
        if not isinstance(net, PolicyValueNet):
            raise PolicyError(f"net must be a policies.PolicyValueNet, got {type(net).__name__}")
        self.net = net.eval()
        self.greedy = bool(greedy)
        self._tracker = EpisodeTracker()
        self.reset()

    @property
    def obs_radius(self) -> int:
        return self.net.config.obs_radius

    def reset(self) -> None:
        self._generator = torch.Generator().manual_seed(self.seed)
        self._tracker.clear()
        self._input.reset()

    def _forward(self, world: World, state: EnvState) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
        obs, extra, legal = agent_features(world, state, self.obs_radius, goal_distances(world.free, world.goals))
        with torch_threads(), torch.inference_mode():  # n rows: more threads only contend (policies.network)
            logits, value = self.net(torch.from_numpy(obs), torch.from_numpy(extra), torch.from_numpy(legal))
        return logits, value, legal

    def act(self, source: Any) -> np.ndarray:
        world, state = self._input.read(source)
        if self._tracker.observe(world, state.step) == Continuity.NEW_EPISODE:
            self._generator = torch.Generator().manual_seed(self.seed)
        logits, _, _ = self._forward(world, state)
        if self.greedy:
            actions = logits.argmax(dim=1)
        else:
            actions = torch.multinomial(torch.softmax(logits, dim=1), 1, generator=self._generator).squeeze(1)
        out = actions.numpy().astype(np.int64)
        out[~state.active] = 0
        return out

    def evaluate(self, world: World, state: EnvState) -> tuple[np.ndarray, float]:
        """(probs (n, 5) float64 over legal actions, value): the joint value is (1/n) * the sum of the active
        agents' values (each an agent's own discounted arrival reward), the team's return in units of r_target."""
        logits, value, _ = self._forward(world, state)
        probs = torch.softmax(logits.double(), dim=1).numpy()
        active = np.asarray(state.active, dtype=bool)
        joint = float(value.numpy()[active].sum()) / len(active)
        return probs, joint

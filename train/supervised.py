"""The supervised step train.imitate and train.search_loop share: dataset rows as tensors, the loss
(cross-entropy of the masked logits against the target distribution + value_weight * MSE of the value),
one shuffled epoch of Adam, and the losses without training."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from train.data import Rows
from train.run import NonFiniteLoss

if TYPE_CHECKING:
    import torch

    from policies.network import PolicyValueNet

Tensors = dict[str, "torch.Tensor"]
TENSOR_DTYPES = {
    "obs": np.float32,
    "extra": np.float32,
    "legal": bool,
    "target": np.float32,
    "action": np.int64,
    "value": np.float32,
}  # what the net and the losses need


def to_tensors(data: Rows) -> Tensors:
    """The dataset arrays the training reads, as torch tensors of the dtypes the net and losses need."""
    import torch

    return {k: torch.from_numpy(data[k].astype(dtype)) for k, dtype in TENSOR_DTYPES.items()}


def batch_losses(
    net: PolicyValueNet, tensors: Tensors, idx: torch.Tensor, value_weight: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(loss, policy loss, value loss, correct count) of the rows `idx`: cross-entropy of the masked logits
    against the target distribution + value_weight * MSE of the value."""
    import torch

    logits, predicted = net(tensors["obs"][idx], tensors["extra"][idx], tensors["legal"][idx])
    policy_loss = -(tensors["target"][idx] * torch.log_softmax(logits, dim=1)).sum(dim=1).mean()
    value_loss = torch.mean((predicted - tensors["value"][idx]) ** 2)
    correct = (logits.argmax(dim=1) == tensors["action"][idx]).float().sum()
    return policy_loss + value_weight * value_loss, policy_loss, value_loss, correct


def train_epoch(
    net: PolicyValueNet,
    optimizer: torch.optim.Optimizer,
    tensors: Tensors,
    *,
    batch_size: int,
    value_weight: float,
    generator: torch.Generator,
) -> np.ndarray:
    """One pass over the dataset in minibatches shuffled by `generator`, one Adam step each; returns the
    sample-weighted means (loss, policy loss, value loss, accuracy) over the epoch's minibatches."""
    import torch

    size = len(tensors["action"])
    order = torch.randperm(size, generator=generator)
    sums = np.zeros(4)
    for lo in range(0, size, batch_size):
        idx = order[lo : lo + batch_size]
        loss, policy_loss, value_loss, correct = batch_losses(net, tensors, idx, value_weight)
        if not bool(torch.isfinite(loss)):
            raise NonFiniteLoss(f"the loss became {loss.item()} in minibatch {lo // batch_size + 1} of the epoch")
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        n = len(idx)
        sums += [loss.item() * n, policy_loss.item() * n, value_loss.item() * n, correct.item()]
    return sums / size


def evaluate_losses(
    net: PolicyValueNet, tensors: Tensors, *, value_weight: float, batch_size: int = 4096
) -> np.ndarray:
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


def epoch_generator(seed: int) -> torch.Generator:
    """The batch-shuffling generator of one epoch, seeded with `seed` (a resumed run draws the same batches)."""
    import torch

    return torch.Generator().manual_seed(seed)

"""`LocalNet`: the decentralized policy's network over one agent's own features (`policies.local_features`), and
its checkpoints (needs torch).

The input is the contract's raw form, `spatial` uint8 (B, CHANNELS, S, S) and `scalars` int16 (B, NUM_SCALARS),
decoded to floats inside (`decode`), so that the data set, the training script and a robot all hand the net
the same bytes:

- BLOCKED, AGENTS, BEFORE as 0/1;
- COST as (code - COST_ZERO) / S (a step toward the goal is -1/S), 0 where the code is COST_NONE, and a sixth
  plane, 1 exactly there (blocked, off the map or cut off from the goal: "no distance" is its own fact, not a
  number);
- the scalars as log1p-compressed distance to the goal, a cut-off flag, and the goal's signed row and column
  offsets, log1p-compressed.

Three architectures share that front end and the two heads (5 action logits, illegal moves set to
ILLEGAL_LOGIT from the BLOCKED plane around the centre; a value in (0, 1): the agent's discounted arrival of
its goal, GAMMA**k), chosen by `LocalNetConfig.arch`:

- "mlp": the decoded window flattened with the scalars -> `depth` layers of `hidden` -> heads. What ships
  (512 x 3), chosen by measurement: as accurate per training pair as the conv net, and several times cheaper
  per pair on a CPU (docs/decentralized.md, "The network", has the comparison).
- "conv": `depth` 3x3 convolutions of `channels` (same padding), flattened, joined with the scalars' embedding
  -> `hidden` -> heads.
- "transformer": one token per window cell (`channels` wide, a learned position embedding) and one for the
  scalars, `depth` pre-norm encoder layers with `heads` heads; the scalars' token -> `hidden` -> heads
  (MAPF-GPT's shape, in small).

Checkpoints follow `policies.network`'s conventions: a folder with `model.pt` (the state_dict, read with
`torch.load(weights_only=True)` after `load_tensors` bounds the file by the parameter count the config
declares) and `model.json` ({"kind": KIND, "config": ..., "features": FEATURES, "extra": ...}); a checkpoint
that does not fit the code is a one-line `CheckpointError`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from envs.rules import MOVES, NUM_ACTIONS
from policies.local_features import (
    AGENTS,
    BEFORE,
    BLOCKED,
    CHANNELS,
    COST,
    COST_NONE,
    COST_SPAN,
    COST_ZERO,
    NUM_SCALARS,
)
from policies.network import (
    CONFIG_FILE,
    ILLEGAL_LOGIT,
    WEIGHTS_FILE,
    CheckpointError,
    checked_state,
    config_from_dict,
    read_checkpoint_meta,
    torch_threads,
    write_atomically,
)

KIND = "mapf-hybrid local net v1"
ARCHS = ("conv", "mlp", "transformer")
# What the net reads: a checkpoint made for other features is refused.
FEATURES = {
    "channels": CHANNELS,
    "num_scalars": NUM_SCALARS,
    "cost_zero": COST_ZERO,
    "cost_span": COST_SPAN,
    "cost_none": COST_NONE,
}
PLANES = CHANNELS + 1  # the decoded planes: the four channels and COST_NONE's indicator
NUM_INPUTS = 4  # the decoded scalars
MAX_WIDTH = 1024  # the widest layer a config may ask for
MAX_DEPTH = 8
MAX_RADIUS = 16
MAX_PARAMETERS = 8_000_000  # ~32 MB of float32: a config read from a file cannot ask for more


@dataclass(frozen=True)
class LocalNetConfig:
    """The architecture and the obs radius it reads (bounded by MAX_WIDTH, MAX_DEPTH, MAX_RADIUS, MAX_PARAMETERS)."""

    radius: int = 5
    arch: str = "mlp"  # the defaults are the shipped net's (decentralized-lifelong-v1)
    channels: int = 16
    depth: int = 3
    hidden: int = 512
    heads: int = 4

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise ValueError(f"arch must be one of {', '.join(ARCHS)}, got {self.arch!r}")
        sizes = {"channels": self.channels, "hidden": self.hidden, "depth": self.depth, "heads": self.heads}
        for name, value in {"radius": self.radius, **sizes}.items():
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name} must be an integer, got {value!r}")
        if not 1 <= self.radius <= MAX_RADIUS:
            raise ValueError(f"radius must be in 1..{MAX_RADIUS}, got {self.radius}")
        for name, value in sizes.items():
            high = MAX_DEPTH if name == "depth" else MAX_WIDTH
            if not 1 <= value <= high:
                raise ValueError(f"{name} must be in 1..{high}, got {value}")
        if self.arch == "transformer" and self.channels % self.heads:
            raise ValueError(f"a transformer's channels ({self.channels}) must be a multiple of heads ({self.heads})")
        if self.num_parameters() > MAX_PARAMETERS:
            raise ValueError(
                f"the net would have {self.num_parameters():,} parameters, more than {MAX_PARAMETERS:,}: "
                f"choose smaller layers"
            )

    @property
    def size(self) -> int:
        return 2 * self.radius + 1

    def num_parameters(self) -> int:
        """The parameter count, from the shapes of a net built on torch's "meta" device (nothing allocated)."""
        return sum(math.prod(shape) for shape in self.shapes().values())

    def shapes(self) -> dict[str, tuple[int, ...]]:
        """Every state_dict tensor's shape, from a net on the "meta" device (no memory)."""
        with torch.device("meta"):
            net = LocalNet(self, seed=None)
        return {key: tuple(value.shape) for key, value in net.state_dict().items()}

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Any) -> LocalNetConfig:
        """The config of `to_dict`'s output; a one-line `CheckpointError` for anything else."""
        return config_from_dict(cls, data)


def _neighbours(radius: int) -> tuple[list[int], list[int]]:
    """The window cells each action moves onto (action 0: the centre)."""
    rows = [radius + int(MOVES[a, 0]) for a in range(NUM_ACTIONS)]
    cols = [radius + int(MOVES[a, 1]) for a in range(NUM_ACTIONS)]
    return rows, cols


def legal_moves(spatial: torch.Tensor, radius: int) -> torch.Tensor:
    """(B, 5) bool: the actions that do not step onto a wall or off the map (waiting always is), read off the
    BLOCKED channel of uint8 features (B, CHANNELS, S, S)."""
    rows, cols = _neighbours(radius)
    legal = spatial[:, BLOCKED, rows, cols] == 0
    legal[:, 0] = True
    return legal


def decode(spatial: torch.Tensor, scalars: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The raw uint8/int16 features as floats: planes (B, PLANES, S, S) and inputs (B, NUM_INPUTS)."""
    size = spatial.shape[-1]
    flags = spatial[:, [BLOCKED, AGENTS, BEFORE]].float()
    code = spatial[:, COST].float()
    none = spatial[:, COST] == COST_NONE
    cost = torch.where(none, torch.zeros_like(code), (code - COST_ZERO) / size)
    planes = torch.cat([flags, cost.unsqueeze(1), none.float().unsqueeze(1)], dim=1)
    values = scalars.float()
    dist = values[:, 0]
    cut = (dist < 0).float()
    offsets = values[:, 1:3]
    inputs = torch.cat(
        [
            (torch.log1p(dist.clamp(min=0)) / 4).unsqueeze(1),
            cut.unsqueeze(1),
            torch.sign(offsets) * torch.log1p(offsets.abs()) / 4,
        ],
        dim=1,
    )
    return planes, inputs


class LocalNet(nn.Module):
    """5 masked action logits and a value in (0, 1) from one agent's raw features; `seed` initialises the weights
    from a private generator (the global torch RNG is left alone; None: torch's own, for a net about to be
    loaded)."""

    def __init__(self, config: LocalNetConfig | None = None, seed: int | None = 0):
        super().__init__()
        self.config = config = config or LocalNetConfig()
        with torch.random.fork_rng(devices=[]), torch_threads():
            if seed is not None:
                torch.manual_seed(int(seed))
            self.body = _BODIES[config.arch](config)
            self.policy_head = nn.Linear(config.hidden, NUM_ACTIONS)
            self.value_head = nn.Linear(config.hidden, 1)

    def forward(self, spatial: torch.Tensor, scalars: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """uint8 (B, CHANNELS, S, S), int16 (B, NUM_SCALARS) -> (masked logits (B, 5), value (B,))."""
        planes, inputs = decode(spatial, scalars)
        h = self.body(planes, inputs)
        logits = self.policy_head(h).masked_fill(~legal_moves(spatial, self.config.radius), ILLEGAL_LOGIT)
        return logits, torch.sigmoid(self.value_head(h).squeeze(1))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


class _ConvBody(nn.Module):
    def __init__(self, config: LocalNetConfig):
        super().__init__()
        layers: list[nn.Module] = []
        width = PLANES
        for _ in range(config.depth):
            layers += [nn.Conv2d(width, config.channels, 3, padding=1), nn.ReLU()]
            width = config.channels
        self.conv = nn.Sequential(*layers, nn.Flatten())
        self.inputs = nn.Sequential(nn.Linear(NUM_INPUTS, 32), nn.ReLU())
        self.joint = nn.Sequential(nn.Linear(width * config.size**2 + 32, config.hidden), nn.ReLU())

    def forward(self, planes: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        return self.joint(torch.cat([self.conv(planes), self.inputs(inputs)], dim=1))


class _MLPBody(nn.Module):
    def __init__(self, config: LocalNetConfig):
        super().__init__()
        layers: list[nn.Module] = []
        width = PLANES * config.size**2 + NUM_INPUTS
        for _ in range(config.depth):
            layers += [nn.Linear(width, config.hidden), nn.ReLU()]
            width = config.hidden
        self.mlp = nn.Sequential(*layers)

    def forward(self, planes: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([planes.flatten(1), inputs], dim=1))


class _TransformerBody(nn.Module):
    def __init__(self, config: LocalNetConfig):
        super().__init__()
        d = config.channels
        self.cells = nn.Linear(PLANES, d)
        self.goal = nn.Linear(NUM_INPUTS, d)
        self.position = nn.Parameter(torch.zeros(config.size**2 + 1, d))
        nn.init.normal_(self.position, std=0.02)
        layer = nn.TransformerEncoderLayer(d, config.heads, 2 * d, dropout=0.0, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, config.depth, enable_nested_tensor=False)
        self.out = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, config.hidden), nn.ReLU())

    def forward(self, planes: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        tokens = torch.cat([self.goal(inputs).unsqueeze(1), self.cells(planes.flatten(2).transpose(1, 2))], dim=1)
        return self.out(self.encoder(tokens + self.position)[:, 0])


_BODIES: dict[str, type[nn.Module]] = {"conv": _ConvBody, "mlp": _MLPBody, "transformer": _TransformerBody}


# --- checkpoints ------------------------------------------------------------------------------------------------


def save_local(path: str | Path, net: LocalNet, extra_meta: dict[str, Any] | None = None) -> Path:
    """Write `path/model.pt` (the state_dict) and `path/model.json` (kind, config, features, `extra_meta`), each
    atomically (a killed save leaves a file missing, never a truncated one); returns `path`."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    meta = {"kind": KIND, "config": net.config.to_dict(), "features": FEATURES, "extra": dict(extra_meta or {})}
    state = {key: value.detach().clone() for key, value in net.state_dict().items()}
    write_atomically(path / WEIGHTS_FILE, lambda tmp: torch.save(state, tmp))
    text = json.dumps(meta, indent=2, sort_keys=True) + "\n"
    write_atomically(path / CONFIG_FILE, lambda tmp: tmp.write_text(text))
    return path


def read_local_meta(path: str | Path) -> tuple[LocalNetConfig, dict[str, Any]]:
    """(config, the whole model.json) of a local-net checkpoint, checked against the code; nothing is built."""
    path = Path(path)
    meta = read_checkpoint_meta(path)
    if meta.get("kind") != KIND:
        raise CheckpointError(f"{path / CONFIG_FILE} is {meta.get('kind')!r}, not a {KIND!r} checkpoint")
    if meta.get("features") != FEATURES:
        raise CheckpointError(
            f"{path / CONFIG_FILE} was made for features {meta.get('features')!r}, the code's are {FEATURES!r}"
        )
    return LocalNetConfig.from_dict(meta["config"]), meta


def load_local(path: str | Path) -> LocalNet:
    """The net saved at `path`, in eval mode; a one-line `CheckpointError` saying what is wrong (missing, not
    this kind, other features, a weights file larger than its config allows, shapes that do not fit, nan)."""
    path = Path(path)
    config, _ = read_local_meta(path)
    state = checked_state(path / WEIGHTS_FILE, config.num_parameters(), config.shapes())
    with torch_threads():
        net = LocalNet(config, seed=None)
        net.load_state_dict(state)
    return net.eval()

"""The SB3 side of train.ppo: `MaskedPolicy` (SB3's Dict-observation actor-critic whose features extractor is the
PolicyValueNet trunk and whose action and value nets are its heads, illegal moves masked as the net masks them),
the weight copies to and from a `PolicyValueNet` (`export_net`, `import_net`), a fresh model bounded before SB3
allocates its rollout buffer (`new_model`), and a resume's reads: the PPO settings of a checkpoint's model.json
(`read_resume_meta`) and the weights of its ppo.zip, bounded and never unpickled (`load_weights`)."""

from __future__ import annotations

import io
import math
import zipfile
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.distributions import Distribution
from stable_baselines3.common.policies import MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from policies.network import ILLEGAL_LOGIT, NetConfig, PolicyValueNet
from train.common import UsageError

SB3_FILE = "ppo.zip"  # the SB3 model beside each checkpoint's net, for --resume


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


# The largest rollout buffer a run may ask for: n_steps x slots rows of the observation and SB3's seven per-step
# numbers, float32 (the --shared defaults take 12.5 MB); n_steps alone may be 10^7 (PPO_SETTINGS).
MAX_ROLLOUT_BYTES = 8 * 2**30


def new_model(env: Any, settings: dict[str, Any], radius: int, seed: int) -> PPO:
    """A fresh PPO model of our masked policy with `settings` (the keys of `PPO_SETTINGS`); a one-line
    `UsageError`, before anything is allocated, if its rollout buffer would exceed MAX_ROLLOUT_BYTES."""
    row = sum(int(np.prod(space.shape)) for space in env.observation_space.spaces.values()) + 8
    envs = getattr(env, "num_envs", 1)  # the single-agent env is one gymnasium env, not a VecEnv
    need = 4 * row * settings["n_steps"] * envs
    if need > MAX_ROLLOUT_BYTES:
        raise UsageError(
            f"n_steps {settings['n_steps']} x {envs} envs would need a {need / 2**30:.1f} GiB rollout buffer, "
            f"more than MAX_ROLLOUT_BYTES ({MAX_ROLLOUT_BYTES / 2**30:.0f} GiB): lower --n-steps (or --slots)"
        )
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
    """The policy's and optimizer's weights from an SB3 zip, read with torch's weights_only loader after their
    sizes are bounded by the model's (`policies.network.checked_zip`, for the zip and each .pth in it); a zip
    with other members, too large, truncated or not a zip, or weights of other shapes: a one-line
    `UsageError`. SB3 itself never opens the file (its pickled data is not read)."""
    from policies.network import CheckpointError, checked_zip, load_tensors, tensor_bytes_limit

    # the policy and Adam's two moments: four copies of the parameters bound the zip and each member
    limit = tensor_bytes_limit(4 * sum(p.numel() for p in model.policy.parameters()))
    try:
        data = checked_zip(path, limit, f"--resume: {path} is not a readable zip file")
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            members = set(archive.namelist())
            broken = archive.testzip()
            if broken is not None or not members <= SB3_MEMBERS or "policy.pth" not in members:
                what = f"a damaged member {broken!r}" if broken else f"members {sorted(members)}"
                raise UsageError(f"--resume: {path} is not a ppo.zip of train.ppo ({what})")
            params = {
                name.removesuffix(".pth"): load_tensors(archive.read(name), limit, f"{path}:{name}")
                for name in ("policy.pth", "policy.optimizer.pth")
                if name in members
            }
    except CheckpointError as exc:
        raise UsageError(str(exc) if str(exc).startswith("--resume") else f"--resume: {exc}") from None
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        raise UsageError(f"--resume: {path} is not a readable zip file ({exc})") from None
    try:
        model.set_parameters(params, exact_match=True, device="cpu")
    except Exception as exc:  # torch's weights_only unpickler and load_state_dict raise many types
        raise UsageError(
            f"--resume: {path}: its weights do not fit this run's model ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None

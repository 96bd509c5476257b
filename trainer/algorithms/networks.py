"""Neural networks: an MLP builder and the asymmetric Gaussian actor-critic.

The paper (Piseno et al., IV-C) uses hidden sizes (1024, 1024, 512) for the
policy, the value function and the discriminator, and a learnable action noise
with initial standard deviation 0.5. The actor sees the policy observation o^pi;
the critic sees the privileged value observation o^V (asymmetric actor-critic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn
from torch.distributions import Normal

from trainer.algorithms.distributed import DistContext, update_normalizer
from trainer.algorithms.normalizer import RunningMeanStd

PAPER_HIDDEN: tuple[int, ...] = (1024, 1024, 512)

_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "elu": nn.ELU,
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "silu": nn.SiLU,
}


def activation(name: str) -> nn.Module:
    """An activation module by name: elu, relu, tanh or silu."""
    try:
        return _ACTIVATIONS[name.lower()]()
    except KeyError as exc:
        raise ValueError(f"unknown activation {name!r}; choose from {sorted(_ACTIVATIONS)}") from exc


def mlp(
    in_dim: int,
    hidden: tuple[int, ...] | list[int] = PAPER_HIDDEN,
    out_dim: int | None = None,
    act: str = "elu",
) -> nn.Sequential:
    """Linear layers of sizes ``hidden`` with ``act`` after each one.

    With ``out_dim`` a final linear layer (no activation) is appended; without it
    the network ends with the last hidden activation (a trunk). ``hidden=()``
    gives a single linear layer (or an empty ``Sequential`` without ``out_dim``).
    """
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [nn.Linear(last, width), activation(act)]
        last = width
    if out_dim is not None:
        layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


def mlp_output_dim(in_dim: int, hidden: tuple[int, ...] | list[int]) -> int:
    """Width of the output of ``mlp(in_dim, hidden)`` without an output layer."""
    return hidden[-1] if len(hidden) else in_dim


@dataclass
class ActorCriticConfig:
    """Architecture of :class:`ActorCritic`.

    Attributes:
        actor_hidden / critic_hidden: hidden layer sizes.
        activation: elu (paper default), relu, tanh or silu.
        init_noise_std: initial action standard deviation (paper: 0.5); the log
            standard deviation is a learnable, state-independent parameter.
        normalize_obs: keep running statistics of both observations and feed the
            normalised observations to the networks.
        obs_clip: clip of the normalised observations.
        actor_output_gain: orthogonal-init gain of the action-mean layer; a small
            value starts the policy near the zero action (the nominal pose).
        max_noise_std: upper bound of the action standard deviation (0: none). The
            learnable parameter is clamped where it is used, so above the bound it
            gets no gradient and the policy explores with exactly the bound (for a
            fine-tune with less noise than the checkpoint learned).
    """

    actor_hidden: tuple[int, ...] = PAPER_HIDDEN
    critic_hidden: tuple[int, ...] = PAPER_HIDDEN
    activation: Literal["elu", "relu", "tanh", "silu"] = "elu"
    init_noise_std: float = 0.5
    normalize_obs: bool = True
    obs_clip: float = 10.0
    actor_output_gain: float = 0.01
    max_noise_std: float = 0.0


def _orthogonal_init(net: nn.Sequential, output_gain: float) -> None:
    linears = [m for m in net if isinstance(m, nn.Linear)]
    for i, layer in enumerate(linears):
        gain = output_gain if i == len(linears) - 1 else math.sqrt(2.0)
        nn.init.orthogonal_(layer.weight, gain=gain)
        nn.init.zeros_(layer.bias)


class ActorCritic(nn.Module):
    """Gaussian policy pi(a | o^pi) = N(mu(o^pi), diag(exp(log_std))^2) and value V(o^V).

    Observations are raw (unnormalised) tensors of shape ``(B, obs_dim)`` and
    ``(B, value_obs_dim)``; when ``cfg.normalize_obs`` is set they are normalised
    inside every method with the current running statistics, which only change
    through :meth:`update_normalization` (PPO calls it after each update, so the
    statistics are constant within a rollout and its update).
    """

    def __init__(self, obs_dim: int, value_obs_dim: int, action_dim: int, cfg: ActorCriticConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or ActorCriticConfig()
        self.obs_dim, self.value_obs_dim, self.action_dim = obs_dim, value_obs_dim, action_dim
        self.actor = mlp(obs_dim, self.cfg.actor_hidden, action_dim, self.cfg.activation)
        self.critic = mlp(value_obs_dim, self.cfg.critic_hidden, 1, self.cfg.activation)
        _orthogonal_init(self.actor, self.cfg.actor_output_gain)
        _orthogonal_init(self.critic, 1.0)
        self.log_std = nn.Parameter(torch.full((action_dim,), math.log(self.cfg.init_noise_std)))
        self.obs_normalizer: nn.Module
        self.value_obs_normalizer: nn.Module
        if self.cfg.normalize_obs:
            self.obs_normalizer = RunningMeanStd(obs_dim, clip=self.cfg.obs_clip)
            self.value_obs_normalizer = RunningMeanStd(value_obs_dim, clip=self.cfg.obs_clip)
        else:
            self.obs_normalizer = nn.Identity()
            self.value_obs_normalizer = nn.Identity()

    @property
    def std(self) -> torch.Tensor:
        """Current action standard deviation, shape ``(action_dim,)`` (at most ``max_noise_std`` when set)."""
        return self._log_std().exp()

    def _log_std(self) -> torch.Tensor:
        if self.cfg.max_noise_std > 0:
            return self.log_std.clamp(max=math.log(self.cfg.max_noise_std))
        return self.log_std

    def distribution(self, obs: torch.Tensor) -> Normal:
        """The action distribution (independent per action dimension)."""
        mean = self.actor(self.obs_normalizer(obs))
        return Normal(mean, self._log_std().exp().expand_as(mean))

    def value(self, value_obs: torch.Tensor) -> torch.Tensor:
        """V(o^V), shape ``(B,)``."""
        return self.critic(self.value_obs_normalizer(value_obs)).squeeze(-1)

    def act(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample actions; returns ``(actions (B, A), log_prob (B,))``."""
        dist = self.distribution(obs)
        actions = dist.sample()
        return actions, dist.log_prob(actions).sum(-1)

    def act_inference(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action: the mean of the policy."""
        return self.actor(self.obs_normalizer(obs))

    def evaluate(
        self, obs: torch.Tensor, value_obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(log_prob (B,), entropy (B,), value (B,))`` of given actions."""
        dist = self.distribution(obs)
        return dist.log_prob(actions).sum(-1), dist.entropy().sum(-1), self.value(value_obs)

    @torch.no_grad()
    def update_normalization(self, obs: torch.Tensor, value_obs: torch.Tensor,
                             parallel: DistContext | None = None) -> None:
        """Merge observations into the running statistics (no-op without normalisation).

        With a data-parallel ``parallel`` context every rank's batch is merged, so all
        ranks keep the same statistics (:func:`trainer.algorithms.distributed.update_normalizer`).
        """
        if isinstance(self.obs_normalizer, RunningMeanStd):
            update_normalizer(self.obs_normalizer, obs, parallel)
        if isinstance(self.value_obs_normalizer, RunningMeanStd):
            update_normalizer(self.value_obs_normalizer, value_obs, parallel)

"""Adversarial Motion Priors: the skill-conditioned least-squares discriminator.

The discriminator input is ``[normalise(features), condition]``: ``features`` is
the window o^D of Eq. 5 (joint positions, joint velocities, local feet/hand
positions over t-2..t), ``condition`` the skill one-hot e_i (``(B, num_skills)``;
``num_skills = 0`` for an unconditioned discriminator, as in the NSCD and SS-Walk
ablations). Only the features are normalised, by one :class:`RunningMeanStd`
updated with both reference and policy samples.

Loss per update (Peng et al. 2021, AMP; Mao et al. 2017, LSGAN), minimised with Adam at
a fixed learning rate (paper 1e-3)::

    L = 0.5 * (E_ref[(D - 1)^2] + L_neg)                        least squares
      + w_gp * E_ref[ ||grad_x D(x)||^2 ]                        gradient penalty (x = normalised features)
      + w_logit * sum(W_head^2)                                  logit weight regularisation
    L_neg = E_pol[(D + 1)^2]                                     or, with mismatched-skill negatives,
    L_neg = (1 - w_mis) E_pol[(D + 1)^2] + w_mis E_ref[(D(x_ref, e_wrong) + 1)^2]

plus weight decay on the trunk through the optimiser's parameter groups (the
head's weights are regularised by the logit term instead). Mismatched-skill
negatives (ProtoMotions' conditional discriminator) pair each reference window
with a uniformly drawn *wrong* skill one-hot and label it -1, so the score of a
window depends on whether it matches the skill, not only on whether it looks
like any reference motion: the guard against a skill-conditioned policy
collapsing to one motion.

The style reward of a policy sample is :func:`trainer.rewards.style_reward` of D.
Policy samples for the discriminator come from a :class:`ReplayBuffer` of recent
rollouts.

Data-parallel (a :class:`trainer.algorithms.distributed.DistContext` with several ranks):
each rank draws its own reference and replayed policy batch and keeps its own
replay buffer; the feature normaliser merges all ranks' batches and the
gradient is averaged over the ranks before clipping and the step, so the
discriminator stays the same on every rank.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from trainer.algorithms import distributed
from trainer.algorithms.distributed import DistContext
from trainer.algorithms.networks import PAPER_HIDDEN, mlp, mlp_output_dim
from trainer.algorithms.normalizer import RunningMeanStd
from trainer.rewards import style_reward


@dataclass
class AMPConfig:
    """Discriminator architecture, loss weights and optimiser settings."""

    hidden: tuple[int, ...] = PAPER_HIDDEN
    activation: Literal["elu", "relu", "tanh", "silu"] = "elu"
    learning_rate: float = 1e-3  # fixed (paper)
    betas: tuple[float, float] = (0.9, 0.999)
    grad_penalty_weight: float = 10.0  # w_gp, 5-10 in AMP trainers
    logit_reg_weight: float = 0.01  # w_logit on the output layer's squared weights
    weight_decay: float = 1e-4  # on the trunk (L2 through Adam's parameter groups)
    max_grad_norm: float | None = None  # optional clip of the discriminator gradient
    normalize: bool = True  # running normalisation of the features
    obs_clip: float = 10.0
    mismatched_negatives: bool = False  # reference windows with a wrong one-hot as extra -1 targets
    mismatch_weight: float = 0.5  # w_mis, share of the negative loss taken by mismatched samples
    replay_capacity: int = 200_000
    # the window the discriminator judges, in control steps: 0 = the dataset's packed ``history``; another
    # length rebuilds the windows from the dataset's feature rows (AmpDataset.with_history)
    history: int = 0
    # > 0: at this iteration the discriminator starts anew (networks, normaliser, optimiser and replay buffer)
    # on windows of ``restart_history`` steps (0 = the current window) and every env starts a new episode;
    # the policy and value side go on. The checkpoints from then on store ``history = restart_history``.
    restart_iteration: int = 0
    restart_history: int = 0


class Discriminator(nn.Module):
    """``D(x, c) = head(trunk([x, c]))``: an MLP trunk and a linear logit head, output ``(B,)``.

    ``hidden=()`` makes D linear: ``D(x, c) = w . [x, c] + b``.
    """

    def __init__(
        self,
        feature_dim: int,
        condition_dim: int = 0,
        hidden: tuple[int, ...] = PAPER_HIDDEN,
        activation: str = "elu",
    ) -> None:
        super().__init__()
        self.feature_dim, self.condition_dim = feature_dim, condition_dim
        in_dim = feature_dim + condition_dim
        self.trunk = mlp(in_dim, hidden, None, activation)
        self.head = nn.Linear(mlp_output_dim(in_dim, hidden), 1)

    def forward(self, features: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        if (condition is None) != (self.condition_dim == 0):
            raise ValueError(
                f"discriminator has condition_dim={self.condition_dim} but condition is "
                f"{'missing' if condition is None else 'given'}"
            )
        x = features if condition is None else torch.cat([features, condition.to(features.dtype)], dim=-1)
        return self.head(self.trunk(x)).squeeze(-1)

    def gradient_penalty(
        self, features: torch.Tensor, condition: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean_b ||dD/dfeatures_b||^2, D)``, differentiable (for the penalty's own gradient).

        The gradient is taken with respect to the features only (the one-hot is
        discrete). ``D`` is returned so the caller can reuse the forward pass.
        """
        x = features.detach().requires_grad_(True)
        d = self(x, condition)
        (grad,) = torch.autograd.grad(d.sum(), x, create_graph=True)
        return grad.square().sum(-1).mean(), d

    def logit_weight_norm_sq(self) -> torch.Tensor:
        """Sum of squared weights of the output layer."""
        return self.head.weight.square().sum()


def mismatched_conditions(condition: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """For each one-hot row, a one-hot of a different skill drawn uniformly among the others."""
    num_skills = condition.shape[-1]
    if num_skills < 2:
        raise ValueError("mismatched-skill negatives need at least two skills")
    skill = condition.argmax(dim=-1)
    shift = torch.randint(1, num_skills, skill.shape, device=condition.device, generator=generator)
    return nn.functional.one_hot((skill + shift) % num_skills, num_skills).to(condition.dtype)


class ReplayBuffer:
    """Circular buffer of policy discriminator features (and their condition), sampled uniformly."""

    def __init__(self, capacity: int, feature_dim: int, condition_dim: int = 0, device: torch.device | str = "cpu") -> None:
        if capacity <= 0:
            raise ValueError("capacity must be positive")
        self.capacity, self.device = capacity, torch.device(device)
        self.features = torch.zeros(capacity, feature_dim, device=self.device)
        self.condition = torch.zeros(capacity, condition_dim, device=self.device) if condition_dim else None
        self.ptr = 0  # next row to write
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def insert(self, features: torch.Tensor, condition: torch.Tensor | None = None) -> None:
        """Append rows, overwriting the oldest once full (of a batch larger than capacity, the last rows stay)."""
        if (condition is None) != (self.condition is None):
            raise ValueError("condition must be given exactly when the buffer has condition_dim > 0")
        n = features.shape[0]
        keep = min(n, self.capacity)
        start = (self.ptr + n - keep) % self.capacity
        idx = (start + torch.arange(keep, device=self.device)) % self.capacity
        self.features[idx] = features[n - keep:].to(self.device, self.features.dtype)
        if condition is not None and self.condition is not None:
            self.condition[idx] = condition[n - keep:].to(self.device, self.condition.dtype)
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(
        self, batch_size: int, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``batch_size`` rows drawn uniformly with replacement: ``(features, condition or None)``.

        A ``generator`` must live on the buffer's device.
        """
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        idx = torch.randint(0, self.size, (batch_size,), device=self.device, generator=generator)
        return self.features[idx], None if self.condition is None else self.condition[idx]


class AMPTrainer:
    """Discriminator, its shared input normaliser, optimiser and policy replay buffer.

    Args:
        feature_dim: size of the window features o^D (without the one-hot).
        num_skills: size of the skill one-hot appended to D's input; 0 for an
            unconditioned discriminator.
        parallel: a data-parallel context (see the module docstring); ``None``
            for one process.
    """

    def __init__(
        self,
        feature_dim: int,
        num_skills: int = 0,
        cfg: AMPConfig | None = None,
        device: torch.device | str = "cpu",
        parallel: DistContext | None = None,
    ) -> None:
        self.cfg = cfg or AMPConfig()
        self.parallel = parallel
        self.device = torch.device(device)
        self.feature_dim, self.num_skills = feature_dim, num_skills
        if self.cfg.mismatched_negatives and num_skills < 2:
            raise ValueError("mismatched_negatives needs a discriminator conditioned on at least two skills")
        self.discriminator = Discriminator(feature_dim, num_skills, self.cfg.hidden, self.cfg.activation).to(self.device)
        self.normalizer = (
            RunningMeanStd(feature_dim, clip=self.cfg.obs_clip, device=self.device) if self.cfg.normalize else None
        )
        self.optimizer = torch.optim.Adam(
            [
                {"params": self.discriminator.trunk.parameters(), "weight_decay": self.cfg.weight_decay},
                {"params": self.discriminator.head.parameters(), "weight_decay": 0.0},
            ],
            lr=self.cfg.learning_rate,
            betas=self.cfg.betas,
        )
        self.replay_buffer = ReplayBuffer(self.cfg.replay_capacity, feature_dim, num_skills, self.device)

    def normalize(self, features: torch.Tensor) -> torch.Tensor:
        return features if self.normalizer is None else self.normalizer.normalize(features)

    @torch.no_grad()
    def discriminate(self, features: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        """D of raw features (normalised with the current statistics), ``(B,)``."""
        return self.discriminator(self.normalize(features), condition)

    @torch.no_grad()
    def style_reward(self, features: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        """max(1 - 0.25 (D - 1)^2, 0) of raw features, ``(B,)``."""
        return style_reward(self.discriminate(features, condition))

    def update(
        self,
        reference: torch.Tensor,
        policy: torch.Tensor,
        reference_condition: torch.Tensor | None = None,
        policy_condition: torch.Tensor | None = None,
    ) -> dict[str, float]:
        """One gradient step on a batch of raw reference and policy features (and their one-hots).

        Updates the shared normaliser with both batches first. Returns ``loss``
        (total), ``lsgan_loss``, ``gp`` (``w_gp * mean ||grad||^2``, as added to the
        loss), ``grad_norm_sq`` (``mean ||grad||^2``), ``logit_reg``, ``d_reference``,
        ``d_policy`` (mean outputs), ``acc_reference`` (share D > 0),
        ``acc_policy`` (share D < 0) and, with mismatched negatives,
        ``d_mismatch`` / ``acc_mismatch``.
        """
        cfg, disc = self.cfg, self.discriminator
        if self.normalizer is not None:
            distributed.update_normalizer(self.normalizer, torch.cat([reference, policy], dim=0), self.parallel)
        ref = self.normalize(reference)
        pol = self.normalize(policy)

        grad_norm_sq, d_ref = disc.gradient_penalty(ref, reference_condition)
        d_pol = disc(pol, policy_condition)
        loss_ref = (d_ref - 1.0).square().mean()
        loss_neg = (d_pol + 1.0).square().mean()
        d_mis = None
        if cfg.mismatched_negatives:
            assert reference_condition is not None
            d_mis = disc(ref, mismatched_conditions(reference_condition))
            loss_neg = (1.0 - cfg.mismatch_weight) * loss_neg + cfg.mismatch_weight * (d_mis + 1.0).square().mean()
        lsgan = 0.5 * (loss_ref + loss_neg)
        gp = cfg.grad_penalty_weight * grad_norm_sq
        logit_reg = cfg.logit_reg_weight * disc.logit_weight_norm_sq()
        loss = lsgan + gp + logit_reg

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        distributed.all_reduce_gradients(disc.parameters(), self.parallel)  # the mean gradient of all ranks
        if cfg.max_grad_norm is not None:
            nn.utils.clip_grad_norm_(disc.parameters(), cfg.max_grad_norm)
        self.optimizer.step()

        with torch.no_grad():
            stats = {
                "loss": loss.detach(),
                "lsgan_loss": lsgan.detach(),
                "gp": gp.detach(),
                "grad_norm_sq": grad_norm_sq.detach(),
                "logit_reg": logit_reg.detach(),
                "d_reference": d_ref.detach().mean(),
                "d_policy": d_pol.detach().mean(),
                "acc_reference": (d_ref > 0).float().mean(),
                "acc_policy": (d_pol < 0).float().mean(),
            }
            if d_mis is not None:
                stats["d_mismatch"] = d_mis.mean()
                stats["acc_mismatch"] = (d_mis < 0).float().mean()
        return {key: val.item() for key, val in stats.items()}

    def state_dict(self) -> dict:
        """Discriminator, normaliser statistics and optimiser (not the replay buffer)."""
        return {
            "discriminator": self.discriminator.state_dict(),
            "normalizer": None if self.normalizer is None else self.normalizer.state_dict(),
            "optimizer": self.optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.discriminator.load_state_dict(state["discriminator"])
        if self.normalizer is not None and state.get("normalizer") is not None:
            self.normalizer.load_state_dict(state["normalizer"])
        if "optimizer" in state:  # absent from policy-only checkpoints (trainer ship)
            self.optimizer.load_state_dict(state["optimizer"])

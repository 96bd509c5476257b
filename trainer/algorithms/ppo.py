"""Proximal Policy Optimization (clipped surrogate) with GAE and a KL-adaptive learning rate.

PPO here knows nothing about the environment: the training loop feeds it
tensors. The environment interface the trainer expects (batched over ``N``
environments, torch tensors on one device, automatic reset of finished envs):

``reset() -> (obs, value_obs)``
    ``obs``: ``(N, obs_dim)`` policy observations o^pi; ``value_obs``:
    ``(N, value_obs_dim)`` privileged value observations o^V.

``step(actions) -> (obs, value_obs, rewards, dones, timeouts, info)``
    ``actions``: ``(N, action_dim)``, raw samples of the policy (the env clips or
    scales a copy: it must not modify ``actions`` in place, they are stored for
    the update). ``rewards``: ``(N,)``. ``dones``: ``(N,)`` bool, True where an
    episode ended at this step for any reason (termination or time limit);
    those envs are already reset, so ``obs``/``value_obs`` are the first
    observations of their next episode. ``timeouts``: ``(N,)`` bool, the subset
    of ``dones`` that ended by the time limit (not by failure): their return is
    bootstrapped. ``info`` is a dict; if it holds ``"terminal_value_obs"``
    (``(N, value_obs_dim)``: the value observation of the state the step reached,
    before any reset, for every env) time-outs bootstrap with V of that state;
    otherwise with V of the state the action was taken in (the rsl_rl
    approximation).

One training iteration::

    for t in range(cfg.num_steps_per_env):
        step = ppo.act(obs, value_obs)
        obs, value_obs, rewards, dones, timeouts, info = env.step(step.actions)
        ppo.process_env_step(step, rewards, dones, timeouts, info.get("terminal_value_obs"))
    ppo.compute_returns(value_obs)
    stats = ppo.update()

Returns and advantages use GAE(gamma, lambda) (Schulman et al. 2016). The update
runs ``num_learning_epochs`` passes over ``num_mini_batches`` random
mini-batches, minimising the clipped surrogate, the (optionally clipped) value
loss and minus an entropy bonus, with gradient-norm clipping. With
``schedule="adaptive"`` the learning rate follows the KL divergence between the
rollout policy and the current one on each mini-batch (the rsl_rl rule, see
:func:`adapt_learning_rate`); the paper starts it at 1e-5.

Data-parallel (a :class:`trainer.algorithms.distributed.DistContext` with several ranks,
each with its own environments): gradients are averaged over the ranks before
clipping and stepping, the KL is averaged before it adapts the learning rate,
rollout-wide advantage normalisation uses the mean/std of all ranks, and the
observation statistics merge every rank's rollout; every rank then takes the
same step. The mini-batches are each rank's own (``num_mini_batches`` per rank).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Literal, NamedTuple

import torch
from torch import nn

from trainer.algorithms import distributed
from trainer.algorithms.distributed import DistContext
from trainer.algorithms.networks import ActorCritic


@dataclass
class PPOConfig:
    """PPO hyperparameters (defaults: rsl_rl legged-robot values, paper learning rate)."""

    num_steps_per_env: int = 32  # rollout horizon T (paper G1: 4096 envs x 32 steps)
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    gamma: float = 0.99
    lam: float = 0.95  # GAE lambda
    clip_param: float = 0.2  # surrogate ratio clip, also the value clip
    value_loss_coef: float = 1.0
    use_clipped_value_loss: bool = True
    entropy_coef: float = 0.01
    learning_rate: float = 1e-5  # initial learning rate (paper)
    schedule: Literal["adaptive", "fixed"] = "adaptive"  # KL-driven or fixed
    desired_kl: float = 0.01
    lr_min: float = 1e-5
    lr_max: float = 1e-2
    max_grad_norm: float | None = 1.0  # "none" in TOML: no clipping
    normalize_advantages: bool = True  # over the whole rollout, once
    normalize_advantages_per_minibatch: bool = False  # instead, per mini-batch
    bootstrap_timeouts: bool = True
    update_obs_normalization: bool = True  # merge the rollout into the obs statistics after update()


def adapt_learning_rate(lr: float, kl: float, desired_kl: float, lr_min: float = 1e-5, lr_max: float = 1e-2) -> float:
    """rsl_rl's KL-adaptive rule: divide by 1.5 if kl > 2 desired, multiply by 1.5 if kl < desired / 2, clamp."""
    if kl > 2.0 * desired_kl:
        lr = lr / 1.5
    elif kl < 0.5 * desired_kl:
        lr = lr * 1.5
    return min(max(lr, lr_min), lr_max)


def gaussian_kl(
    mean_old: torch.Tensor, std_old: torch.Tensor, mean_new: torch.Tensor, std_new: torch.Tensor
) -> torch.Tensor:
    """KL(N_old || N_new) of diagonal Gaussians, summed over the last dimension."""
    return (
        torch.log(std_new / std_old)
        + (std_old.square() + (mean_old - mean_new).square()) / (2.0 * std_new.square())
        - 0.5
    ).sum(-1)


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    last_values: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation on ``(T, N)`` tensors.

    ``delta_t = r_t + gamma (1 - done_t) V_{t+1} - V_t``,
    ``A_t = delta_t + gamma lam (1 - done_t) A_{t+1}``, with ``V_T = last_values``
    and returns ``A_t + V_t``. Time-out bootstrapping is expected to be folded
    into ``rewards`` already (``r_t += gamma V(s_{t+1})`` where the episode was cut).

    Returns ``(returns, advantages)``.
    """
    num_steps = rewards.shape[0]
    not_done = 1.0 - dones.float()
    advantages = torch.zeros_like(values)
    next_advantage = torch.zeros_like(last_values)
    next_values = last_values
    for t in reversed(range(num_steps)):
        delta = rewards[t] + gamma * not_done[t] * next_values - values[t]
        next_advantage = delta + gamma * lam * not_done[t] * next_advantage
        advantages[t] = next_advantage
        next_values = values[t]
    return advantages + values, advantages


class PolicyStep(NamedTuple):
    """What :meth:`PPO.act` computed for one environment step (all detached)."""

    obs: torch.Tensor  # (N, obs_dim), raw
    value_obs: torch.Tensor  # (N, value_obs_dim), raw
    actions: torch.Tensor  # (N, action_dim)
    log_prob: torch.Tensor  # (N,)
    values: torch.Tensor  # (N,)
    mean: torch.Tensor  # (N, action_dim), policy mean (for the KL)
    std: torch.Tensor  # (N, action_dim), policy std (for the KL)


class MiniBatch(NamedTuple):
    """A flat mini-batch of rollout samples, shape ``(B, ...)``."""

    obs: torch.Tensor
    value_obs: torch.Tensor
    actions: torch.Tensor
    old_log_prob: torch.Tensor
    old_values: torch.Tensor
    old_mean: torch.Tensor
    old_std: torch.Tensor
    returns: torch.Tensor
    advantages: torch.Tensor


class RolloutStorage:
    """Fixed-size ``(T, N, ...)`` buffers of one on-policy rollout."""

    def __init__(
        self,
        num_steps: int,
        num_envs: int,
        obs_dim: int,
        value_obs_dim: int,
        action_dim: int,
        device: torch.device | str = "cpu",
    ) -> None:
        self.num_steps, self.num_envs, self.device = num_steps, num_envs, torch.device(device)
        T, N = num_steps, num_envs

        def zeros(*shape: int) -> torch.Tensor:
            return torch.zeros(T, N, *shape, device=self.device)

        self.obs = zeros(obs_dim)
        self.value_obs = zeros(value_obs_dim)
        self.actions = zeros(action_dim)
        self.log_prob = zeros()
        self.values = zeros()
        self.mean = zeros(action_dim)
        self.std = zeros(action_dim)
        self.rewards = zeros()  # time-out bootstrap already added
        self.dones = zeros()
        self.timeouts = zeros()
        self.returns = zeros()
        self.advantages = zeros()
        self.step = 0

    @property
    def full(self) -> bool:
        return self.step == self.num_steps

    def clear(self) -> None:
        self.step = 0

    def add(self, step: PolicyStep, rewards: torch.Tensor, dones: torch.Tensor, timeouts: torch.Tensor) -> None:
        """Store one step for all envs."""
        if self.full:
            raise RuntimeError("rollout storage is full; call update() (or clear()) first")
        t = self.step
        self.obs[t].copy_(step.obs)
        self.value_obs[t].copy_(step.value_obs)
        self.actions[t].copy_(step.actions)
        self.log_prob[t].copy_(step.log_prob)
        self.values[t].copy_(step.values)
        self.mean[t].copy_(step.mean)
        self.std[t].copy_(step.std)
        self.rewards[t].copy_(rewards.reshape(-1))
        self.dones[t].copy_(dones.reshape(-1))
        self.timeouts[t].copy_(timeouts.reshape(-1))
        self.step += 1

    def compute_returns(
        self,
        last_values: torch.Tensor,
        gamma: float,
        lam: float,
        normalize_advantages: bool,
        parallel: DistContext | None = None,
    ) -> None:
        """Fill ``returns`` and ``advantages`` by GAE; optionally normalise advantages over the rollout.

        With a data-parallel ``parallel`` context the normalisation uses the mean and std of all ranks' advantages.
        """
        if not self.full:
            raise RuntimeError(f"rollout incomplete: {self.step}/{self.num_steps} steps")
        self.returns, self.advantages = compute_gae(self.rewards, self.values, self.dones, last_values, gamma, lam)
        if normalize_advantages:
            mean, std = distributed.mean_std(self.advantages, parallel)
            self.advantages = (self.advantages - mean) / (std + 1e-8)

    def mini_batches(self, num_mini_batches: int, num_epochs: int) -> Iterator[MiniBatch]:
        """``num_epochs`` random permutations of the flattened rollout, each cut into ``num_mini_batches``."""
        total = self.num_steps * self.num_envs
        size = total // num_mini_batches
        if size == 0:
            raise ValueError(f"{num_mini_batches} mini-batches for {total} samples")
        flat = [
            x.reshape(total, *x.shape[2:])
            for x in (
                self.obs, self.value_obs, self.actions, self.log_prob, self.values,
                self.mean, self.std, self.returns, self.advantages,
            )
        ]
        for _ in range(num_epochs):
            perm = torch.randperm(total, device=self.device)
            for i in range(num_mini_batches):
                idx = perm[i * size:(i + 1) * size]
                yield MiniBatch(*(x[idx] for x in flat))


class PPO:
    """PPO for an :class:`ActorCritic` on ``num_envs`` parallel environments.

    Device-agnostic: the actor-critic is moved to ``device`` and all inputs are
    expected there. ``parallel`` makes the update data-parallel (see the module
    docstring); ``None`` or one rank is the plain single-process update.
    """

    def __init__(
        self,
        actor_critic: ActorCritic,
        num_envs: int,
        cfg: PPOConfig | None = None,
        device: torch.device | str = "cpu",
        parallel: DistContext | None = None,
    ) -> None:
        self.cfg = cfg or PPOConfig()
        self.parallel = parallel
        if self.cfg.schedule not in ("adaptive", "fixed"):
            raise ValueError(f"schedule must be 'adaptive' or 'fixed', not {self.cfg.schedule!r}")
        self.device = torch.device(device)
        self.actor_critic = actor_critic.to(self.device)
        self.learning_rate = self.cfg.learning_rate
        self.optimizer = torch.optim.Adam(self.actor_critic.parameters(), lr=self.learning_rate)
        self.storage = RolloutStorage(
            self.cfg.num_steps_per_env, num_envs, actor_critic.obs_dim,
            actor_critic.value_obs_dim, actor_critic.action_dim, self.device,
        )

    @torch.no_grad()
    def act(self, obs: torch.Tensor, value_obs: torch.Tensor) -> PolicyStep:
        """Sample actions for a rollout step and record what the update needs.

        The observations are copied, so an env may reuse its buffers in ``step``.
        """
        dist = self.actor_critic.distribution(obs)
        actions = dist.sample()
        return PolicyStep(
            obs=obs.clone(), value_obs=value_obs.clone(), actions=actions,
            log_prob=dist.log_prob(actions).sum(-1),
            values=self.actor_critic.value(value_obs),
            mean=dist.mean, std=dist.stddev,
        )

    @torch.no_grad()
    def process_env_step(
        self,
        step: PolicyStep,
        rewards: torch.Tensor,
        dones: torch.Tensor,
        timeouts: torch.Tensor,
        terminal_value_obs: torch.Tensor | None = None,
    ) -> None:
        """Store the step; on time-outs add ``gamma * V(next state)`` to the reward.

        ``terminal_value_obs`` (``(N, value_obs_dim)``, the state reached before
        the reset) gives V(next state); without it V of the current state is
        used instead.
        """
        rewards = rewards.reshape(-1).float()
        timeouts = timeouts.reshape(-1).float()
        if self.cfg.bootstrap_timeouts:
            if terminal_value_obs is not None:
                boot = self.actor_critic.value(terminal_value_obs)
            else:
                boot = step.values
            rewards = rewards + self.cfg.gamma * boot * timeouts
        self.storage.add(step, rewards, dones.reshape(-1).float(), timeouts)

    @torch.no_grad()
    def compute_returns(self, last_value_obs: torch.Tensor) -> None:
        """GAE over the stored rollout, bootstrapping from V(last_value_obs)."""
        last_values = self.actor_critic.value(last_value_obs)
        self.storage.compute_returns(
            last_values, self.cfg.gamma, self.cfg.lam,
            self.cfg.normalize_advantages and not self.cfg.normalize_advantages_per_minibatch,
            self.parallel,
        )

    def _set_learning_rate(self, lr: float) -> None:
        self.learning_rate = lr
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def update(self) -> dict[str, float]:
        """Optimise on the stored rollout, then clear it.

        Returns means over mini-batches of ``policy_loss``, ``value_loss``,
        ``entropy``, ``kl`` (rollout policy vs. current, before each step),
        ``clip_fraction`` (share of |ratio - 1| > clip) and ``grad_norm``
        (before clipping), plus the final ``lr`` and the mean ``action_std``.
        """
        cfg, ac = self.cfg, self.actor_critic
        sums: dict[str, torch.Tensor] = {}
        count = 0
        for batch in self.storage.mini_batches(cfg.num_mini_batches, cfg.num_learning_epochs):
            dist = ac.distribution(batch.obs)
            log_prob = dist.log_prob(batch.actions).sum(-1)
            entropy = dist.entropy().sum(-1).mean()
            values = ac.value(batch.value_obs)

            with torch.no_grad():
                kl = gaussian_kl(batch.old_mean, batch.old_std, dist.mean, dist.stddev).mean()
                kl = distributed.all_reduce_mean(kl, self.parallel)  # every rank adapts to the same KL
            if cfg.schedule == "adaptive":
                self._set_learning_rate(
                    adapt_learning_rate(self.learning_rate, kl.item(), cfg.desired_kl, cfg.lr_min, cfg.lr_max)
                )

            advantages = batch.advantages
            if cfg.normalize_advantages and cfg.normalize_advantages_per_minibatch:
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
            ratio = torch.exp(log_prob - batch.old_log_prob)
            surrogate = advantages * ratio
            surrogate_clipped = advantages * ratio.clamp(1.0 - cfg.clip_param, 1.0 + cfg.clip_param)
            policy_loss = -torch.min(surrogate, surrogate_clipped).mean()

            if cfg.use_clipped_value_loss:
                values_clipped = batch.old_values + (values - batch.old_values).clamp(-cfg.clip_param, cfg.clip_param)
                value_loss = torch.max((values - batch.returns).square(), (values_clipped - batch.returns).square()).mean()
            else:
                value_loss = (values - batch.returns).square().mean()

            loss = policy_loss + cfg.value_loss_coef * value_loss - cfg.entropy_coef * entropy
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            distributed.all_reduce_gradients(ac.parameters(), self.parallel)  # the mean gradient of all ranks
            # max_grad_norm None ("none"): no clipping, the norm is still reported
            max_norm = float("inf") if cfg.max_grad_norm is None else cfg.max_grad_norm
            grad_norm = nn.utils.clip_grad_norm_(ac.parameters(), max_norm)
            self.optimizer.step()

            step_stats = {
                "policy_loss": policy_loss.detach(),
                "value_loss": value_loss.detach(),
                "entropy": entropy.detach(),
                "kl": kl,
                "clip_fraction": ((ratio.detach() - 1.0).abs() > cfg.clip_param).float().mean(),
                "grad_norm": grad_norm.detach(),
            }
            for key, val in step_stats.items():
                sums[key] = sums.get(key, 0.0) + val
            count += 1

        if cfg.update_obs_normalization:
            s = self.storage
            ac.update_normalization(s.obs.reshape(-1, ac.obs_dim), s.value_obs.reshape(-1, ac.value_obs_dim),
                                    self.parallel)
        self.storage.clear()
        stats = {key: (val / count).item() for key, val in sums.items()}
        stats["lr"] = self.learning_rate
        stats["action_std"] = ac.std.mean().item()
        return stats

    def state_dict(self) -> dict:
        """Actor-critic (with normaliser statistics), optimiser and learning rate."""
        return {
            "actor_critic": self.actor_critic.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "learning_rate": self.learning_rate,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore; a policy-only checkpoint (``trainer ship``) has no optimiser state and keeps fresh ones."""
        self.actor_critic.load_state_dict(state["actor_critic"])
        if "optimizer" in state:
            self.optimizer.load_state_dict(state["optimizer"])
        if "learning_rate" in state:
            self._set_learning_rate(float(state["learning_rate"]))

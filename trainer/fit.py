"""``trainer fit``: PPO + Adversarial Motion Priors on a packed AMP dataset.

One iteration (Piseno et al., II-C, IV-C; Peng et al. 2021)::

    rollout   T = ppo.num_steps_per_env control steps of all N envs with the
              current policy; the env returns the raw measurements (velocity error,
              contacts, power, ...) the reward table weighs, and the AMP window o^D
              of every transition (the state the step reached, before resets)
    style     r_style = max(1 - 0.25 (D(o^D, e) - 1)^2, 0) of the whole rollout
              in one batch with the discriminator as it was during the rollout;
              reward r = the [reward] table's step reward + w_style r_style
              (the paper: 2 r_style + r_task; trainer.rewards.table)
    replay    the rollout's windows go into the discriminator's replay buffer
    D update  disc_updates steps on disc_batch_size reference windows (balanced
              over skills, from the dataset) vs replayed policy windows
    PPO       GAE + clipped PPO with the KL-adaptive learning rate

Modes (``train.mode``): ``multi`` conditions policy and discriminator on the
skill one-hot (the paper's method; ``amp.mismatched_negatives`` adds reference
windows under a wrong skill as negatives); ``nscd`` conditions only the policy
(the NSCD ablation); ``ss`` trains one skill (``train.single_skill``) with no
one-hot anywhere (SS-Walk).

Run directory ``RUN/``: ``config.toml`` (resolved), ``log.jsonl`` (one JSON
object per iteration), TensorBoard events under ``tb/`` (tensorboardX; view with
``tensorboard --logdir RUN/tb``), ``resume.pt`` (the whole training state, replay
buffer included) and the policy-sized ``checkpoints/ckpt_<iteration>.pt`` and ``latest.pt``.
``--resume`` continues from ``resume.pt`` with the stored configuration; with
the same build and thread count the result equals the uninterrupted run's
(every RNG, the simulation state, the replay buffer and the optimisers are
checkpointed). A non-finite physics state or loss stops the run with an error
naming the iteration; the last good checkpoint is kept.

The reward is the configuration's ``[reward]`` table (:mod:`trainer.rewards`): the paper's AMP table
(``paper.toml``: 2 r_style + r_task), the energy-consumption baseline of Fu et al. (``--config ec``:
r_task + alive - w P / (m g), no style term, so no discriminator updates) or the motion-tracking baseline
(``--config mt``, with ``env.reference_tracking``: sum_k w_k exp(-rho_k e_k) against each env's
phase-indexed reference clip, likewise without style). One loop for all three; the log has the reward's
breakdown (``<group>_reward``) and its total.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from motionkit.dataset import AmpDataset, AmpLoader
from motionkit.errors import ConfigError, MotionkitError, SchemaError
from motionkit.fileio import atomic_output
from motionkit.features import FeatureSpec
from motionkit.robot import RobotSpec
from trainer import checkpoint
from trainer.algorithms import distributed
from trainer.algorithms.amp import AMPTrainer
from trainer.config import TrainConfig
from trainer.data import amp_window, load_dataset
from trainer.algorithms.distributed import DistContext
from trainer.env import LocomotionEnv, PhysicsError
from trainer.evaluation.rollout import policy_steps
from trainer.algorithms.networks import ActorCritic
from trainer.algorithms.ppo import PPO, PolicyStep
from trainer.rewards import RewardTable

# keys that may differ between a run and its --resume
RESUMABLE_CHANGES = {
    ("train", "iterations"), ("train", "max_wall_s"), ("train", "log_every"), ("train", "checkpoint_every"),
    ("train", "keep_checkpoints"), ("train", "device"),
}


# |statistic| beyond which an iteration counts as diverged, like a NaN (the run stops, the last good checkpoint
# stays): a PPO update's KL(old || new) is ~ppo.desired_kl (0.01) and a clipped surrogate with normalised
# advantages is O(1); a KL of 100 nats or these losses mean the update left the policy-gradient regime
DIVERGED = {"kl": 100.0, "policy_loss": 1e3, "value_loss": 1e8, "disc_loss": 1e6}


class TrainingError(MotionkitError):
    """Training stopped: non-finite physics or losses, or a diverged update. ``iteration`` is where it happened."""

    def __init__(self, message: str, iteration: int, checkpoint_path: Path | None):
        kept = f"; last good checkpoint: {checkpoint_path}" if checkpoint_path else "; no checkpoint written yet"
        super().__init__(f"iteration {iteration}: {message}{kept}")
        self.iteration = iteration
        self.checkpoint_path = checkpoint_path


# --------------------------------------------------------------------------- trainer


@dataclass
class IterationStats:
    iteration: int
    samples_per_s: float
    wall_s: float
    values: dict[str, float]


class Trainer:
    """Builds env, actor-critic, PPO and AMP from a configuration and runs the loop.

    ``out_dir=None`` runs in memory (no logs, no checkpoints).

    ``parallel`` (from :func:`trainer.algorithms.distributed.init`) makes this process one
    rank of a data-parallel job: it runs its own ``env.num_envs`` environments
    on ``parallel.device`` with seeds ``train.seed + SEED_STRIDE * rank``, and
    PPO and the discriminator average their gradients (and merge their
    normalisers) over the ranks. Only rank 0 writes ``out_dir``; the logged
    statistics are reduced over the ranks (means; samples/s summed).
    """

    def __init__(
        self,
        cfg: TrainConfig,
        dataset: str | Path | AmpDataset,
        robot: str | RobotSpec,
        out_dir: str | Path | None = None,
        *,
        log: Callable[[str], None] | None = None,
        parallel: DistContext | None = None,
    ) -> None:
        self.cfg = cfg
        self.parallel = parallel or DistContext(device=torch.device(cfg.train.device))
        self.robot = robot if isinstance(robot, RobotSpec) else RobotSpec.load(robot)
        self.ds = dataset if isinstance(dataset, AmpDataset) else load_dataset(dataset, self.robot)
        self.ds = amp_window(self.ds, cfg.amp.history)
        self.dataset_path = None if isinstance(dataset, AmpDataset) else str(Path(dataset).resolve())
        self.out_dir = None if out_dir is None or not self.parallel.is_main else Path(out_dir)
        self.log = log or (lambda msg: None)
        t = cfg.train
        seed = distributed.rank_seed(t.seed, self.parallel.rank)  # = t.seed on rank 0 / in one process
        torch.set_num_threads(max(1, t.torch_threads))
        torch.manual_seed(seed)
        self.device = self.parallel.device if self.parallel.enabled else torch.device(t.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ConfigError("--device cuda: this torch build has no CUDA device")

        ds = self.ds
        S = ds.num_skills
        if t.mode == "ss":
            name = t.single_skill or ds.skill_names[0]
            if name not in ds.skill_names:
                raise ConfigError(f"train.single_skill '{name}' is not a skill of the dataset ({', '.join(ds.skill_names)})")
            self.skill_ids = [ds.skill_id(name)]
        else:
            self.skill_ids = list(range(S))
            empty = [ds.skill_names[i] for i in self.skill_ids if ds.skill_window_count[i] == 0]
            if empty:
                raise SchemaError(f"dataset skills {empty} have no windows", self.dataset_path)
        self.disc_conditioned = t.mode == "multi"
        if self.disc_conditioned and S < 2 and cfg.amp.mismatched_negatives:
            raise ConfigError("amp.mismatched_negatives needs a dataset with at least two skills")
        # separate streams: reference windows for D, reference states for RSI
        self.ref_loader = AmpLoader(ds, seed=seed + 1)
        self.rsi_loader = AmpLoader(ds, seed=seed + 2)
        self.env = LocomotionEnv(
            self.robot, cfg.env, features=ds.layout.names, amp_history=ds.history, num_skills=S,
            skills=self.skill_ids, skill_obs=t.mode != "ss",
            reference=self.rsi_loader if (cfg.env.rsi_prob > 0 or cfg.env.reference_tracking
                                          or cfg.env.target_vx_mode == "reference") else None,
            domain_rand=cfg.domain_rand, seed=seed + 3, device=self.device, backend=cfg.env.backend,
        )
        env = self.env
        self.hd = ds.history * ds.feature_dim
        self.actor_critic = ActorCritic(env.obs_dim, env.value_obs_dim, env.num_actions, cfg.policy)
        self.ppo = PPO(self.actor_critic, env.num_envs, cfg.ppo, self.device, parallel=self.parallel)
        self.amp = self._new_discriminator()
        self.disc_updates = t.disc_updates or cfg.ppo.num_learning_epochs * cfg.ppo.num_mini_batches
        self.reward = RewardTable(cfg.reward, env.robot_weight,
                                  self._air_time_targets() if cfg.reward.air_time.weight else None)
        self.use_style = cfg.reward.uses_style
        T, N = cfg.ppo.num_steps_per_env, env.num_envs
        self.amp_rollout = torch.zeros(T, N, env.amp_obs_dim, device=self.device)
        # the reward's breakdown per step ({group: (T, N)}, trainer.rewards.table) and the power P (W)
        self.reward_rollout = {g: torch.zeros(T, N, device=self.device) for g in self.reward.keys}
        self.power_rollout = torch.zeros(T, N, device=self.device)

        self.iteration = 0
        self.wall_s = 0.0
        self.episode_lengths: deque[float] = deque(maxlen=200)
        self.episode_returns: deque[float] = deque(maxlen=200)
        self.last_checkpoint: Path | None = None
        self._tb = None
        self.obs: torch.Tensor | None = None
        self.value_obs: torch.Tensor | None = None

    # ------------------------------------------------------------------ pieces
    def _new_discriminator(self) -> AMPTrainer:
        """A new discriminator (networks, normaliser, optimiser, replay buffer) for windows of ``self.hd`` values."""
        cond = self.ds.num_skills if self.disc_conditioned else 0
        return AMPTrainer(self.hd, cond, self.cfg.amp, self.device, parallel=self.parallel)

    def restart_discriminator(self) -> None:
        """``amp.restart_iteration``: a new discriminator on windows of ``amp.restart_history`` steps (0: the
        current window), the reference loaders and the env's windows rebuilt for it, and new episodes in every
        env; the policy, value function, their optimiser and the learning rate go on. ``amp.history`` becomes
        the new window, so the checkpoints from here on describe the discriminator they hold."""
        a = self.cfg.amp
        history = a.restart_history or self.ds.history
        before = self.ds.history
        self.ds = amp_window(self.ds, history)
        a.history = self.ds.history
        for name in ("ref_loader", "rsi_loader"):  # same draws as before, from the rebuilt windows
            old = getattr(self, name)
            new = AmpLoader(self.ds)
            new.rng.bit_generator.state = old.rng.bit_generator.state
            setattr(self, name, new)
        uses_reference = self.env.reference is not None
        self.env.set_amp_history(self.ds.history, self.rsi_loader if uses_reference else None)
        self.hd = self.ds.history * self.ds.feature_dim
        self.amp = self._new_discriminator()
        distributed.broadcast_module(self.amp.discriminator, self.parallel)
        T, N = self.cfg.ppo.num_steps_per_env, self.env.num_envs
        self.amp_rollout = torch.zeros(T, N, self.env.amp_obs_dim, device=self.device)
        self.obs = self.value_obs = None  # the next rollout starts with env.reset()
        self.log(f"iteration {self.iteration}: a new discriminator on {self.ds.history}-step windows "
                 f"(was {before}; amp.restart_iteration)")

    def _air_time_targets(self) -> torch.Tensor:
        """Per skill id: the swing duration (s) the air-time term asks for: ``reward.air_time.target``, or
        (0) the skill's mean reference swing duration from the dataset's foot contacts."""
        S = self.ds.num_skills
        if self.cfg.reward.air_time.target > 0:
            return torch.full((S,), float(self.cfg.reward.air_time.target), device=self.device)
        from trainer.evaluation.gait import reference_gait

        if self.ds.foot_contact is None:
            raise ConfigError("reward.air_time with target = 0 takes the swing durations from the "
                              "dataset's foot_contact, which this file lacks: pack it again", self.ds.path)
        gait = reference_gait(self.ds)
        swing = [gait[name]["swing_s"] for name in self.ds.skill_names]
        bad = [n for n, v in zip(self.ds.skill_names, swing) if not math.isfinite(v)]
        if bad:
            raise ConfigError(f"skills {bad} have no complete swing phase in their clips: set reward.air_time.target",
                              self.ds.path)
        return torch.tensor(swing, dtype=torch.float32, device=self.device)

    def _split(self, amp_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        feats = amp_obs[..., : self.hd]
        cond = amp_obs[..., self.hd:] if self.disc_conditioned else None
        return feats, cond

    def _reference_batch(self, batch: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        ss = self.cfg.train.mode == "ss"
        w, skill = self.ref_loader.windows(batch, skill=self.skill_ids[0] if ss else None, balanced=not ss,
                                           return_skill=True)
        feats = torch.as_tensor(w[:, : self.hd], device=self.device)
        if not self.disc_conditioned:
            return feats, None
        cond = torch.nn.functional.one_hot(torch.as_tensor(skill, device=self.device), self.ds.num_skills).float()
        return feats, cond

    def _bf16_actor_critic(self):
        """bf16 copies of actor and critic (refreshed every iteration) for rollout inference."""
        import copy

        ac = self.actor_critic
        return copy.deepcopy(ac.actor).to(torch.bfloat16), copy.deepcopy(ac.critic).to(torch.bfloat16)

    @torch.no_grad()
    def _act_bf16(self, nets, obs: torch.Tensor, vobs: torch.Tensor) -> PolicyStep:
        """PPO.act with the networks in bfloat16 (normalisers, sampling and log-probabilities in float32)."""
        ac = self.actor_critic
        actor, critic = nets
        mean = actor(ac.obs_normalizer(obs).to(torch.bfloat16)).float()
        std = ac.std.expand_as(mean)
        dist = torch.distributions.Normal(mean, std)
        actions = dist.sample()
        values = critic(ac.value_obs_normalizer(vobs).to(torch.bfloat16)).float().squeeze(-1)
        return PolicyStep(obs=obs.clone(), value_obs=vobs.clone(), actions=actions,
                          log_prob=dist.log_prob(actions).sum(-1), values=values, mean=mean, std=std)

    def rollout(self) -> dict[str, float]:
        """Collect one rollout into PPO's storage (task reward only); fills ``amp_rollout``."""
        env, ppo = self.env, self.ppo
        if self.obs is None:
            self.obs, self.value_obs = env.reset()
        obs, vobs = self.obs, self.value_obs
        feet = 0.0
        bf16 = self._bf16_actor_critic() if self.cfg.train.rollout_dtype == "bfloat16" else None
        for t in range(self.cfg.ppo.num_steps_per_env):
            step = ppo.act(obs, vobs) if bf16 is None else self._act_bf16(bf16, obs, vobs)
            obs, vobs, _, dones, timeouts, info = env.step(step.actions)
            boot = info["terminal_value_obs"] if bool(timeouts.any()) else None
            reward, parts = self.reward.step(info)
            ppo.process_env_step(step, reward, dones, timeouts, boot)
            self.amp_rollout[t] = info["amp_obs"]
            for g, v in parts.items():
                self.reward_rollout[g][t] = v
            self.power_rollout[t] = info["power"]
            feet += float(info["feet_contact"].float().mean())
            self.episode_lengths.extend(info["episode_length"].tolist())
            self.episode_returns.extend(info["episode_return"].tolist())
        self.obs, self.value_obs = obs, vobs
        if bf16 is not None:
            self._fp32_log_probs()
        return {"feet_contact": feet / self.cfg.ppo.num_steps_per_env}

    @torch.no_grad()
    def _fp32_log_probs(self) -> None:
        """After a bf16 rollout: the stored log-probabilities, means and stds of the sampled actions under
        the float32 policy that the update differentiates, so the PPO ratio is exactly 1 at the first
        mini-batch (the bf16 copy only chose the actions). One batched float32 forward pass."""
        st = self.ppo.storage
        T, N = st.log_prob.shape[:2]
        dist = self.actor_critic.distribution(st.obs.reshape(T * N, -1))
        st.log_prob.copy_(dist.log_prob(st.actions.reshape(T * N, -1)).sum(-1).reshape(T, N))
        st.mean.copy_(dist.mean.reshape(st.mean.shape))
        st.std.copy_(dist.stddev.reshape(st.std.shape))

    def train_iteration(self) -> IterationStats:
        cfg, t_cfg = self.cfg, self.cfg.train
        t0 = time.perf_counter()
        self.reward.iteration = self.iteration
        extra = self.rollout()
        t_roll = time.perf_counter() - t0
        T, N = cfg.ppo.num_steps_per_env, self.env.num_envs

        feats, cond = self._split(self.amp_rollout.reshape(T * N, -1))
        style = style_used = None
        if self.use_style:
            style = self.amp.style_reward(feats, cond).reshape(T, N)
            style_used = torch.zeros_like(style) if self.iteration < t_cfg.disc_warmup_iterations else style
            self.reward.add_style(self.ppo.storage.rewards, style_used)
            self.amp.replay_buffer.insert(feats, cond)
        # else (EC, MT: reward.style.weight = 0): no style reward, the discriminator is not trained
        self.ppo.compute_returns(self.value_obs)

        disc: dict[str, float] = {}
        for _ in range(self.disc_updates if self.use_style else 0):
            ref_f, ref_c = self._reference_batch(t_cfg.disc_batch_size)
            pol_f, pol_c = self.amp.replay_buffer.sample(t_cfg.disc_batch_size)
            st = self.amp.update(ref_f, pol_f, ref_c, pol_c)
            for k, v in st.items():
                disc[k] = disc.get(k, 0.0) + v / self.disc_updates
        ppo_stats = self.ppo.update()
        dt = time.perf_counter() - t0
        self.wall_s += dt

        values = {
            "episode_length": float(np.mean(self.episode_lengths)) if self.episode_lengths else float("nan"),
            **self.reward.log_values(self.reward_rollout, style, style_used),
            "power": float(self.power_rollout.mean()),
            "disc_acc_reference": disc.get("acc_reference", float("nan")),
            "disc_acc_policy": disc.get("acc_policy", float("nan")),
            "disc_loss": disc.get("loss", float("nan")),
            "disc_gp": disc.get("gp", float("nan")),
            "d_reference": disc.get("d_reference", float("nan")),
            "d_policy": disc.get("d_policy", float("nan")),
            "rollout_s": t_roll,
            "update_s": dt - t_roll,
            **{k: v for k, v in ppo_stats.items()},
            **extra,
        }
        if "acc_mismatch" in disc:
            values["disc_acc_mismatch"] = disc["acc_mismatch"]
        values, samples_per_s = self._reduce_over_ranks(values, T * N / dt)
        self._check_finite(values)
        stats = IterationStats(self.iteration, samples_per_s, self.wall_s, values)
        self.iteration += 1
        return stats

    def _reduce_over_ranks(self, values: dict[str, float], samples_per_s: float) -> tuple[dict[str, float], float]:
        """Data-parallel: every statistic averaged over the ranks, samples/s summed (one all-reduce).

        The episode length is the mean over all ranks' recent episodes (a rank
        may have finished none yet). A NaN on any rank is NaN on all, so every
        rank stops at the same iteration. One process: the inputs unchanged.
        """
        if not self.parallel.enabled:
            return values, samples_per_s
        means = {k: v for k, v in values.items() if k != "episode_length"}
        sums = {"samples_per_s": samples_per_s, "episode_length_sum": float(np.sum(self.episode_lengths)),
                "episodes": float(len(self.episode_lengths))}
        means, sums = distributed.reduce_scalars(means, sums, self.parallel)
        episode_length = sums["episode_length_sum"] / sums["episodes"] if sums["episodes"] else float("nan")
        return {"episode_length": episode_length, **means}, sums["samples_per_s"]

    def _check_finite(self, values: dict[str, float]) -> None:
        keys = ("policy_loss", "value_loss", "kl", "task_reward", "energy_reward", "action_std") + (
            ("disc_loss", "style_reward") if self.use_style else ())
        bad = [k for k in keys if k in values and not math.isfinite(values[k])]
        if not bad:
            bad = self._non_finite_parameters()
        if bad:
            raise TrainingError(f"non-finite {', '.join(bad)}", self.iteration, self.last_checkpoint)
        absurd = [f"{k} {values[k]:.3g} > {limit:g}" for k, limit in DIVERGED.items()
                  if k in values and abs(values[k]) > limit and (k != "disc_loss" or self.use_style)]
        if absurd:
            raise TrainingError(f"training diverged ({', '.join(absurd)}; lower ppo.learning_rate or use "
                                f"ppo.schedule = \"adaptive\")", self.iteration, self.last_checkpoint)

    def _non_finite_parameters(self) -> list[str]:
        bad = []
        for name, module in (("actor-critic", self.actor_critic), ("discriminator", self.amp.discriminator)):
            if any(not torch.isfinite(p).all() for p in module.parameters()):
                bad.append(f"{name} parameters")
        return bad

    # ------------------------------------------------------------------ checkpoints
    def checkpoint_payload(self) -> dict[str, Any]:
        rb = self.amp.replay_buffer
        return {
            "format": "trainer.checkpoint",
            "version": 1,
            "world_size": self.parallel.world_size,  # processes of the run that wrote it (rank 0's local state)
            "iteration": self.iteration,
            "wall_s": self.wall_s,
            "robot": self.robot.name,
            "dataset": self.dataset_path,
            "dataset_name": self.ds.name,
            "skill_names": list(self.ds.skill_names),
            "config": self.cfg.to_dict(),
            "obs_dim": self.env.obs_dim,
            "value_obs_dim": self.env.value_obs_dim,
            "action_dim": self.env.num_actions,
            "ppo": self.ppo.state_dict(),
            "amp": self.amp.state_dict(),
            "replay": {"features": rb.features[: rb.size].cpu().clone(),
                       "condition": None if rb.condition is None else rb.condition[: rb.size].cpu().clone(),
                       "ptr": rb.ptr, "size": rb.size},
            "env": self.env.get_state(),
            "obs": None if self.obs is None else (self.obs.cpu(), self.value_obs.cpu()),
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": self._cuda_rng_state(),
            "ref_rng": self.ref_loader.rng.bit_generator.state,
            "episode_lengths": list(self.episode_lengths),
            "episode_returns": list(self.episode_returns),
        }

    def load_payload(self, ck: dict[str, Any]) -> None:
        """Continue from a checkpoint (written by rank 0 of a run with any number of processes).

        Every rank restores the shared state: iteration, networks with their
        normalisers, optimisers, learning rate, and the replay buffer. Rank 0
        (and a single process) also restores its local state: simulations,
        observations, episode statistics and every random generator, so a
        resumed run equals the uninterrupted one. Ranks > 0 have no local
        state in the checkpoint: their environments start new episodes (the
        environment's generator continues from its start-of-run seed), torch's
        and the dataset loaders' generators are reseeded from (seed, rank,
        iteration).
        """
        self._load_shared(ck)
        if not self.parallel.is_main:
            self._reseed(distributed.resume_seed(self.cfg.train.seed, self.parallel.rank, self.iteration))
            return
        self.env.set_state_dict(ck["env"])
        if ck["obs"] is not None:
            self.obs, self.value_obs = (x.to(self.device) for x in ck["obs"])
        torch.set_rng_state(ck["torch_rng"])
        if ck.get("cuda_rng") is not None and torch.cuda.is_available():
            if self.parallel.enabled:  # rank 0 touches only its own GPU (cuda:0)
                if self.device.type == "cuda":
                    torch.cuda.set_rng_state(ck["cuda_rng"][0], self.device)
            else:
                torch.cuda.set_rng_state_all(ck["cuda_rng"])
        self.ref_loader.rng.bit_generator.state = ck["ref_rng"]
        self.episode_lengths.extend(ck["episode_lengths"])
        self.episode_returns.extend(ck["episode_returns"])

    def init_from(self, ck: dict[str, Any], fresh_discriminator: bool = False) -> None:
        """Start this run from another run's checkpoint (``trainer fit --init``, a fine-tune).

        Taken over: the networks with their normalisers, the optimisers and the learning rate, the replay buffer
        when the file has one (``resume.pt``), the iteration count and the wall time, so that the curves and
        ``train.iterations`` (a total) continue from it (``train.max_wall_s`` limits each process). Not taken over: the
        configuration (this run's own: reward terms and weights may differ from the checkpoint's, network sizes
        may not), the simulations and the random generators (new episodes from this run's seed).
        ``fresh_discriminator`` (``--fresh-discriminator``): take over the policy and value side only; the
        discriminator, its input normaliser, optimiser and replay buffer start new, so the dataset may have
        another AMP window (``history``) or feature layout than the checkpoint's.
        """
        restart = self.cfg.amp.restart_iteration
        if 0 < restart < int(ck["iteration"]):
            raise ConfigError(f"amp.restart_iteration {restart} is before the checkpoint's iteration {ck['iteration']}: "
                              "the discriminator restart would never happen")
        try:
            self._load_shared(ck, discriminator=not fresh_discriminator)
        except RuntimeError as e:  # load_state_dict: other layer sizes
            first = str(e).strip().splitlines()[0] if str(e).strip() else e.__class__.__name__
            hint = "" if fresh_discriminator else "; another dataset window or layout: --fresh-discriminator"
            raise MotionkitError(f"checkpoint networks do not fit this config ({first}{hint})") from None

    def _load_shared(self, ck: dict[str, Any], discriminator: bool = True) -> None:
        """Checks a checkpoint against this run and loads what every rank shares: iteration, wall time, networks
        with normalisers, optimisers, learning rate and (when present) the replay buffer; the discriminator
        side (its networks, normaliser, optimiser and the replay buffer) only with ``discriminator``."""
        if ck.get("format") != "trainer.checkpoint":
            raise MotionkitError("not a trainer checkpoint")
        if ck["robot"] != self.robot.name:
            raise MotionkitError(f"checkpoint is of robot {ck['robot']}, not {self.robot.name}")
        if (ck["obs_dim"], ck["value_obs_dim"], ck["action_dim"]) != (self.env.obs_dim, self.env.value_obs_dim,
                                                                       self.env.num_actions):
            raise MotionkitError("checkpoint observation/action sizes do not match this environment")
        self.iteration = int(ck["iteration"])
        self.wall_s = float(ck["wall_s"])
        self.ppo.load_state_dict(ck["ppo"])
        if not discriminator:
            return
        self.amp.load_state_dict(ck["amp"])
        rb, r = self.amp.replay_buffer, ck.get("replay")
        if r is not None:  # None in the policy-sized files (checkpoints/, latest.pt); resume.pt has it
            n = int(r["size"])
            rb.features[:n] = r["features"].to(rb.device)
            if rb.condition is not None and r["condition"] is not None:
                rb.condition[:n] = r["condition"].to(rb.device)
            rb.ptr, rb.size = int(r["ptr"]), n

    def _reseed(self, seed: int) -> None:
        """New torch, reference-window and RSI-state streams from one seed (the offsets used at the start)."""
        torch.manual_seed(seed)
        for loader, offset in ((self.ref_loader, 1), (self.rsi_loader, 2)):
            loader.rng.bit_generator.state = np.random.default_rng(seed + offset).bit_generator.state

    def _cuda_rng_state(self) -> list[torch.Tensor] | None:
        """CUDA generator states: every device's in one process, only its own GPU's in a data-parallel rank."""
        if not torch.cuda.is_available():
            return None
        if self.parallel.enabled:  # get_rng_state_all would open a CUDA context on every GPU of the node
            return [torch.cuda.get_rng_state(self.device)] if self.device.type == "cuda" else None
        return torch.cuda.get_rng_state_all()

    def save_checkpoint(self) -> Path | None:
        if self.out_dir is None:
            return None
        self.last_checkpoint = checkpoint.save(self.out_dir, self.iteration, self.checkpoint_payload(),
                                               keep=self.cfg.train.keep_checkpoints)
        return self.last_checkpoint

    # ------------------------------------------------------------------ logging
    def _open_logs(self) -> None:
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._truncate_log()  # a fresh start keeps no line of a dead run's log; a resumed one none after its checkpoint
        with atomic_output(self.out_dir / "config.toml", force=True) as tmp:
            tmp.write_text(self.cfg.to_toml())
        from tensorboardX import SummaryWriter  # writes TensorBoard event files without TensorBoard itself

        # purge_step: a resumed run drops events logged after its checkpoint's iteration
        # the suffix keeps a resumed run's file apart from the first one's (names carry whole seconds only)
        self._tb = SummaryWriter(str(self.out_dir / "tb"), purge_step=self.iteration or None,
                                 filename_suffix=f".start{self.iteration}.pid{os.getpid()}")

    def _write_log(self, stats: IterationStats) -> None:
        if self.out_dir is None:
            return
        rec = {"iteration": stats.iteration, "wall_s": round(stats.wall_s, 3),
               "samples": (stats.iteration + 1) * self.env.num_envs * self.cfg.ppo.num_steps_per_env
               * self.parallel.world_size,
               "samples_per_s": round(stats.samples_per_s, 1),
               **{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in stats.values.items()}}
        with open(self.out_dir / "log.jsonl", "a") as f:
            f.write(json.dumps(rec) + "\n")
        if self._tb is not None:
            for k, v in stats.values.items():
                if isinstance(v, float) and math.isfinite(v):
                    self._tb.add_scalar(k, v, stats.iteration)
            self._tb.add_scalar("samples_per_s", stats.samples_per_s, stats.iteration)

    def _truncate_log(self) -> None:
        """On resume, drop log lines of iterations after the checkpoint (they will be redone)."""
        if self.out_dir is None:
            return
        p = self.out_dir / "log.jsonl"
        if not p.is_file():
            return
        lines = p.read_text().splitlines()
        keep = []
        for ln in lines:
            try:
                if ln.strip() and int(json.loads(ln)["iteration"]) < self.iteration:
                    keep.append(ln)
            except (ValueError, KeyError, TypeError):  # a line cut by a kill mid-write
                continue
        if keep != lines:
            with atomic_output(p, force=True) as tmp:
                tmp.write_text("".join(ln + "\n" for ln in keep))

    # ------------------------------------------------------------------ loop
    def run(self, on_iteration: Callable[[IterationStats], None] | None = None) -> list[IterationStats]:
        """Train until ``train.iterations`` (total, counting resumed ones) or ``max_wall_s``.

        Data-parallel: starts from rank 0's parameters and normaliser statistics
        (broadcast), stops on every rank when one runs out of time, and every
        rank learns the path of the checkpoint rank 0 wrote (for error messages).
        """
        t_cfg = self.cfg.train
        for module in (self.actor_critic, self.amp.discriminator, self.amp.normalizer):
            if module is not None:
                distributed.broadcast_module(module, self.parallel)
        self._open_logs()
        history: list[IterationStats] = []
        start_wall = time.perf_counter()
        try:
            while self.iteration < t_cfg.iterations:
                if self.cfg.amp.restart_iteration and self.iteration == self.cfg.amp.restart_iteration:
                    self.restart_discriminator()
                try:
                    stats = self.train_iteration()
                except PhysicsError as e:
                    raise TrainingError(f"physics diverged: {e}", self.iteration, self.last_checkpoint) from None
                except (ValueError, RuntimeError) as e:
                    bad = self._non_finite_parameters()
                    if not bad and "invalid values" not in str(e):
                        raise
                    what = f"non-finite {', '.join(bad)}" if bad else "non-finite network output"
                    raise TrainingError(f"{what} ({str(e).splitlines()[0][:120]})", self.iteration,
                                        self.last_checkpoint) from None
                history.append(stats)
                self._write_log(stats)
                if on_iteration is not None:
                    on_iteration(stats)
                out_of_time = t_cfg.max_wall_s > 0 and distributed.any_rank(
                    time.perf_counter() - start_wall >= t_cfg.max_wall_s, self.parallel)
                if self.iteration % t_cfg.checkpoint_every == 0 or self.iteration >= t_cfg.iterations or out_of_time:
                    self.last_checkpoint = distributed.broadcast_object(self.save_checkpoint(), self.parallel)
                if out_of_time:
                    self.log(f"stopping after {t_cfg.max_wall_s:g} s (train.max_wall_s)")
                    break
        finally:
            if self._tb is not None:
                self._tb.close()
        return history


def resume_config(stored: dict[str, Any], overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """A run's stored config with ``--set`` overrides; only keys in RESUMABLE_CHANGES may change value."""
    from trainer.config import apply_dict, leaves, override_dict, parse_override, validate

    cfg = TrainConfig.from_dict(stored, "checkpoint")
    for text in overrides:
        section, key, value = parse_override(text)
        probe = TrainConfig.from_dict(cfg.to_dict(), "checkpoint")
        apply_dict(probe, override_dict(section, key, value), f"--set {text}")
        before = dict(leaves("", cfg.to_dict()))
        for name, new in leaves("", probe.to_dict()):
            old = before[name]
            sec, _, rest = name[1:].partition(".")
            if new != old and (sec, rest) not in RESUMABLE_CHANGES:
                raise ConfigError(f"--resume: {name[1:]} cannot change in a resumed run (the run has {old!r}, "
                                  f"asked {new!r}); start a new run with another --out")
        cfg = probe
    validate(cfg)
    return cfg


# --------------------------------------------------------------------------- policy check


@torch.no_grad()
def rollout_stats(
    checkpoint_path: str | Path,
    dataset: str | Path,
    *,
    num_envs: int = 16,
    steps: int = 600,
    deterministic: bool = True,
    seed: int = 123,
    rsi_prob: float = 0.0,
    rrd: str | Path | None = None,
    png: str | Path | None = None,
    png_every: int = 10,
    force: bool = False,
    skill: str | None = None,
) -> dict[str, Any]:
    """Run a checkpoint's policy (mean action by default) for ``steps`` control steps; summary per skill.

    ``skill``: every episode runs this skill (default: skills drawn at random at each reset, as in training).

    Returns ``{"skills": {name: {...}}, "all": {...}}`` with ``episodes`` (finished),
    ``mean_episode_length`` (finished episodes, plus the running ones at their
    current length), ``fall_rate`` (terminated episodes / all episodes, the ones
    still running at the end included; NaN for a skill no env drew),
    ``vx``/``vx_target`` (mean heading-frame forward velocity and target over all
    steps of envs alive), ``task_reward``, ``style_reward`` (per step).
    With ``rrd`` the first environment's trajectory (``steps + 1`` frames, the
    reset state first) is written there as a rerun recording (:mod:`trainer.evaluation.record`).
    """
    ck = checkpoint.load(checkpoint_path)
    tr = _checked_trainer(ck, dataset, num_envs=num_envs, rsi_prob=rsi_prob, seed=seed)
    env, ac = tr.env, tr.actor_critic
    if skill is not None:
        names = list(ck["skill_names"])
        if skill not in names:
            raise MotionkitError(f"unknown skill {skill!r} (the policy's skills: {', '.join(names)})", checkpoint_path)
        env.restrict_skills([names.index(skill)])
    env.reset()
    recorder = None
    if rrd is not None or png is not None:
        from trainer.evaluation.record import RolloutRecorder

        for out in (rrd, png):
            if out is not None and Path(out).exists() and not force:
                raise MotionkitError("output exists; use --force to overwrite", out)
        recorder = RolloutRecorder(env, 0)
        recorder.sample()
    names = tr.ds.skill_names
    acc = {s: {"episodes": 0, "falls": 0, "running": 0, "lengths": [], "vx": [], "vx_target": [], "task": [],
               "style": []} for s in range(len(names))}
    _run_policy_check(tr, acc, steps, deterministic, recorder)
    total = {k: sum((acc[s][k] for s in acc), [] if isinstance(acc[0][k], list) else 0) for k in acc[0]}
    out = {"iteration": ck["iteration"], "skills": {names[s]: _check_summary(acc[s]) for s in acc},
           "all": _check_summary(total)}
    if recorder is not None and rrd is not None:
        out["rrd"] = str(recorder.write(rrd, force=force))
        out["rrd_frames"] = recorder.num_frames
    if recorder is not None and png is not None:
        out["png"] = str(recorder.write_png(png, every=png_every, force=force,
                                            title=f"{env.robot.name}, iteration {ck['iteration']}, env 0"))
    return out


def _checked_trainer(ck: dict[str, Any], dataset: str | Path, *, num_envs: int, rsi_prob: float,
                     seed: int) -> Trainer:
    """An in-memory Trainer of the checkpoint's configuration (its env, reward table and discriminator), on the
    CPU, with the checkpoint's networks."""
    cfg = TrainConfig.from_dict(ck["config"], "checkpoint")
    cfg.env.num_envs = num_envs
    cfg.env.rsi_prob = rsi_prob
    cfg.train.seed = seed
    cfg.train.device = "cpu"
    tr = Trainer(cfg, dataset, ck["robot"])
    tr.ppo.load_state_dict(ck["ppo"])
    tr.amp.load_state_dict(ck["amp"])
    return tr


def _run_policy_check(tr: Trainer, acc: dict[int, dict[str, Any]], steps: int, deterministic: bool,
                      recorder: Any) -> None:
    """``steps`` control steps of the policy; per skill (of each step's command) the velocities, targets,
    task and style rewards of every step, and the finished and (at the end) running episodes into ``acc``."""
    env, ac = tr.env, tr.actor_critic
    act = ac.act_inference if deterministic else (lambda obs: ac.distribution(obs).sample())
    commands = []  # the command of each step, read before it

    def command(t: int) -> None:
        commands.append(env.command())

    for st in policy_steps(env, act, steps, command=command):
        skill, target = commands.pop()
        vt, info = target[:, 0], st.info
        if recorder is not None:
            recorder.sample()
        task = tr.reward.task(info)
        feats, cond = tr._split(info["amp_obs"])
        style = tr.amp.style_reward(feats, cond).numpy()
        vx = info["base_velocity"][:, 0]
        for s in acc:
            m = skill == s
            acc[s]["vx"] += vx.numpy()[m].tolist()
            acc[s]["vx_target"] += vt[m].tolist()
            acc[s]["task"] += task.numpy()[m].tolist()
            acc[s]["style"] += style[m].tolist()
        for length, s, to in zip(info["episode_length"], info["episode_skill"], info["episode_timeout"]):
            acc[int(s)]["episodes"] += 1
            acc[int(s)]["falls"] += int(not to)
            acc[int(s)]["lengths"].append(int(length))
    skill, _ = env.command()
    for i in range(env.num_envs):  # running episodes count with their current length, and as not fallen
        acc[int(skill[i])]["lengths"].append(int(env.episode_step[i]))
        acc[int(skill[i])]["running"] += 1


def _check_summary(d: dict[str, Any]) -> dict[str, float]:
    """One skill's (or all skills') policy-check numbers from its accumulated lists and counts."""
    n_ep = d["episodes"] + 0
    return {
        "episodes": n_ep,
        "mean_episode_length": float(np.mean(d["lengths"])) if d["lengths"] else float("nan"),
        # falls among all episodes, the ones still running at the end included: finished episodes alone
        # are mostly falls when the rollout is shorter than an episode (time-outs come only at its end)
        "fall_rate": d["falls"] / (n_ep + d["running"]) if n_ep + d["running"] else float("nan"),
        "running": d["running"],
        "vx": float(np.mean(d["vx"])) if d["vx"] else float("nan"),
        "vx_target": float(np.mean(d["vx_target"])) if d["vx_target"] else float("nan"),
        "task_reward": float(np.mean(d["task"])) if d["task"] else float("nan"),
        "style_reward": float(np.mean(d["style"])) if d["style"] else float("nan"),
    }

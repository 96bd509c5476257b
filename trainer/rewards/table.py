"""The reward of a training step, from the configuration's ``[reward]`` table and the environment's measurements.

Per control step (the measurements are :meth:`trainer.env.LocomotionEnv.step`'s ``info``)::

    r = w_task r_task + sum_k w_k exp(-rho_k e_k^track) + w_alive - w_energy P / (m g)
        + sum_k w_k exp(-rho_k e_k^reg) + w_air sum_feet (t_air - target) [at touchdowns]

and, once the rollout is complete, ``+ w_style r_style`` (the discriminator scores the whole rollout in one
batch). The groups are summed in that order; a group of weight 0 is left out. :meth:`RewardTable.step` returns
the reward and its breakdown, ``{group: (N,) tensor}``, which the training loop stores and logs generically
(:meth:`RewardTable.log_values`): ``<group>_reward`` is the group's mean contribution, except ``task_reward``
and ``style_reward``, the paper's r_task and r_style before their weights; each active term of the tracking
and regularisation groups is also logged on its own, ``<group>.<term>_reward`` (its weighted contribution;
the group's value is their sum).
"""

from __future__ import annotations

from typing import Any

import torch

from trainer.rewards.kernels import air_time_excess, exp_kernel, task_reward
from trainer.rewards.terms import RewardConfig, exp_terms

# the groups of the breakdown, in summation order ("task" is logged unweighted, so always present)
LOGGED = ("task", "tracking", "energy", "regularization", "air_time")


class RewardTable:
    """Weights and kernels of one configuration's reward.

    ``robot_weight``: m g (N) of the robot (normalises the energy term). ``air_time_target``: per skill id,
    the swing duration (s) the air-time term asks for (needed when ``air_time.weight > 0``).
    """

    def __init__(self, cfg: RewardConfig, robot_weight: float, air_time_target: torch.Tensor | None = None):
        self.cfg = cfg
        self.iteration = 0  # the training iteration (the trainer sets it): terms with a start_iteration wait for it
        self.robot_weight = float(robot_weight)
        self.air_time_target = air_time_target
        if cfg.air_time.weight and air_time_target is None:
            raise ValueError("reward.air_time needs the per-skill air-time targets")
        self.tracking = [(k, t.weight, t.scale) for k, t in exp_terms(cfg.tracking) if t.weight]
        self.regularization = [(k, t.weight, t.scale) for k, t in exp_terms(cfg.regularization) if t.weight]
        self.groups = [g for g in LOGGED if g == "task" or self._on(g)]
        # the breakdown's keys: the groups, then each active tracking / regularisation term ("group.term")
        self.keys = self.groups + [f"tracking.{k}" for k, _, _ in self.tracking] \
            + [f"regularization.{k}" for k, _, _ in self.regularization]

    def _on(self, group: str) -> bool:
        c = self.cfg
        return {"task": c.task.weight != 0, "tracking": bool(self.tracking), "energy": True,
                "regularization": True, "air_time": True}[group]

    # ------------------------------------------------------------------ per step
    def task(self, info: dict[str, Any]) -> torch.Tensor:
        """r_task ``(N,)`` float32 (computed in the measurements' precision, then rounded)."""
        contact = info["feet_contact"] if self.cfg.task.requires_contact else None
        return task_reward(info["velocity_error"], contact).float()

    def step(self, info: dict[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``(reward (N,), breakdown)`` of one control step, without the style term."""
        c = self.cfg
        r_task = self.task(info)
        terms: dict[str, torch.Tensor] = {}
        parts = {"task": r_task,
                 "tracking": self._exp_sum(info.get("tracking"), self.tracking, r_task, "tracking", terms),
                 "energy": -c.energy.weight * info["power"] / self.robot_weight,
                 "regularization": self._exp_sum(info["regularization"], self.regularization, r_task,
                                                 "regularization", terms),
                 "air_time": self._air_time(info, r_task)}
        total = None
        for name, value in (("task", c.task.weight * r_task if c.task.weight else None),
                            ("tracking", parts["tracking"] if self.tracking else None),
                            ("alive", c.alive.weight), ("energy", parts["energy"]),
                            ("regularization", parts["regularization"]), ("air_time", parts["air_time"])):
            if value is None or (name == "alive" and total is None and not value):
                continue
            total = value if total is None else total + value
        if total is None or not isinstance(total, torch.Tensor):
            total = torch.zeros_like(r_task) + (total or 0.0)
        return total, {**{g: parts[g] for g in self.groups}, **terms}

    def _exp_sum(self, errors: dict[str, torch.Tensor] | None, terms, like: torch.Tensor, group: str,
                 each: dict[str, torch.Tensor]) -> torch.Tensor:
        """sum_k w_k exp(-rho_k e_k) over ``terms``; each weighted term also goes into ``each["group.k"]``."""
        out = torch.zeros_like(like)
        for k, w, rho in terms:
            each[f"{group}.{k}"] = term = w * exp_kernel(errors[k], rho)
            out = out + term
        return out

    def _air_time(self, info: dict[str, Any], like: torch.Tensor) -> torch.Tensor:
        w = self.cfg.air_time.weight
        if not w or self.iteration < self.cfg.air_time.start_iteration:
            return torch.zeros_like(like)
        target = self.air_time_target[info["skill"]].unsqueeze(-1)
        return w * air_time_excess(info["air_time_at_touchdown"], target)

    # ------------------------------------------------------------------ rollout
    def add_style(self, rewards: torch.Tensor, style: torch.Tensor) -> None:
        """``rewards += w_style r_style`` (in place; the rollout's rewards once the discriminator scored it)."""
        rewards += self.cfg.style.weight * style

    def log_values(self, breakdown: dict[str, torch.Tensor], style: torch.Tensor | None,
                   style_used: torch.Tensor | None) -> dict[str, float]:
        """Means of a rollout's breakdown (``{group: (T, N)}``) and of its total reward."""
        c = self.cfg
        means = {g: v.mean() for g, v in breakdown.items()}
        out = {f"{g}_reward": float(m) for g, m in means.items()}
        out["style_reward"] = float(style.mean()) if style is not None else float("nan")
        total = None
        for name, value in (("task", c.task.weight * means["task"] if c.task.weight else None),
                            ("tracking", means.get("tracking")), ("alive", c.alive.weight),
                            ("energy", means["energy"]), ("regularization", means["regularization"]),
                            ("air_time", means["air_time"]),
                            ("style", c.style.weight * style_used.mean() if style_used is not None else None)):
            if value is None:
                continue
            total = value if total is None else total + value
        out["reward"] = float(total)
        return out

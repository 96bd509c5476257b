"""Reward kernels of Piseno et al. (Eqs. 2, 6-8) and the baselines: one small function per term's shape.

Every kernel maps raw measurements of the environment (:meth:`trainer.env.LocomotionEnv.step`'s ``info``)
to a per-environment value; the weights live in the reward table (:mod:`trainer.rewards.table`).

* style (Eq. 2): ``r_style = max(1 - 0.25 (d - 1)^2, 0)`` with ``d`` the least-squares discriminator output
  (reference target +1, policy target -1): 1 at d = 1, 0 at d <= -1 or d >= 3.
* task (Eq. 6): ``r_vel = max(1 - ||v* - v||_2, 0)`` of the velocity error ``||v* - v||`` (target and base
  xy velocity in the heading frame); Cassie (Eq. 7): only while at least one foot is on the ground.
* energy (EC baseline, Fu et al. 2021): the mechanical power ``P = sum_j |tau_j qdot_j|`` (W; the energy
  metric's power, SPEC 8) over the robot's weight ``m g``: ``-P / (m g)`` (m/s), one weight for any robot.
* exponential kernel ``exp(-rho e)`` of a squared error ``e``: the MT tracking terms (SPEC 7; Piseno et
  al. IV-A after their ref. [29]) and the regularisation extras (SPEC 4).
* contact forces (MT): ``e_f = sum_feet (F_z / (m g) - s*)^2`` with ``s*`` the reference frame's support
  share of that foot (:func:`support_share`: 1 for the only stance foot, 1/2 each in double support, 0 in
  swing or flight). 0 when the robot's weight rests on the reference's stance feet, shared equally.
* feet air time: ``sum_feet (t_air - target)`` at each touchdown (0 between touchdowns).

Kernels take numpy arrays or torch tensors unless they say otherwise.
"""

from __future__ import annotations

import numpy as np
import torch


def style_reward(d: torch.Tensor) -> torch.Tensor:
    """max(1 - 0.25 (d - 1)^2, 0), elementwise."""
    return (1.0 - 0.25 * (d - 1.0).square()).clamp(min=0.0)


def task_reward(velocity_error, any_foot_contact=None):
    """max(1 - ||v* - v||, 0) of the velocity error ``(...)``; times ``any_foot_contact`` (bool) if given (Eq. 7)."""
    r = (1.0 - velocity_error).clip(0.0, None) if isinstance(velocity_error, np.ndarray) \
        else (1.0 - velocity_error).clamp(min=0.0)
    return r if any_foot_contact is None else r * any_foot_contact


def mechanical_power(torque, qvel):
    """sum_j |tau_j qdot_j| over the last dimension (W) ``(..., A) -> (...)``."""
    return abs(torque * qvel).sum(-1)


def exp_kernel(error: torch.Tensor, scale: float) -> torch.Tensor:
    """exp(-rho e) of a squared error ``e``."""
    return torch.exp(-scale * error)


def air_time_excess(air_at_touchdown: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """sum_feet (t_air - target) over the feet that touch down at this step ``(N, F) -> (N,)`` (``target``
    ``(N, 1)``; ``air_at_touchdown`` is 0 for a foot that does not touch down)."""
    return ((air_at_touchdown - target) * (air_at_touchdown > 0)).sum(-1)


def support_share(contact):
    """Share of the robot's weight each foot carries in a reference frame: ``contact / max(#contacts, 1)``.

    ``contact`` ``(..., F)`` bool (feet in contact) -> ``(..., F)`` float: 1 for a single stance foot, 1/F each
    when all touch, 0 for a swing foot and in flight (numpy)."""
    c = np.asarray(contact, dtype=float)
    return c / np.maximum(c.sum(-1, keepdims=True), 1.0)


def contact_force_error(force_over_weight, share):
    """MT contact term error ``sum_feet (F_z / (m g) - share)^2`` over the last dimension (numpy or torch)."""
    return ((force_over_weight - share) ** 2).sum(-1)

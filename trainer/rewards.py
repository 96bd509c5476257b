"""Rewards of Piseno et al. (Eqs. 2, 6-8), on batched torch tensors.

* style (Eq. 2): ``r_style = max(1 - 0.25 (d - 1)^2, 0)`` with ``d`` the
  least-squares discriminator output (reference target +1, policy target -1):
  1 at d = 1, 0 at d <= -1 or d >= 3.
* task (Eq. 6): ``r_vel = max(1 - ||v* - v||_2, 0)`` with ``v*`` the target and
  ``v`` the base xy velocity, both in the robot's local frame.
* Cassie (Eq. 7): ``r_task = r_vel`` only while at least one foot is on the ground.
* total (Eq. 8): ``r = w_style r_style + w_task r_task`` with 2 and 1 in the paper.
* energy (EC baseline, Fu et al. 2021, "Minimizing energy consumption leads to
  the emergence of gaits in legged robots"): the mechanical power
  ``P = sum_j |tau_j qdot_j|`` (W; the same power as the energy metric, SPEC 8),
  normalised by the robot's weight ``m g`` (N) so that one weight fits robots
  of any size (``P / (m g)`` is in m/s; divided by the speed it is the cost of
  transport): ``r_energy = -w_energy P / (m g)``. The full EC reward is
  ``r = w_task r_task + alive_bonus - w_energy P / (m g)`` (no style term).
* tracking (MT baseline, SPEC 7; Piseno et al. IV-A after their ref. [29]):
  ``r = sum_k w_k exp(-rho_k e_k)`` with ``e_k`` the squared errors of
  :func:`trainer.env.LocomotionEnv.tracking_errors`, the paper's terms in its
  order: lower/upper-body joint positions, joint velocities, global (root xy)
  position against the reference root trajectory anchored at the episode's
  start, base velocity vs target, yaw-free root orientation, root angular
  velocity (all vs the phase-indexed reference frame), torque magnitude, and
  foot contact forces (:func:`contact_force_error`).
* contact forces (MT): ``e_f = sum_feet (F_z / (m g) - s*)^2`` with ``F_z`` the
  vertical ground contact force on the foot and ``s*`` the reference frame's
  support share of that foot (:func:`support_share`: 1 for the only stance
  foot, 1/2 each in double support, 0 in swing or flight). 0 when the robot's
  weight rests on the reference's stance feet, shared equally; 2 when it rests
  entirely on the wrong foot.
"""

from __future__ import annotations

import numpy as np
import torch


def style_reward(d: torch.Tensor) -> torch.Tensor:
    """max(1 - 0.25 (d - 1)^2, 0), elementwise."""
    return (1.0 - 0.25 * (d - 1.0).square()).clamp(min=0.0)


def task_reward(v_target_xy: torch.Tensor, v_xy: torch.Tensor) -> torch.Tensor:
    """max(1 - ||v* - v||_2, 0) over the last dimension: ``(..., 2) -> (...)``."""
    return (1.0 - torch.linalg.vector_norm(v_target_xy - v_xy, dim=-1)).clamp(min=0.0)


def contact_gated_task_reward(task: torch.Tensor, any_foot_contact: torch.Tensor) -> torch.Tensor:
    """Eq. 7: zero task reward while both feet are off the ground (Cassie's anti-hopping term)."""
    return task * any_foot_contact.to(task.dtype)


def total_reward(style: torch.Tensor, task: torch.Tensor, w_style: float = 2.0, w_task: float = 1.0) -> torch.Tensor:
    """w_style r_style + w_task r_task (paper: 2 and 1)."""
    return w_style * style + w_task * task


def mechanical_power(torque, qvel):
    """sum_j |tau_j qdot_j| over the last dimension (W); numpy arrays or torch tensors ``(..., A) -> (...)``."""
    return abs(torque * qvel).sum(-1)


def energy_reward(torque, qvel, weight_n: float, w_energy: float):
    """-w_energy sum_j |tau_j qdot_j| / (m g): the EC energy term (``weight_n`` = m g in N)."""
    return -w_energy * mechanical_power(torque, qvel) / weight_n


def exp_terms_reward(errors: dict, weights, scales, terms) -> torch.Tensor:
    """sum_k w_k exp(-rho_k e_k) over ``terms`` (names of ``errors``, squared errors ``(...)``); terms of
    weight 0 are skipped. The MT tracking reward and the regularisation extras both have this form."""
    out = torch.zeros_like(errors[terms[0]])
    for k, w, rho in zip(terms, weights, scales):
        if w:
            out = out + w * torch.exp(-rho * errors[k])
    return out


def tracking_reward(errors: dict, weights, scales, terms) -> torch.Tensor:
    """MT: sum_k w_k exp(-rho_k e_k) over ``terms`` (names of ``errors``, squared errors ``(...)``)."""
    return exp_terms_reward(errors, weights, scales, terms)


def support_share(contact):
    """Share of the robot's weight each foot carries in a reference frame: ``contact / max(#contacts, 1)``.

    ``contact`` ``(..., F)`` bool (feet in contact) -> ``(..., F)`` float: 1 for a single stance foot, 1/F each
    when all touch, 0 for a swing foot and in flight (numpy)."""
    c = np.asarray(contact, dtype=float)
    return c / np.maximum(c.sum(-1, keepdims=True), 1.0)


def contact_force_error(force_over_weight, share):
    """MT contact term error ``sum_feet (F_z / (m g) - share)^2`` over the last dimension (numpy or torch)."""
    return ((force_over_weight - share) ** 2).sum(-1)

"""Domain randomization (SPEC 6; Table I of the paper): per-simulation model parameters drawn at every reset,
pushes, a per-episode action delay and observation noise. Ranges are ``[domain_rand]``
(:class:`trainer.config.DomainRandConfig`), uniform ``[lo, hi]``; every draw comes from the environment's
generator, in the backend's namespace."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from motionkit import array_ops as X
from trainer.config import DomainRandConfig


class DomainRandomizer:
    """The randomized model fields of a physics backend and the draws of one environment.

    ``asarray``: host array -> backend array; ``robot_bodies``: the robot's body ids (masses scaled);
    ``root_body``: the body that gets the added mass.
    """

    FIELDS = ("_mass", "_inertia", "_friction", "_frictionloss", "_armature")  # checkpoint names

    def __init__(self, cfg: DomainRandConfig, model: mujoco.MjModel, physics: Any, asarray: Any, *,
                 robot_bodies: Any, root_body: int, timestep: float, control_dt: float) -> None:
        self.cfg, self.model, self.physics = cfg, model, physics
        self.xp = physics.xp
        self.root_body, self.timestep, self.control_dt = root_body, timestep, control_dt
        m = model
        self._mass0 = asarray(m.body_mass.copy())
        self._inertia0 = asarray(m.body_inertia.copy())
        self._friction0 = asarray(m.geom_friction.copy())
        self._frictionloss0 = asarray(m.dof_frictionloss.copy())
        self._armature0 = asarray(m.dof_armature.copy())
        self._robot_bodies = asarray(robot_bodies)
        self._mass = physics.model_field("body_mass")
        self._inertia = physics.model_field("body_inertia")
        self._friction = physics.model_field("geom_friction")
        self._frictionloss = physics.model_field("dof_frictionloss")
        self._armature = physics.model_field("dof_armature")
        self.max_delay = int(math.floor(cfg.action_delay_s[1] / timestep + 1e-9))  # physics steps

    def randomize_model(self, ids: Any, rng: Any) -> None:
        """New masses, inertias, friction, joint friction loss and armature for simulations ``ids``."""
        xp, d, n = self.xp, self.cfg, len(ids)
        bodies = self._robot_bodies
        scale = xp.ones((n, self.model.nbody), dtype=self._mass0.dtype, device=self.physics.device)
        scale[:, bodies] = rng.uniform(*d.link_mass_scale, (n, len(bodies)))
        mass = self._mass0[None] * scale
        mass[:, self.root_body] = xp.clip(mass[:, self.root_body] + rng.uniform(*d.root_mass_add, n),
                                          0.1 * float(self._mass0[self.root_body]), None)
        ratio = xp.where(self._mass0[None] > 0, mass / xp.clip(self._mass0[None], 1e-12, None), 1.0)
        self._mass[ids] = mass
        self._inertia[ids] = self._inertia0[None] * ratio[:, :, None]
        fr = xp.tile(self._friction0[None], (n, 1, 1))
        fr[:, :, 0] = rng.uniform(*d.floor_friction, (n, 1))
        self._friction[ids] = fr
        self._frictionloss[ids] = self._frictionloss0[None] * rng.uniform(*d.frictionloss_scale, (n, self.model.nv))
        self._armature[ids] = self._armature0[None] * rng.uniform(*d.armature_scale, (n, self.model.nv))
        self.physics.set_const(ids)

    def push_interval(self, n: int, rng: Any) -> Any:
        """Control steps until the next push of ``n`` envs."""
        xp = self.xp
        lo, hi = self.cfg.push_interval_s
        return xp.astype(xp.clip(xp.round(rng.uniform(lo, hi, n) / self.control_dt), 1, None), xp.int64)

    def push_velocity(self, n: int, rng: Any) -> Any:
        """``(n, 2)`` m/s added to the root's x and y velocity."""
        return rng.uniform(*self.cfg.push_velocity, (n, 2))

    def action_delay(self, n: int, rng: Any) -> Any:
        """Per-episode PD target delay of ``n`` envs, in whole physics steps."""
        xp = self.xp
        lo, hi = self.cfg.action_delay_s
        delay = xp.astype(xp.floor(rng.uniform(lo, hi, n) / self.timestep + 1e-9), xp.int64)
        return xp.clip(delay, 0, self.max_delay)

    def noisy(self, q: Any, qd: Any, ori: Any, rng: Any) -> tuple[Any, Any, Any]:
        """Sensor noise on the policy's joint positions, velocities and orientation (renormalised)."""
        d, n = self.cfg, q.shape[0]
        q = q + rng.uniform(-d.noise_joint_pos, d.noise_joint_pos, tuple(q.shape))
        qd = qd + rng.uniform(-d.noise_joint_vel, d.noise_joint_vel, tuple(qd.shape))
        ori = ori + rng.uniform(-d.noise_orientation, d.noise_orientation, (n, ori.shape[1]))
        return q, qd, X.normalize(ori)

    def state(self) -> dict[str, Any]:
        """The per-simulation fields (checkpoints)."""
        return {k: (lambda a: a.copy() if isinstance(a, np.ndarray) else a.clone())(getattr(self, k))
                for k in self.FIELDS}

    def load_state(self, fields: dict[str, Any], asarray: Any) -> None:
        for k, v in fields.items():
            getattr(self, k)[...] = v if self.xp is np else asarray(v)

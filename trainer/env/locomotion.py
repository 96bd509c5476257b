"""The locomotion environment: N robots stepped in one batch (see :mod:`trainer.env` for the whole contract)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import mujoco
import numpy as np
import torch

from motionkit import array_ops as X
from motionkit.errors import ConfigError
from motionkit.features import (
    FeatureSpec, FeatureState, PAPER_FEATURES, amp_observation, compute_features, state_from_arrays,
)
from motionkit.robot import RobotSpec
from trainer.backends import PhysicsError, make_physics
from trainer.backends.adaptor import ArrayAdaptor
from trainer.backends.draws import TorchDraws
from trainer.config import DomainRandConfig, EnvConfig
from trainer.env.domain_rand import DomainRandomizer
from trainer.env.frames import from_heading, heading_cos_sin, heading_quat, to_heading
from trainer.env.model import build_model
from trainer.env.tracking import MotionTracker
from trainer.rewards.kernels import mechanical_power, task_reward


# --------------------------------------------------------------------------- helpers


def default_features(robot: RobotSpec) -> tuple[str, ...]:
    """The paper's discriminator feature sets, without hands for a robot without [hands]."""
    return tuple(f for f in PAPER_FEATURES if f != "hands_pos_local" or robot.hands)


def _shift_in(hist: Any, new: Any) -> Any:
    """History ``(N, H, ...)`` moved one step on: oldest dropped, ``new (N, ...)`` appended last (in place)."""
    if isinstance(hist, np.ndarray):
        hist[:, :-1] = hist[:, 1:]
    else:  # torch refuses overlapping in-place copies
        hist[:, :-1] = hist[:, 1:].clone()
    hist[:, -1] = new
    return hist


def _device_loader(loader: Any, device: torch.device) -> Any:
    """A torch-backend copy of an :class:`motionkit.dataset.AmpLoader` whose tables live on ``device``.

    It shares the loader's generator (frame indices are drawn on the host, a few integers per reset, with the
    checkpointed stream); the reference states are gathered from the device tables.
    """
    from motionkit.dataset import AmpLoader

    dev = AmpLoader(loader.dataset, backend="torch", device=device)
    dev.rng = loader.rng
    return dev


@dataclass(frozen=True)
class ObsLayout:
    """Sizes of the observation blocks (see the module docstring)."""

    history: int
    orientation: int
    num_actions: int
    num_skills_obs: int
    policy_frame: int
    value_frame: int
    policy_dim: int
    value_dim: int

    def value_slices(self) -> dict[str, slice]:
        """Columns of the current (newest) value frame in a value observation: ``orientation``, ``q``
        (q - q_nominal), ``qvel``, ``prev_action``, ``base_velocity`` (heading frame, 3), ``angular_velocity``."""
        o, ori, A = (self.history - 1) * self.value_frame, self.orientation, self.num_actions
        q = o + ori
        return {"orientation": slice(o, q), "q": slice(q, q + A), "qvel": slice(q + A, q + 2 * A),
                "prev_action": slice(q + 2 * A, q + 3 * A), "base_velocity": slice(q + 3 * A, q + 3 * A + 3),
                "angular_velocity": slice(q + 3 * A + 3, q + 3 * A + 6)}


# --------------------------------------------------------------------------- environment


class LocomotionEnv:
    """``num_envs`` robots on flat ground, batched; see the module docstring.

    Args:
        robot: a RobotSpec or robot name.
        cfg: environment settings (``cfg.num_envs`` unless ``num_envs`` is given).
        features: discriminator feature sets, in order (the dataset's layout names;
            default :func:`default_features`).
        amp_history: discriminator window length (the dataset's ``history``).
        num_skills: skills of the dataset (one-hot width of AMP windows).
        skills: skill ids drawn at resets (default: all).
        skill_obs: whether the policy/value observations end with the skill one-hot.
        reference: an :class:`motionkit.dataset.AmpLoader` (numpy backend) for RSI;
            required when ``cfg.rsi_prob > 0``.
        domain_rand: randomization settings (off if None or not enabled).
        seed: seeds every random draw of the environment.
        device: where the returned tensors live (and, with ``backend="warp"``, the simulations).
        backend: physics backend, ``mujoco`` (MuJoCo C, numpy logic on the host) or ``warp``
            (MuJoCo Warp, torch logic on ``device``); see :mod:`trainer.backends`. Every
            observation, reward, termination and reset rule below is the same code for both.
    """

    def __init__(
        self,
        robot: RobotSpec | str,
        cfg: EnvConfig | None = None,
        num_envs: int | None = None,
        *,
        features: Sequence[str] | None = None,
        amp_history: int = 3,
        num_skills: int = 1,
        skills: Sequence[int] | None = None,
        skill_obs: bool = True,
        reference: Any = None,
        domain_rand: DomainRandConfig | None = None,
        seed: int = 0,
        device: torch.device | str = "cpu",
        backend: str = "mujoco",
    ) -> None:
        self.robot = robot if isinstance(robot, RobotSpec) else RobotSpec.load(robot)
        self.cfg = cfg or EnvConfig()
        self.num_envs = int(num_envs if num_envs is not None else self.cfg.num_envs)
        self.dr = domain_rand if (domain_rand is not None and domain_rand.enabled) else None
        self.device = torch.device(device)
        self.rng = np.random.default_rng(seed)
        self.reference = reference
        if self.cfg.rsi_prob > 0 and reference is None:
            raise ConfigError("env.rsi_prob > 0 needs reference states (a dataset loader)")
        self.num_skills = int(num_skills)
        self.skill_choices = np.arange(self.num_skills) if skills is None else np.asarray(list(skills), dtype=np.int64)
        if len(self.skill_choices) == 0 or self.skill_choices.min() < 0 or self.skill_choices.max() >= self.num_skills:
            raise ValueError("skills must be ids in [0, num_skills)")
        self.skill_obs = bool(skill_obs)
        self.backend = backend

        rb = self.robot
        self.model, self._sensor = build_model(rb)
        self.substeps = int(rb.substeps)
        self.control_dt = rb.control_dt
        self.max_episode_steps = int(round(self.cfg.episode_length_s / self.control_dt))
        self._init_indices()
        self.feature_spec = FeatureSpec.build(rb, features if features is not None else default_features(rb))
        self.amp_history = int(amp_history)
        self._init_layout()
        self._init_physics(backend, seed)
        m, ph = self.model, self.physics

        # domain randomization: per-simulation model fields and draws
        self.randomizer = None if self.dr is None else DomainRandomizer(
            self.dr, m, ph, self.arrays.asarray, robot_bodies=self._robot_bodies, root_body=self.root_body,
            timestep=rb.timestep, control_dt=self.control_dt)
        self._max_delay = 0 if self.randomizer is None else self.randomizer.max_delay
        self._delay_depth = self._max_delay // self.substeps + 2

        self._init_state()
        self.skill_speed = self._skill_speeds() if self.cfg.target_vx_mode == "reference" else None
        if self.skill_speed is not None:
            self.skill_speed = self.arrays.asarray(self.skill_speed)
        self.tracking = self._motion_tracker() if self.cfg.reference_tracking else None  # MT
        # robot weight m g (N, nominal masses): normalises the energy term of the EC baseline
        self.robot_weight = float(m.body_mass[self._robot_bodies].sum() * np.linalg.norm(m.opt.gravity))

    # ------------------------------------------------------------------ construction
    def _init_indices(self) -> None:
        """Model addresses (actuated joints, root), nominal pose, PD target limits, termination thresholds."""
        rb, m = self.robot, self.model
        self.joints = tuple(rb.actuated_joints)
        self.num_actions = m.nu
        jids = [m.actuator_trnid[a, 0] for a in range(m.nu)]
        self.act_qpos = np.array([m.jnt_qposadr[j] for j in jids], dtype=np.int64)
        self.act_dof = np.array([m.jnt_dofadr[j] for j in jids], dtype=np.int64)
        root = m.body(rb.root_body)
        rj = int(m.body_jntadr[root.id])
        if rj < 0 or m.jnt_type[rj] != mujoco.mjtJoint.mjJNT_FREE:
            raise ConfigError(f"root body '{rb.root_body}' has no free joint", rb.model_file)
        self.root_body = int(root.id)
        self.root_qpos = int(m.jnt_qposadr[rj])
        self.root_dof = int(m.jnt_dofadr[rj])
        self.nominal_qpos = rb.nominal_qpos(m)
        self.q_nominal = self.nominal_qpos[self.act_qpos].copy()
        lim = m.actuator_ctrllimited.astype(bool)
        self.ctrl_lo = np.where(lim, m.actuator_ctrlrange[:, 0], -np.inf)
        self.ctrl_hi = np.where(lim, m.actuator_ctrlrange[:, 1], np.inf)
        term = rb.termination
        self.min_root_height = float(term.get("min_root_height", -np.inf))
        self.cos_max_tilt = math.cos(math.radians(float(term.get("max_tilt_deg", 180.0))))
        self._robot_bodies = np.array([b for b in range(m.nbody) if m.body_rootid[b] == m.body_rootid[self.root_body]])
        self._dataset_qpos_map: np.ndarray | None = None

    def _init_layout(self) -> None:
        """The observation layout (:class:`ObsLayout`) and the observation widths."""
        H, A = self.cfg.obs_history, self.num_actions
        ori = 3 if self.cfg.base_orientation == "gravity" else 4
        pf = ori + 3 * A
        vf = pf + 6
        s_obs = self.num_skills if self.skill_obs else 0
        r_obs = A if self.cfg.reference_tracking else 0  # next-step reference joints (MT)
        self.layout = ObsLayout(H, ori, A, s_obs, pf, vf, H * pf + 2 + s_obs + r_obs, H * vf + 2 + s_obs + r_obs)
        self.obs_dim, self.value_obs_dim = self.layout.policy_dim, self.layout.value_dim
        self.amp_obs_dim = self.amp_history * self.feature_spec.dim + self.num_skills

    def _init_physics(self, backend: str, seed: int) -> None:
        """The physics backend's live state arrays (numpy on the host or torch on the device), the array
        adaptor, and the model constants in the backend's namespace (the same arrays on the mujoco backend)."""
        rb, m = self.robot, self.model
        self.physics = ph = make_physics(backend, m, self.num_envs, threads=self.cfg.threads,
                                         device=str(self.device), velocities=False,
                                         randomized=self.dr is not None)
        self.xp = xp = ph.xp
        self.arrays = ArrayAdaptor(ph, self.device)  # every conversion between backend, torch and host arrays
        self._qpos, self._qvel, self._ctrl = ph.qpos, ph.qvel, ph.ctrl
        self._xpos = ph.xpos
        self._xquat = ph.xquat
        self._feet_bodies = [int(m.body(rb.feet[s].body).id) for s in ("left", "right")]
        self._sole_points = [self.arrays.asarray(np.asarray(rb.feet[s].points, dtype=float)) for s in ("left", "right")]
        self._sensordata = ph.sensordata
        self._force = ph.actuator_force
        if backend != "mujoco":
            self.rng = TorchDraws(seed, ph.device, ph.dtype)
            if self.reference is not None and getattr(self.reference, "backend", "numpy") != "torch":
                self.reference = _device_loader(self.reference, ph.device)
        # model constants in the backend's namespace (the same arrays on the mujoco backend)
        self.nominal_qpos, self.q_nominal = self.arrays.asarray(self.nominal_qpos), self.arrays.asarray(self.q_nominal)
        self.ctrl_lo, self.ctrl_hi = self.arrays.asarray(self.ctrl_lo), self.arrays.asarray(self.ctrl_hi)
        self.act_qpos, self.act_dof = self.arrays.asarray(self.act_qpos), self.arrays.asarray(self.act_dof)
        self._skill_choices_x = self.arrays.asarray(self.skill_choices)
        self._sensor = {k: (self.arrays.asarray(v) if isinstance(v, np.ndarray) else v) for k, v in self._sensor.items()}

    def _init_state(self) -> None:
        """Per-env state arrays: commands, episode counters, PD targets, histories, feet air time."""
        xp, ph, N = self.xp, self.physics, self.num_envs
        H, A, pf, vf = self.layout.history, self.num_actions, self.layout.policy_frame, self.layout.value_frame
        dev, f, i64 = ph.device, ph.dtype, xp.int64
        self.skill = xp.zeros(N, dtype=i64, device=dev)
        self.target_vel = xp.zeros((N, 2), dtype=f, device=dev)
        self.episode_step = xp.zeros(N, dtype=i64, device=dev)
        self.episode_return = xp.zeros(N, dtype=f, device=dev)
        self.feet_air_time = xp.zeros((N, 2), dtype=f, device=dev)  # s since each foot (left, right) left the ground
        self._feet_down = xp.ones((N, 2), dtype=xp.bool, device=dev)
        self.target = xp.tile(self.q_nominal, (N, 1))  # filtered PD target
        self.prev_action = xp.zeros((N, A), dtype=f, device=dev)
        self.delay = xp.zeros(N, dtype=i64, device=dev)  # physics steps
        self._target_hist = xp.zeros((self._delay_depth, N, A), dtype=f, device=dev)  # [0] = newest control target
        self.push_countdown = xp.zeros(N, dtype=i64, device=dev)
        self.pol_hist = xp.zeros((N, H, pf), dtype=f, device=dev)
        self.val_hist = xp.zeros((N, H, vf), dtype=f, device=dev)
        self.amp_hist = xp.zeros((N, self.amp_history, self.feature_spec.dim), dtype=f, device=dev)
        self._feat_prev = None  # FeatureState of every env one control step ago (set at the first reset)
        self.reference_frame = xp.full(N, -1, dtype=i64, device=dev)  # dataset frame of the last RSI reset, -1: nominal
        self.termination_counts = xp.zeros(3, dtype=i64, device=dev)  # height, tilt, contact (cumulative)
        self._rows = xp.arange(N, device=dev)
        self.total_steps = 0

    # ------------------------------------------------------------------ public
    @property
    def action_dim(self) -> int:
        return self.num_actions

    @property
    def sim(self) -> Any:
        """The :class:`mujoco.batch.Batch` of the mujoco backend (tools that read MuJoCo fields directly)."""
        if not hasattr(self.physics, "sim"):
            raise AttributeError(f"the {self.backend} backend has no mujoco.batch.Batch")
        return self.physics.sim

    @property
    def _warn_count(self) -> np.ndarray:
        return self.physics.warn_count

    def _ids(self, mask: Any) -> Any:
        return self.xp.nonzero(mask)[0]

    def reset(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Reset every environment; ``(obs, value_obs)``."""
        self._reset_envs(self._rows)
        return self.arrays.torch(self._policy_obs()), self.arrays.torch(self._value_obs())

    def observations(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Current ``(obs, value_obs)`` without stepping."""
        return self.arrays.torch(self._policy_obs()), self.arrays.torch(self._value_obs())

    def set_amp_history(self, history: int, reference: Any = None) -> None:
        """Discriminator windows of ``history`` control steps from now on (a discriminator restart on another
        window, ``amp.restart_history``), with ``reference`` (when given) the loader of the dataset with that
        window for RSI states. The windows start empty: call :meth:`reset` before the next step."""
        self.amp_history = int(history)
        if reference is not None:
            if self.backend != "mujoco" and getattr(reference, "backend", "numpy") != "torch":
                reference = _device_loader(reference, self.physics.device)
            self.reference = reference
        self.amp_obs_dim = self.amp_history * self.feature_spec.dim + self.num_skills
        ph = self.physics
        self.amp_hist = self.xp.zeros((self.num_envs, self.amp_history, self.feature_spec.dim), dtype=ph.dtype,
                                      device=ph.device)

    def amp_observation(self) -> Any:
        """Current discriminator windows ``(N, H*D + S)`` (float64 numpy; float32 torch on the warp backend)."""
        return amp_observation(self.amp_hist, self.skill, self.num_skills)

    # ------------------------------------------------------------------ commands, episode limit, readings
    def command(self) -> tuple[np.ndarray, np.ndarray]:
        """The commanded skill ids ``(N,)`` and target velocities ``(N, 2)`` (m/s, heading frame); host copies."""
        return self.arrays.host(self.skill), self.arrays.host(self.target_vel)

    def set_command(self, ids: Any, skill: Any = None, velocity: Any = None) -> None:
        """Command envs ``ids`` (an index array, a list or a slice): skill ids and/or target velocities ``(2,)``
        or ``(len(ids), 2)``; takes effect in the next observation. An MT env keeps tracking its clip until
        :meth:`restart_tracking`."""
        ids = ids if isinstance(ids, slice) else self.arrays.like(np.asarray(ids, dtype=np.int64))
        if skill is not None:
            self.skill[ids] = self.arrays.like(np.asarray(skill, dtype=np.int64))
        if velocity is not None:
            self.target_vel[ids] = self.arrays.like(np.asarray(velocity, dtype=float), float)

    def restrict_skills(self, skills: Sequence[int]) -> None:
        """Draw only these skill ids at resets from now on."""
        choices = np.asarray(list(skills), dtype=np.int64)
        if len(choices) == 0 or choices.min() < 0 or choices.max() >= self.num_skills:
            raise ValueError("skills must be ids in [0, num_skills)")
        self.skill_choices = choices
        self._skill_choices_x = self.arrays.asarray(choices)

    def set_episode_limit(self, steps: int) -> None:
        """Episodes time out after ``steps`` control steps (default: ``env.episode_length_s``)."""
        self.max_episode_steps = int(steps)

    def base_velocity(self) -> torch.Tensor:
        """``(N, 3)`` root linear velocity in the heading frame at the current state, float32 on ``device``
        (the numbers of the value observation; ``info["base_velocity"]`` is the same at a step's reached state)."""
        a, v = self.root_qpos, self.root_dof
        yaw = X.yaw_of_quat(X.normalize(self._qpos[:, a + 3:a + 7]))
        return self.arrays.torch(to_heading(self._qvel[:, v:v + 3], self.xp.cos(yaw), self.xp.sin(yaw)))

    def foot_contacts(self) -> np.ndarray:
        """``(N, 2)`` bool: whether the left and right foot touch the ground (host copy)."""
        return self.arrays.host(self._sensordata[:, self._sensor["contact_feet"]] > 0)

    def _apply_actions(self, actions: torch.Tensor | np.ndarray) -> Any:
        """Clip the raw actions, low-pass the PD target; returns ``||a_t - a_{t-1}||^2`` ``(N,)``."""
        xp, cfg = self.xp, self.cfg
        a = self.arrays.actions(actions)
        if tuple(a.shape) != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must be ({self.num_envs}, {self.num_actions}), got {tuple(a.shape)}")
        a = xp.clip(a, -cfg.action_clip, cfg.action_clip)
        finite = xp.all(xp.isfinite(a), axis=1)
        if not bool(xp.all(finite)):
            raise PhysicsError("non-finite actions", self.arrays.host(self._ids(~finite)))
        raw_target = self.q_nominal + cfg.action_scale * a
        alpha = cfg.action_filter_alpha
        self.target = xp.clip(alpha * raw_target + (1.0 - alpha) * self.target, self.ctrl_lo, self.ctrl_hi)
        action_rate = ((a - self.prev_action) ** 2).sum(1)
        self.prev_action = a
        return action_rate

    def _touchdowns(self) -> tuple[Any, Any]:
        """Feet contact at the reached state and the feet air times: ``(any foot down (N,), air time at this
        step's touchdowns (N, 2), 0 for a foot that did not touch down)``."""
        xp = self.xp
        foot_down = self._sensordata[:, self._sensor["contact_feet"]] > 0
        self.feet_air_time = self.feet_air_time + self.control_dt
        touchdown = foot_down & ~self._feet_down
        air_at_touchdown = xp.where(touchdown, self.feet_air_time, xp.zeros_like(self.feet_air_time))
        self.feet_air_time = xp.where(foot_down, xp.zeros_like(self.feet_air_time), self.feet_air_time)
        self._feet_down = foot_down
        return xp.any(foot_down, axis=1), air_at_touchdown

    def _end_episodes(self, info: dict[str, Any], dones: Any, timeouts: Any) -> None:
        """Statistics of the episodes that ended into ``info``, then reset those envs."""
        done_ids = self._ids(dones)
        info["episode_length"] = self.arrays.host(self.episode_step[done_ids])
        info["episode_return"] = self.arrays.host(self.episode_return[done_ids])
        info["episode_skill"] = self.arrays.host(self.skill[done_ids])
        info["episode_timeout"] = self.arrays.host(timeouts[done_ids])
        if len(done_ids):
            self._reset_envs(done_ids)

    def step(self, actions: torch.Tensor | np.ndarray):
        """One control step of every environment (see the module docstring)."""
        xp, cfg = self.xp, self.cfg
        action_rate = self._apply_actions(actions)
        if self.randomizer is not None:
            self._apply_pushes()
        self._simulate()
        self.episode_step += 1
        self.total_steps += 1

        qpos, qvel = self._qpos, self._qvel
        if cfg.physics_check:
            self.physics.check(self.total_steps)
        all_ids = slice(None)
        feats = self._features(all_ids)
        _shift_in(self.amp_hist, feats)
        quat = X.normalize(qpos[:, self.root_qpos + 3:self.root_qpos + 7])
        yaw = X.yaw_of_quat(quat)
        c, s = xp.cos(yaw), xp.sin(yaw)
        v_heading = to_heading(qvel[:, self.root_dof:self.root_dof + 3], c, s)  # base velocity, heading frame
        v_local_xy = v_heading[:, :2]
        velocity_error = xp.linalg.vector_norm(self.target_vel - v_local_xy, axis=1)
        task = task_reward(velocity_error)
        feet_contact, air_at_touchdown = self._touchdowns()
        tracking = None
        if self.tracking is not None:
            self.tracking.advance()
            tracking = self.tracking_errors(quat, v_local_xy)
        terminated = self._terminated(quat)
        timeouts = (self.episode_step >= self.max_episode_steps) & ~terminated
        dones = terminated | timeouts
        self.episode_return += task

        pol, val = self._frames(all_ids, quat, noise=True, yaw=(yaw, c, s))
        _shift_in(self.pol_hist, pol)
        _shift_in(self.val_hist, val)
        amp_obs = amp_observation(self.amp_hist, self.skill, self.num_skills)
        info: dict[str, Any] = {
            "amp_obs": self.arrays.torch(amp_obs),
            # sum |tau qdot| (W): actuator force of the last substep, joint velocity at the reached state
            "power": self.arrays.torch(mechanical_power(self._force, qvel[:, self.act_dof])),
            "terminated": self.arrays.tensor(terminated),
            "task_reward": self.arrays.torch(task),
            "velocity_error": self.arrays.tensor(velocity_error),  # ||v* - v|| in the backend's precision
            "base_velocity": self.arrays.torch(v_heading),
            "feet_contact": self.arrays.tensor(feet_contact),
            "skill": self.arrays.tensor(self.skill, copy=True),
            "regularization": {k: self.arrays.torch(v) for k, v in self.regularization_errors(action_rate).items()},
            "air_time_at_touchdown": self.arrays.torch(air_at_touchdown),  # (N, 2) s; 0 without a touchdown
        }
        if tracking is not None:
            info["tracking"] = {k: self.arrays.torch(v) for k, v in tracking.items()}
        if timeouts.any():
            info["terminal_value_obs"] = self.arrays.torch(self._value_obs())
        self._end_episodes(info, dones, timeouts)
        return (
            self.arrays.torch(self._policy_obs()),
            self.arrays.torch(self._value_obs()),
            info["task_reward"],
            self.arrays.tensor(dones),
            self.arrays.tensor(timeouts),
            info,
        )

    def regularization_errors(self, action_rate: Any) -> dict[str, Any]:
        """Squared magnitudes ``(N,)`` of the :data:`REGULARIZATION_TERMS` at the current state.

        ``action_rate``: ``||a_t - a_{t-1}||^2`` of this step's (clipped) policy actions; base angular
        velocity in the root body frame (rad/s)^2; actuator torques (N m)^2; ``||q - q_nominal||^2`` (rad^2).
        """
        qvel = self._qvel
        return {
            "action_rate": action_rate,
            "angular_velocity": (qvel[:, self.root_dof + 3:self.root_dof + 6] ** 2).sum(1),
            "torque": (self._force ** 2).sum(1),
            "nominal_pose": ((self._qpos[:, self.act_qpos] - self.q_nominal) ** 2).sum(1),
        }

    # ------------------------------------------------------------------ simulation
    def _simulate(self) -> None:
        xp, sub = self.xp, self.substeps
        hist = self._target_hist
        hist[1:] = hist[:-1].copy() if xp is np else hist[:-1].clone()
        hist[0] = self.target
        if self._max_delay == 0 or not bool(xp.any(self.delay)):
            self._ctrl[...] = self.target
            self.physics.step(sub)
            return
        for k in range(sub):
            # the target commanded `delay` physics steps ago: control step back = ceil((delay - k) / sub)
            back = xp.clip(-((k - self.delay) // sub), 0, self._delay_depth - 1)
            self._ctrl[...] = hist[back, self._rows]
            self.physics.step(1, finish=k == sub - 1)

    def termination_terms(self, quat: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The termination rules at the current state, each ``(N,)`` bool: ``height``, ``tilt``, ``contact``."""
        if quat is None:
            a = self.root_qpos
            quat = X.normalize(self._qpos[:, a + 3:a + 7])
        height = self._xpos[:, self.root_body, 2]
        x, y = quat[:, 1], quat[:, 2]
        cos_tilt = 1.0 - 2.0 * (x * x + y * y)  # world z component of the root's z axis
        sd = self._sensordata
        total = sd[:, self._sensor["contact_all"]]
        allowed = self.xp.sum(sd[:, self._sensor["contact_allowed"]], axis=1) \
            if len(self._sensor["contact_allowed"]) else 0.0
        return {"height": height < self.min_root_height, "tilt": cos_tilt < self.cos_max_tilt,
                "contact": total - allowed > 0.5}

    def _terminated(self, quat: np.ndarray | None = None) -> np.ndarray:
        terms = self.termination_terms(quat)
        xp = self.xp
        self.termination_counts += xp.stack([xp.sum(xp.astype(terms[k], xp.int64)) for k in ("height", "tilt", "contact")])
        return terms["height"] | terms["tilt"] | terms["contact"]

    def sole_heights(self) -> Any:
        """``(N, 2)`` height (m) of the lowest sole point of each foot (left, right; robot.toml ``[feet]``
        points) above the floor at the current state."""
        xp = self.xp
        out = []
        for b, pts in zip(self._feet_bodies, self._sole_points):
            q = self._xquat[:, b]  # (N, 4) wxyz
            n, k = q.shape[0], pts.shape[0]
            rq = xp.reshape(xp.broadcast_to(q[:, None, :], (n, k, 4)), (n * k, 4))
            rp = xp.reshape(xp.broadcast_to(pts[None], (n, k, 3)), (n * k, 3))
            z = xp.reshape(X.quat_rotate(rq, rp)[:, 2], (n, k))
            out.append(self._xpos[:, b, 2] + xp.min(z, axis=1))
        return xp.stack(out, axis=1)

    def contact_flags(self) -> dict[str, np.ndarray]:
        """Current contact counts: ``all`` (robot-world), ``allowed`` (N, K), ``feet`` (N, 2)."""
        sd, xp = self._sensordata, self.xp
        return {"all": xp.asarray(sd[:, self._sensor["contact_all"]], copy=True),
                "allowed": xp.asarray(sd[:, self._sensor["contact_allowed"]], copy=True),
                "feet": xp.asarray(sd[:, self._sensor["contact_feet"]], copy=True)}

    # ------------------------------------------------------------------ observations
    def _features(self, ids: Any, restart: bool = False) -> Any:
        """Discriminator features of envs ``ids`` at the current state; velocities are the backward
        differences from the state of the previous control step (:mod:`motionkit.features`), which is
        then replaced by the current one. ``restart``: the envs were just reset, the previous state is
        the current one (a robot at rest; an RSI reset takes its history from the dataset instead)."""
        fs = self.feature_spec
        st = state_from_arrays(fs, self.model, self._qpos[ids], self._xpos[ids])
        if self._feat_prev is None:
            self._feat_prev = st.take(slice(None))
        prev = st if restart else self._feat_prev.take(ids)
        feats = compute_features(st, fs, prev, self.control_dt)
        self._feat_prev.assign(ids, st)
        return feats

    def _frames(self, ids: np.ndarray | slice, quat: np.ndarray, noise: bool,
                yaw: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(policy frames, value frames) of envs ``ids`` from the current state (``yaw``: (yaw, cos, sin) of ``quat``)."""
        qpos, qvel = self._qpos[ids], self._qvel[ids]
        q = qpos[:, self.act_qpos] - self.q_nominal
        qd = qvel[:, self.act_dof]
        yaw_, c, s = yaw if yaw is not None else heading_cos_sin(quat)
        ori = self._orientation(quat, yaw_)
        lin = to_heading(qvel[:, self.root_dof:self.root_dof + 3], c, s)
        ang = qvel[:, self.root_dof + 3:self.root_dof + 6]  # free joint: root body frame
        xp = self.xp
        value = xp.concat([ori, q, qd, self.prev_action[ids], lin, ang], axis=1)
        if noise and self.randomizer is not None:
            q, qd, ori = self.randomizer.noisy(q, qd, ori, self.rng)
        policy = xp.concat([ori, q, qd, self.prev_action[ids]], axis=1)
        return policy, value

    def _orientation(self, quat: Any, yaw: Any = None) -> Any:
        mode = self.cfg.base_orientation
        xp = self.xp
        if mode == "quat_world":
            q = quat
        elif mode == "gravity":
            down = xp.zeros_like(quat[:, 1:])
            down[:, 2] = -1.0
            return X.quat_rotate_inv(quat, down)
        else:
            return heading_quat(quat, yaw)
        return xp.where(q[:, :1] < 0, -q, q)

    def _tail(self) -> Any:
        xp = self.xp
        parts = [self.target_vel]
        if self.skill_obs:
            oh = xp.zeros((self.num_envs, self.num_skills), dtype=self.target_vel.dtype, device=self.physics.device)
            oh[self._rows, self.skill] = 1.0
            parts.append(oh)
        if self.cfg.reference_tracking:
            parts.append(self.tracking.observation(self.q_nominal))
        return xp.concat(parts, axis=1)

    # ------------------------------------------------------------------ MT: phase-indexed reference
    def _motion_tracker(self) -> MotionTracker:
        """The MT component (:mod:`trainer.env.tracking`) for the reference loader's dataset."""
        if self.reference is None:
            raise ConfigError("env.reference_tracking needs the dataset (a reference loader)")
        ds = self.reference.dataset
        qpos, qvel = self._dataset_qpos(np.asarray(ds.qpos, dtype=float), np.asarray(ds.qvel, dtype=float))
        legs = set(self.robot.groups.get("legs", self.joints))
        return MotionTracker(ds, qpos, qvel, act_qpos=self.arrays.host(self.act_qpos),
                             act_dof=self.arrays.host(self.act_dof), root_qpos=self.root_qpos, root_dof=self.root_dof,
                             lower=np.array([j in legs for j in self.joints]), num_skills=self.num_skills,
                             num_envs=self.num_envs, asarray=self.arrays.asarray, xp=self.xp,
                             device=self.physics.device)

    def restart_tracking(self, ids: Sequence[int]) -> None:
        """MT: track a random clip of each env's current skill from its first frame, aligned to the env's current
        root pose (after the skill was changed with :meth:`set_command`, e.g. by ``trainer eval`` or a schedule)."""
        ids = self.arrays.like(np.asarray(ids, dtype=np.int64))
        self.tracking.restart(ids, self.skill[ids], self._qpos[ids], self.rng)

    def reference_position(self) -> Any:
        """MT: ``(N, 2)`` world xy of the reference root at the tracked frame (the anchored, looped clip trajectory)."""
        return self.tracking.reference_position()

    def foot_forces(self) -> Any:
        """``(N, 2)`` vertical ground contact force on the left and right foot over the robot's weight ``m g``
        (nominal masses), from the last physics substep's contacts."""
        return self.xp.abs(self._sensordata[:, self._sensor["contact_force_feet"] + 2]) / self.robot_weight

    def tracking_errors(self, quat: Any, v_local_xy: Any) -> dict[str, Any]:
        """Squared errors ``(N,)`` of the MT terms (:data:`trainer.rewards.terms.TRACKING_TERMS`) at the current
        state vs the tracked frame (:meth:`trainer.env.tracking.MotionTracker.errors`)."""
        qpos, qvel = self._qpos, self._qvel
        return self.tracking.errors(
            q=qpos[:, self.act_qpos], qd=qvel[:, self.act_dof], quat=quat,
            ang=qvel[:, self.root_dof + 3:self.root_dof + 6], xy=qpos[:, self.root_qpos:self.root_qpos + 2],
            v_error_xy=self.target_vel - v_local_xy, torque=self._force, foot_force=self.foot_forces())

    def _policy_obs(self) -> Any:
        return self.xp.concat([self.xp.reshape(self.pol_hist, (self.num_envs, -1)), self._tail()], axis=1)

    def _value_obs(self) -> Any:
        return self.xp.concat([self.xp.reshape(self.val_hist, (self.num_envs, -1)), self._tail()], axis=1)

    def _skill_speeds(self) -> np.ndarray:
        """Mean horizontal root speed (m/s) of each skill's reference frames (``env.target_vx_mode = "reference"``)."""
        if self.reference is None:
            raise ConfigError('env.target_vx_mode = "reference" needs the dataset (a reference loader)')
        ds = self.reference.dataset
        _, qvel = self._dataset_qpos(np.asarray(ds.qpos, dtype=float), np.asarray(ds.qvel, dtype=float))
        speed = np.linalg.norm(qvel[:, self.root_dof:self.root_dof + 2], axis=1)
        skill_of_frame = np.repeat(np.asarray(ds.clip_skill, dtype=np.int64), np.asarray(ds.clip_frames, dtype=np.int64))
        out = np.array([speed[skill_of_frame == k].mean() if (skill_of_frame == k).any() else np.nan
                        for k in range(self.num_skills)])
        if not np.isfinite(out[self.skill_choices]).all():
            raise ConfigError("a trained skill has no reference frames to take its target speed from", ds.path)
        return out

    # ------------------------------------------------------------------ resets
    def _dataset_qpos(self, qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reference qpos/qvel (robot-model layout) in this model's layout, mapped by joint name."""
        if self._dataset_qpos_map is None:
            m = self.model
            ds = self.reference.dataset
            qmap, vmap = np.full(m.nq, -1), np.full(m.nv, -1)
            sizes = {int(mujoco.mjtJoint.mjJNT_FREE): (7, 6), int(mujoco.mjtJoint.mjJNT_BALL): (4, 3)}
            root_jnt = int(m.body_jntadr[self.root_body])
            for name, jtype, qadr, dadr in ds.model_joints:
                jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name) if name else (
                    root_jnt if str(jtype) == "free" else -1)
                if jid < 0:
                    raise ConfigError(f"dataset joint '{name}' is not in the {self.robot.name} scene model", ds.path)
                nq, nv = sizes.get(int(m.jnt_type[jid]), (1, 1))
                qmap[m.jnt_qposadr[jid]:m.jnt_qposadr[jid] + nq] = np.arange(qadr, qadr + nq)
                vmap[m.jnt_dofadr[jid]:m.jnt_dofadr[jid] + nv] = np.arange(dadr, dadr + nv)
            self._dataset_qpos_map = (qmap, vmap)
        qmap, vmap = self._dataset_qpos_map
        if isinstance(qpos, np.ndarray):
            out_q = np.tile(self.model.qpos0, (len(qpos), 1))
            out_v = np.zeros((len(qvel), self.model.nv))
            out_q[:, qmap >= 0] = qpos[:, qmap[qmap >= 0]]
            out_v[:, vmap >= 0] = qvel[:, vmap[vmap >= 0]]
            return out_q, out_v
        # device tensors (the warp backend's RSI states): the same map with device index arrays
        xp, dev = X.namespace(qpos), qpos.device
        dq, sq = (xp.asarray(np.flatnonzero(qmap >= 0), device=dev), xp.asarray(qmap[qmap >= 0], device=dev))
        dv, sv = (xp.asarray(np.flatnonzero(vmap >= 0), device=dev), xp.asarray(vmap[vmap >= 0], device=dev))
        out_q = xp.tile(xp.asarray(self.model.qpos0, dtype=qpos.dtype, device=dev), (qpos.shape[0], 1))
        out_v = xp.zeros((qvel.shape[0], self.model.nv), dtype=qvel.dtype, device=dev)
        out_q[:, dq] = qpos[:, sq]
        out_v[:, dv] = qvel[:, sv]
        return out_q, out_v

    def _reset_envs(self, ids: np.ndarray, rsi: np.ndarray | None = None) -> None:
        """Reset envs ``ids``; ``rsi`` (bool per id) forces the reference/nominal choice."""
        xp = self.xp
        ids = self.arrays.like(ids)
        n = len(ids)
        if n == 0:
            return
        rng, cfg, m = self.rng, self.cfg, self.model
        self.skill[ids] = self._skill_choices_x[rng.integers(0, len(self.skill_choices), n)]
        if self.skill_speed is None:
            self.target_vel[ids, 0] = rng.uniform(*cfg.target_vx, n)
        else:
            self.target_vel[ids, 0] = self.skill_speed[self.skill[ids]] * rng.uniform(*cfg.target_vx_factor, n)
        self.target_vel[ids, 1] = rng.uniform(*cfg.target_vy, n)
        if rsi is None:
            rsi = rng.random(n) < cfg.rsi_prob if self.reference is not None else xp.zeros(n, dtype=xp.bool)
        rsi = self.arrays.like(rsi)
        if self.randomizer is not None:
            self.randomizer.randomize_model(ids, rng)

        qpos = xp.tile(self.nominal_qpos, (n, 1))
        qvel = xp.zeros((n, m.nv), dtype=qpos.dtype, device=self.physics.device)
        r = self._ids(rsi)
        ref = None
        if len(r):
            ref = self.reference.states(len(r), skill=self.arrays.host(self.skill[ids[r]]))
            qpos[r], qvel[r] = self._dataset_qpos(self.arrays.like(ref.qpos, float), self.arrays.like(ref.qvel, float))
            qpos[r, self.root_qpos:self.root_qpos + 2] = 0.0
        self.reference_frame[ids] = -1
        if len(r):
            self.reference_frame[ids[r]] = self.arrays.like(ref.frame)
        if self.tracking is not None:  # MT: RSI envs track from their frame, the others from a clip's start
            self.tracking.start(ids, self.skill[ids], rsi, self.arrays.like(ref.frame) if len(r) else None, rng)
        a, v = self.root_qpos, self.root_dof
        if cfg.random_heading:
            yaw = rng.uniform(-np.pi, np.pi, n)
            qpos[:, a + 3:a + 7] = X.normalize(X.quat_mul(X.yaw_quat(yaw), qpos[:, a + 3:a + 7]))
            qvel[:, v:v + 3] = from_heading(qvel[:, v:v + 3], xp.cos(yaw), xp.sin(yaw))  # world-frame linear velocity
        if self.tracking is not None:
            self.tracking.align(ids, qpos)

        self.physics.reset(ids)
        self._qpos[ids] = qpos
        self._qvel[ids] = qvel
        target = xp.tile(self.q_nominal, (n, 1))
        prev = xp.zeros_like(target)
        if len(r):
            target[r] = xp.clip(qpos[r][:, self.act_qpos], self.ctrl_lo, self.ctrl_hi)
            prev[r] = xp.clip((target[r] - self.q_nominal) / cfg.action_scale, -cfg.action_clip, cfg.action_clip)
        self.target[ids] = target
        self.prev_action[ids] = prev
        self._target_hist[:, ids] = target
        self._ctrl[ids] = target
        self.physics.forward(ids, rebaseline=True)

        feats = self._features(ids, restart=True)
        hist = xp.zeros((n, self.amp_history, feats.shape[1]), dtype=feats.dtype, device=self.physics.device) \
            + feats[:, None]
        if ref is not None:
            hist[r] = self.arrays.like(ref.feature_history, float)[:, -self.amp_history:]
        self.amp_hist[ids] = hist
        quat = qpos[:, a + 3:a + 7]
        pol, val = self._frames(ids, quat, noise=True)
        self.pol_hist[ids] = pol[:, None]
        self.val_hist[ids] = val[:, None]
        self.episode_step[ids] = 0
        self.episode_return[ids] = 0.0
        self.feet_air_time[ids] = 0.0
        self._feet_down[ids] = True
        if self.randomizer is not None:
            self.delay[ids] = self.randomizer.action_delay(n, rng)
            self.push_countdown[ids] = self.randomizer.push_interval(n, rng)

    def reset_to(self, ids: Sequence[int], rsi: bool) -> None:
        """Reset ``ids`` from reference states (``rsi=True``) or the nominal pose (tests and tools)."""
        ids = self.arrays.like(np.asarray(ids, dtype=np.int64))
        self._reset_envs(ids, self.arrays.like(np.full(len(ids), bool(rsi))))

    def set_state(self, ids: Sequence[int], qpos: np.ndarray, qvel: np.ndarray | None = None,
                  continue_history: bool = False) -> None:
        """Overwrite the state of ``ids`` (this model's layout) and recompute derived quantities and histories.

        By default the histories restart at the new state (its velocity features 0, as for a robot at rest);
        ``continue_history`` treats the new state as the next control step instead: its features, with
        velocities differenced from the previous state, are shifted into the AMP history as
        :meth:`step` does (a kinematic replay through the environment's own feature path).
        """
        ids = self.arrays.like(np.asarray(ids, dtype=np.int64))
        self._qpos[ids] = self.arrays.like(qpos, float)
        self._qvel[ids] = 0.0 if qvel is None else self.arrays.like(qvel, float)
        self.physics.forward(ids)
        feats = self._features(ids, restart=not continue_history)
        if continue_history:
            hist = self.amp_hist[ids]
            _shift_in(hist, feats)
            self.amp_hist[ids] = hist
        else:
            self.amp_hist[ids] = feats[:, None]
        a = self.root_qpos
        pol, val = self._frames(ids, X.normalize(self._qpos[ids, a + 3:a + 7]), noise=False)
        self.pol_hist[ids] = pol[:, None]
        self.val_hist[ids] = val[:, None]

    # ------------------------------------------------------------------ domain randomization
    def _apply_pushes(self) -> None:
        self.push_countdown -= 1
        ids = self._ids(self.push_countdown <= 0)
        if len(ids) == 0:
            return
        v = self.root_dof
        self._qvel[ids, v:v + 2] += self.randomizer.push_velocity(len(ids), self.rng)
        self.push_countdown[ids] = self.randomizer.push_interval(len(ids), self.rng)
        self.physics.forward(ids)

    # ------------------------------------------------------------------ state for checkpoints
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue bit-identically (simulation rows, histories, RNG)."""
        copy = (lambda a: a.copy() if isinstance(a, np.ndarray) else a.clone())
        N = self.num_envs
        # the MT state keeps its checkpoint names (zeros without MT, as checkpoints have always had them)
        tracking = self.tracking.state() if self.tracking is not None else {
            "ref_frame": np.zeros(N, dtype=np.int64), "_ref_anchor": np.zeros((N, 3))}
        return {
            "sim_state": self.physics.get_state(),
            "arrays": {**{k: copy(getattr(self, k)) for k in (
                "skill", "target_vel", "episode_step", "episode_return", "target", "prev_action", "delay",
                "_target_hist", "push_countdown", "pol_hist", "val_hist", "amp_hist", "_warn_count",
                "reference_frame", "termination_counts", "feet_air_time", "_feet_down")}, **tracking},
            "model_fields": None if self.randomizer is None else self.randomizer.state(),
            "rng": self.rng.bit_generator.state,
            "reference_rng": None if self.reference is None else self.reference.rng.bit_generator.state,
            "total_steps": self.total_steps,
            # the state one control step ago (velocity features difference against it)
            "feature_prev": None if self._feat_prev is None else {
                k: copy(getattr(self._feat_prev, k)) for k in FeatureState.FIELDS},
        }

    def set_state_dict(self, state: dict[str, Any]) -> None:
        mt = {"ref_frame": "frame", "_ref_anchor": "anchor"}
        for k, v in state["arrays"].items():
            if k in mt:
                if self.tracking is None:
                    continue
                dst = getattr(self.tracking, mt[k])
            else:
                dst = getattr(self, k)
            dst[...] = v if isinstance(dst, np.ndarray) else self.arrays.like(v)
        if self.randomizer is not None and state["model_fields"] is not None:
            self.randomizer.load_state(state["model_fields"], self.arrays.like)
        self.physics.set_state(state["sim_state"])  # recomputes constants and derived fields
        self.rng.bit_generator.state = state["rng"]
        if self.reference is not None and state["reference_rng"] is not None:
            self.reference.rng.bit_generator.state = state["reference_rng"]
        self.total_steps = int(state["total_steps"])
        prev = state.get("feature_prev")
        if prev is None:  # a checkpoint from before the difference operator: restart the velocities
            self._feat_prev = None
        else:
            self._feat_prev = FeatureState(**{k: v.copy() if self.xp is np else self.arrays.like(v)
                                              for k, v in prev.items()})

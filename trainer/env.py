"""Vectorised MuJoCo locomotion environment for PPO + AMP (Piseno et al., III-A, IV-C).

One code path for every robot: everything robot-specific comes from the
robot's ``robot.toml`` (:class:`motionkit.robot.RobotSpec`) and, for trainer
settings, from ``trainer/configs/<robot>.toml``.

Simulation
    N simulations of ``robots/<name>/scene.xml`` in one persistent
    :class:`mujoco.batch.Batch` (one MjData per simulation, stepped on
    ``threads`` C threads; the Python side never loops over environments). A
    control step (30 Hz) is ``substeps`` physics steps of ``timestep`` (both
    from robot.toml ``[sim]``), run in one C call that also leaves positions,
    velocities and sensors current at the new state (``mjSTAGE_VEL``).

PD control in C
    Every actuator is made a position servo with the robot.toml gains: gain
    ``kp``, bias ``(0, -kp, -kd)``, gear 1, so ``ctrl`` is the joint target and
    ``tau = kp (ctrl - q) - kd qdot`` is evaluated by MuJoCo in every substep.
    A model whose actuators are motors (bias none) is converted the same way;
    its torque limit (``ctrlrange * gear`` of the motor, if limited) becomes the
    servo's ``forcerange`` and its ``ctrlrange`` becomes the joint range. A
    position actuator keeps its force range; a gear g != 1 is folded in
    (ctrlrange / g, forcerange * g).

Actions
    ``a`` (N, A), actuator order. ``target_raw = q_nominal + action_scale *
    clip(a, +-action_clip)``; the PD target is low-pass filtered once per
    control step, ``target = alpha * target_raw + (1 - alpha) * target`` and
    clamped to the actuator's ctrlrange by MuJoCo. With domain randomization the
    target reaches the servos ``action_delay`` later (per-episode delay in whole
    physics steps; the control step is then stepped substep by substep).

Observations (all frames oldest first, the current step last)
    policy frame  ``[orientation, q - q_nominal, qdot, a_prev]``: orientation is
                  the root quaternion wxyz with the heading (yaw) removed
                  (``quat_heading``, w >= 0; 4 values), the world quaternion
                  (``quat_world``) or the gravity direction in the root frame
                  (``gravity``, 3 values); q, qdot of the actuated joints in
                  actuator order; ``a_prev`` the clipped raw action of the
                  previous step (0 after a reset). Sensor noise (DR) is added
                  here.
    value frame   the policy frame without noise, plus the root linear
                  velocity in the heading frame (3) and the root angular velocity
                  in the root body frame (3).
    policy obs    ``[frame(t-H+1), ..., frame(t), v*_x, v*_y, one_hot(skill)]``
    value obs     ``[vframe(t-H+1), ..., vframe(t), v*_x, v*_y, one_hot(skill)]``
                  (H = ``obs_history`` = 10; the one-hot is absent when the policy is
                  not skill-conditioned, ``skill_obs=False``). After a reset the
                  history is the first frame repeated.
    AMP obs       ``amp_observation(f(t-2..t), skill, num_skills)`` from
                  :mod:`motionkit.features` (the packed dataset's window layout,
                  features named by the dataset). After an RSI reset the history
                  is the reference frames' features, else the first frame repeated.

Episodes
    ``episode_length_s`` (20 s = 600 steps); terminated when the root is below
    ``[termination] min_root_height``, tilted more than ``max_tilt_deg``, or a
    body not in ``ground_contact_allowed`` touches a world geom (contact sensors
    added to the model). Resets draw a skill uniformly, a target velocity
    ``v*`` uniformly, and start from a reference state of that skill with
    probability ``rsi_prob`` (root moved to the origin, heading random) or from
    the nominal pose.

Reward (task only; the style reward is the trainer's): ``max(1 - ||v* - v||, 0)``
    with ``v`` the root xy velocity in the heading frame; with
    ``task_reward_requires_contact`` it is 0 while no foot touches the ground.

Interface (see ``trainer/algorithms/ppo.py``): :meth:`reset` -> ``(obs, value_obs)``;
:meth:`step` -> ``(obs, value_obs, task_reward, dones, timeouts, info)``;
``info`` has ``amp_obs`` (the window ending at the state the step reached,
before resets), ``power`` (``sum |tau qdot|``, W: the PD servos' force in the
last substep times the joint velocity reached), ``terminated``, ``task_reward``, ``feet_contact``, ``skill``,
``episode_length`` / ``episode_return`` / ``episode_skill`` / ``episode_timeout``
of the episodes that ended, and ``terminal_value_obs`` (value observation of
the reached state, before resets) when some environment timed out (the only
case PPO uses it; ``always_terminal_value_obs = True`` makes it unconditional).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import mujoco
import numpy as np
import torch

from motionkit import array_ops as X
from motionkit import rotations as R
from motionkit.errors import ConfigError
from motionkit.features import (
    FeatureSpec, FeatureState, PAPER_FEATURES, amp_observation, compute_features, state_from_arrays,
)
from motionkit.robot import RobotSpec
from trainer.config import DomainRandConfig, EnvConfig
from trainer.backends.draws import TorchDraws
from trainer.backends import PhysicsError, make_physics
from trainer.rewards.kernels import contact_force_error, mechanical_power, support_share, task_reward
from trainer.rewards.terms import REGULARIZATION_TERMS, TRACKING_TERMS  # noqa: F401  (the measurements' names)


# --------------------------------------------------------------------------- model


def build_model(robot: RobotSpec, fixed_base: bool = False) -> tuple[mujoco.MjModel, dict[str, Any]]:
    """The robot's scene with PD servos from robot.toml and ground contact sensors.

    ``fixed_base`` removes the root's free joint (the root body stays where the MJCF puts it, welded to
    the world) and the scene's keyframes: the servo-joint dynamics alone, for checks such as
    tests/test_physics_stability.py.

    Returns ``(model, info)``; ``info`` has the sensor addresses
    (``contact_all``, ``contact_allowed``, ``contact_feet``: contact counts; ``contact_force_feet``: net
    contact force of each foot, 3 values, world frame, the sign of the force on the world) and ``converted``
    (names of actuators that were motors).
    """
    spec = mujoco.MjSpec.from_file(str(robot.scene_file))
    spec.option.timestep = robot.timestep
    spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{robot.integrator.upper()}")
    if fixed_base:
        free = [j for j in spec.body(robot.root_body).joints if j.type == mujoco.mjtJoint.mjJNT_FREE]
        for j in free:
            spec.delete(j)
        for k in list(spec.keys):
            spec.delete(k)
    world = "world"
    allowed = list(robot.termination.get("ground_contact_allowed", []))
    feet = [robot.feet["left"].body, robot.feet["right"].body]

    def contact_sensor(name: str, obj: str, subtree: bool, intprm: tuple[int, int, int] = (1, 0, 1)) -> None:
        s = spec.add_sensor()
        s.name = name
        s.type = mujoco.mjtSensor.mjSENS_CONTACT
        s.objtype = mujoco.mjtObj.mjOBJ_XBODY if subtree else mujoco.mjtObj.mjOBJ_BODY
        s.objname = obj
        s.reftype = mujoco.mjtObj.mjOBJ_BODY
        s.refname = world
        s.intprm = list(intprm)  # default: data = found, reduce = none, num = 1

    contact_sensor("mk_contact_all", robot.root_body, True)
    for b in allowed:
        contact_sensor(f"mk_contact_allowed_{b}", b, False)
    for side, b in zip(("left", "right"), feet):
        contact_sensor(f"mk_contact_foot_{side}", b, False)
    for side, b in zip(("left", "right"), feet):  # net contact force on each foot, world frame (MT contact term)
        contact_sensor(f"mk_contact_force_{side}", b, False, (2, 3, 1))  # data = force, reduce = netforce, num = 1
    model = spec.compile()

    converted = []
    for a in range(model.nu):
        if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            raise ConfigError(f"actuator {model.actuator(a).name} does not drive a joint", robot.model_file)
        jid = model.actuator_trnid[a, 0]
        joint = model.joint(jid).name
        kp, kd = robot.gain(robot.kp, joint), robot.gain(robot.kd, joint)
        gear = float(model.actuator_gear[a, 0])
        was_motor = int(model.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_NONE)
        if was_motor:
            converted.append(model.actuator(a).name)
            if model.actuator_ctrllimited[a]:
                lim = np.abs(model.actuator_ctrlrange[a] * gear)
                model.actuator_forcerange[a] = (-lim.max(), lim.max())
                model.actuator_forcelimited[a] = 1
            if model.jnt_limited[jid]:
                model.actuator_ctrlrange[a] = model.jnt_range[jid]
                model.actuator_ctrllimited[a] = 1
            else:
                model.actuator_ctrllimited[a] = 0
        elif gear != 1.0 and gear != 0.0:
            model.actuator_ctrlrange[a] = np.sort(model.actuator_ctrlrange[a] / gear)
            model.actuator_forcerange[a] = np.sort(model.actuator_forcerange[a] * abs(gear))
        model.actuator_gear[a] = 0.0
        model.actuator_gear[a, 0] = 1.0
        model.actuator_gaintype[a] = int(mujoco.mjtGain.mjGAIN_FIXED)
        model.actuator_gainprm[a] = 0.0
        model.actuator_gainprm[a, 0] = kp
        model.actuator_biastype[a] = int(mujoco.mjtBias.mjBIAS_AFFINE)
        model.actuator_biasprm[a] = 0.0
        model.actuator_biasprm[a, 1] = -kp
        model.actuator_biasprm[a, 2] = -kd
        model.actuator_dyntype[a] = int(mujoco.mjtDyn.mjDYN_NONE)
    d = mujoco.MjData(model)
    mujoco.mj_setConst(model, d)

    def adr(name: str) -> int:
        return int(model.sensor_adr[model.sensor(name).id])

    info = {
        "contact_all": adr("mk_contact_all"),
        "contact_allowed": np.array([adr(f"mk_contact_allowed_{b}") for b in allowed], dtype=np.int64),
        "contact_feet": np.array([adr(f"mk_contact_foot_{s}") for s in ("left", "right")], dtype=np.int64),
        "contact_force_feet": np.array([adr(f"mk_contact_force_{s}") for s in ("left", "right")], dtype=np.int64),
        "converted": converted,
    }
    return model, info


# --------------------------------------------------------------------------- helpers


def default_features(robot: RobotSpec) -> tuple[str, ...]:
    """The paper's discriminator feature sets, without hands for a robot without [hands]."""
    return tuple(f for f in PAPER_FEATURES if f != "hands_pos_local" or robot.hands)


def _heading_quat_inv(quat: Any) -> tuple[Any, Any, Any]:
    """(yaw, cos yaw, sin yaw) of wxyz quaternions ``(N, 4)`` (numpy or torch)."""
    xp = X.namespace(quat)
    yaw = X.yaw_of_quat(quat)
    return yaw, xp.cos(yaw), xp.sin(yaw)


def _rotate_z(v: Any, c: Any, s: Any) -> Any:
    """Rotate ``(N, 2|3)`` vectors by the yaw angle with cosine ``c``, sine ``s`` (world -> heading: pass -s)."""
    return X.rotate_z(v, c, s)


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
        if backend == "warp" and self.cfg.reference_tracking:
            raise ConfigError("env.reference_tracking (the MT baseline) runs on the mujoco backend only")

        rb = self.robot
        self.model, self._sensor = build_model(rb)
        m = self.model
        self.substeps = int(rb.substeps)
        self.control_dt = rb.timestep * rb.substeps
        self.max_episode_steps = int(round(self.cfg.episode_length_s / self.control_dt))

        # indices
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

        # features
        self.feature_spec = FeatureSpec.build(rb, features if features is not None else default_features(rb))
        self.amp_history = int(amp_history)

        # layout
        H, A = self.cfg.obs_history, self.num_actions
        ori = 3 if self.cfg.base_orientation == "gravity" else 4
        pf = ori + 3 * A
        vf = pf + 6
        s_obs = self.num_skills if self.skill_obs else 0
        r_obs = A if self.cfg.reference_tracking else 0  # next-step reference joints (MT)
        self.layout = ObsLayout(H, ori, A, s_obs, pf, vf, H * pf + 2 + s_obs + r_obs, H * vf + 2 + s_obs + r_obs)
        self.obs_dim, self.value_obs_dim = self.layout.policy_dim, self.layout.value_dim
        self.amp_obs_dim = self.amp_history * self.feature_spec.dim + self.num_skills

        # simulation: the physics backend's live state arrays (numpy on the host or torch on the device)
        self.physics = ph = make_physics(backend, m, self.num_envs, threads=self.cfg.threads,
                                         device=str(self.device), velocities=False,
                                         randomized=self.dr is not None)
        self.xp = xp = ph.xp
        self._qpos, self._qvel, self._ctrl = ph.qpos, ph.qvel, ph.ctrl
        self._xpos = ph.xpos
        self._xquat = ph.xquat
        self._feet_bodies = [int(m.body(rb.feet[s].body).id) for s in ("left", "right")]
        self._sole_points = [self._x(np.asarray(rb.feet[s].points, dtype=float)) for s in ("left", "right")]
        self._sensordata = ph.sensordata
        self._force = ph.actuator_force
        if backend != "mujoco":
            self.rng = TorchDraws(seed, ph.device, ph.dtype)
            if self.reference is not None and getattr(self.reference, "backend", "numpy") != "torch":
                self.reference = _device_loader(self.reference, ph.device)
        # model constants in the backend's namespace (the same arrays on the mujoco backend)
        self.nominal_qpos, self.q_nominal = self._x(self.nominal_qpos), self._x(self.q_nominal)
        self.ctrl_lo, self.ctrl_hi = self._x(self.ctrl_lo), self._x(self.ctrl_hi)
        self.act_qpos, self.act_dof = self._x(self.act_qpos), self._x(self.act_dof)
        self._skill_choices_x = self._x(self.skill_choices)
        self._sensor = {k: (self._x(v) if isinstance(v, np.ndarray) else v) for k, v in self._sensor.items()}

        # domain randomization: per-simulation model fields
        if self.dr is not None:
            self._mass0 = self._x(m.body_mass.copy())
            self._inertia0 = self._x(m.body_inertia.copy())
            self._friction0 = self._x(m.geom_friction.copy())
            self._frictionloss0 = self._x(m.dof_frictionloss.copy())
            self._armature0 = self._x(m.dof_armature.copy())
            self._robot_bodies_x = self._x(self._robot_bodies)
            self._mass = ph.model_field("body_mass")
            self._inertia = ph.model_field("body_inertia")
            self._friction = ph.model_field("geom_friction")
            self._frictionloss = ph.model_field("dof_frictionloss")
            self._armature = ph.model_field("dof_armature")
            dmax = self.dr.action_delay_s[1]
            self._max_delay = int(math.floor(dmax / rb.timestep + 1e-9))
        else:
            self._max_delay = 0
        self._delay_depth = self._max_delay // self.substeps + 2

        # per-env state
        N = self.num_envs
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
        self.ref_frame = np.zeros(N, dtype=np.int64)  # MT: dataset frame the env tracks now
        self._ref_anchor = np.zeros((N, 3))  # MT: (x, y, yaw) placing the tracked clip loop's frame in the world
        self.skill_speed = self._skill_speeds() if self.cfg.target_vx_mode == "reference" else None
        if self.skill_speed is not None:
            self.skill_speed = self._x(self.skill_speed)
        if self.cfg.reference_tracking:
            self._init_tracking()
        # robot weight m g (N, nominal masses): normalises the energy term of the EC baseline
        self.robot_weight = float(m.body_mass[self._robot_bodies].sum() * np.linalg.norm(m.opt.gravity))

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

    def _x(self, a: Any, dtype: Any = None) -> Any:
        """A host array as an array of the physics backend (itself on the mujoco backend)."""
        xp = self.physics.xp
        if xp is np:
            return a if dtype is None else np.asarray(a, dtype=dtype)
        a = np.asarray(a)
        if dtype is None:
            dtype = self.physics.dtype if np.issubdtype(a.dtype, np.floating) else None
        return xp.asarray(a, dtype=dtype, device=self.physics.device)

    @staticmethod
    def _host(a: Any) -> np.ndarray:
        """A backend array as a host numpy copy (episode statistics, logs)."""
        return a.copy() if isinstance(a, np.ndarray) else a.detach().cpu().numpy()

    def _ids(self, mask: Any) -> Any:
        return self.xp.nonzero(mask)[0]

    def reset(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Reset every environment; ``(obs, value_obs)``."""
        self._reset_envs(self._rows)
        return self._to_torch(self._policy_obs()), self._to_torch(self._value_obs())

    def observations(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Current ``(obs, value_obs)`` without stepping."""
        return self._to_torch(self._policy_obs()), self._to_torch(self._value_obs())

    def amp_observation(self) -> Any:
        """Current discriminator windows ``(N, H*D + S)`` (float64 numpy; float32 torch on the warp backend)."""
        return amp_observation(self.amp_hist, self.skill, self.num_skills)

    # ------------------------------------------------------------------ commands, episode limit, readings
    def command(self) -> tuple[np.ndarray, np.ndarray]:
        """The commanded skill ids ``(N,)`` and target velocities ``(N, 2)`` (m/s, heading frame); host copies."""
        return self._host(self.skill), self._host(self.target_vel)

    def set_command(self, ids: Any, skill: Any = None, velocity: Any = None) -> None:
        """Command envs ``ids`` (an index array, a list or a slice): skill ids and/or target velocities ``(2,)``
        or ``(len(ids), 2)``; takes effect in the next observation. An MT env keeps tracking its clip until
        :meth:`restart_tracking`."""
        ids = ids if isinstance(ids, slice) else self._like(np.asarray(ids, dtype=np.int64))
        if skill is not None:
            self.skill[ids] = self._like(np.asarray(skill, dtype=np.int64))
        if velocity is not None:
            self.target_vel[ids] = self._like(np.asarray(velocity, dtype=float), float)

    def restrict_skills(self, skills: Sequence[int]) -> None:
        """Draw only these skill ids at resets from now on."""
        choices = np.asarray(list(skills), dtype=np.int64)
        if len(choices) == 0 or choices.min() < 0 or choices.max() >= self.num_skills:
            raise ValueError("skills must be ids in [0, num_skills)")
        self.skill_choices = choices
        self._skill_choices_x = self._x(choices)

    def set_episode_limit(self, steps: int) -> None:
        """Episodes time out after ``steps`` control steps (default: ``env.episode_length_s``)."""
        self.max_episode_steps = int(steps)

    def base_velocity(self) -> torch.Tensor:
        """``(N, 3)`` root linear velocity in the heading frame at the current state, float32 on ``device``
        (the numbers of the value observation; ``info["base_velocity"]`` is the same at a step's reached state)."""
        a, v = self.root_qpos, self.root_dof
        yaw = X.yaw_of_quat(X.normalize(self._qpos[:, a + 3:a + 7]))
        return self._to_torch(_rotate_z(self._qvel[:, v:v + 3], self.xp.cos(yaw), -self.xp.sin(yaw)))

    def foot_contacts(self) -> np.ndarray:
        """``(N, 2)`` bool: whether the left and right foot touch the ground (host copy)."""
        return self._host(self._sensordata[:, self._sensor["contact_feet"]] > 0)

    def step(self, actions: torch.Tensor | np.ndarray):
        """One control step of every environment (see the module docstring)."""
        xp = self.xp
        a = self._actions_in(actions)
        if tuple(a.shape) != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must be ({self.num_envs}, {self.num_actions}), got {tuple(a.shape)}")
        cfg = self.cfg
        a = xp.clip(a, -cfg.action_clip, cfg.action_clip)
        finite = xp.all(xp.isfinite(a), axis=1)
        if not bool(xp.all(finite)):
            raise PhysicsError("non-finite actions", self._host(self._ids(~finite)))
        raw_target = self.q_nominal + cfg.action_scale * a
        alpha = cfg.action_filter_alpha
        self.target = xp.clip(alpha * raw_target + (1.0 - alpha) * self.target, self.ctrl_lo, self.ctrl_hi)
        action_rate = ((a - self.prev_action) ** 2).sum(1)
        self.prev_action = a

        if self.dr is not None:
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
        v_heading = _rotate_z(qvel[:, self.root_dof:self.root_dof + 3], c, -s)  # base velocity, heading frame
        v_local_xy = v_heading[:, :2]
        velocity_error = xp.linalg.vector_norm(self.target_vel - v_local_xy, axis=1)
        task = task_reward(velocity_error)
        sd = self._sensordata
        foot_down = sd[:, self._sensor["contact_feet"]] > 0
        feet_contact = xp.any(foot_down, axis=1)
        # air time of each foot, and its value at the step the foot touches down (0 elsewhere)
        self.feet_air_time = self.feet_air_time + self.control_dt
        touchdown = foot_down & ~self._feet_down
        air_at_touchdown = xp.where(touchdown, self.feet_air_time, xp.zeros_like(self.feet_air_time))
        self.feet_air_time = xp.where(foot_down, xp.zeros_like(self.feet_air_time), self.feet_air_time)
        self._feet_down = foot_down
        tracking = None
        if cfg.reference_tracking:
            self._advance_tracking()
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
            "amp_obs": self._to_torch(amp_obs),
            # sum |tau qdot| (W): actuator force of the last substep, joint velocity at the reached state
            "power": self._to_torch(mechanical_power(self._force, qvel[:, self.act_dof])),
            "terminated": self._tensor(terminated),
            "task_reward": self._to_torch(task),
            "velocity_error": self._tensor(velocity_error),  # ||v* - v|| in the backend's precision
            "base_velocity": self._to_torch(v_heading),
            "feet_contact": self._tensor(feet_contact),
            "skill": self._tensor(self.skill, copy=True),
            "regularization": {k: self._to_torch(v) for k, v in self.regularization_errors(action_rate).items()},
            "air_time_at_touchdown": self._to_torch(air_at_touchdown),  # (N, 2) s; 0 without a touchdown
        }
        if tracking is not None:
            info["tracking"] = {k: self._to_torch(v) for k, v in tracking.items()}
        if timeouts.any():
            info["terminal_value_obs"] = self._to_torch(self._value_obs())
        done_ids = self._ids(dones)
        info["episode_length"] = self._host(self.episode_step[done_ids])
        info["episode_return"] = self._host(self.episode_return[done_ids])
        info["episode_skill"] = self._host(self.skill[done_ids])
        info["episode_timeout"] = self._host(timeouts[done_ids])
        if len(done_ids):
            self._reset_envs(done_ids)
        return (
            self._to_torch(self._policy_obs()),
            self._to_torch(self._value_obs()),
            info["task_reward"],
            self._tensor(dones),
            self._tensor(timeouts),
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

    def _actions_in(self, actions: torch.Tensor | np.ndarray) -> Any:
        """Actions as a backend array: float64 numpy (mujoco) or a float32 tensor on the physics device (warp)."""
        if self.xp is np:
            if isinstance(actions, torch.Tensor):
                return actions.detach().to("cpu", torch.float64).numpy()
            return np.asarray(actions, dtype=np.float64)
        return torch.as_tensor(actions).detach().to(self.physics.device, self.physics.dtype)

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
        yaw_, c, s = yaw if yaw is not None else _heading_quat_inv(quat)
        ori = self._orientation(quat, yaw_)
        lin = _rotate_z(qvel[:, self.root_dof:self.root_dof + 3], c, -s)
        ang = qvel[:, self.root_dof + 3:self.root_dof + 6]  # free joint: root body frame
        xp = self.xp
        value = xp.concat([ori, q, qd, self.prev_action[ids], lin, ang], axis=1)
        if noise and self.dr is not None:
            n = q.shape[0]
            d = self.dr
            q = q + self.rng.uniform(-d.noise_joint_pos, d.noise_joint_pos, tuple(q.shape))
            qd = qd + self.rng.uniform(-d.noise_joint_vel, d.noise_joint_vel, tuple(qd.shape))
            ori = ori + self.rng.uniform(-d.noise_orientation, d.noise_orientation, (n, ori.shape[1]))
            ori = X.normalize(ori)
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
            yaw = X.yaw_of_quat(quat) if yaw is None else yaw
            q = X.quat_mul(X.yaw_quat(-yaw), quat)
        return xp.where(q[:, :1] < 0, -q, q)

    def _tail(self) -> Any:
        xp = self.xp
        parts = [self.target_vel]
        if self.skill_obs:
            oh = xp.zeros((self.num_envs, self.num_skills), dtype=self.target_vel.dtype, device=self.physics.device)
            oh[self._rows, self.skill] = 1.0
            parts.append(oh)
        if self.cfg.reference_tracking:
            parts.append(self._ref_q[self._ref_next(self.ref_frame)] - self.q_nominal)
        return xp.concat(parts, axis=1)

    # ------------------------------------------------------------------ MT: phase-indexed reference
    def _init_tracking(self) -> None:
        """Reference tables of the MT baseline (per dataset frame) and the loop map of every clip.

        Per frame: actuated joints, their velocities, yaw-free root orientation, root angular velocity, root xy
        and yaw (the clip's own world frame), and the support share of each foot (:func:`support_share` of the
        clip's foot contacts). Per clip: the SE(2) map ``x -> R(dyaw) x + c`` taking the clip's first frame to
        the state after its last one, so that a looped clip's root trajectory continues where the last loop
        ended: from the dataset's ``cycles`` record (a ``[cycles]`` pack: the exact pose of frame ``stop``) or,
        for an uncut clip, the last frame moved on by one step of its root velocity and yaw rate.
        """
        if self.reference is None:
            raise ConfigError("env.reference_tracking needs the dataset (a reference loader)")
        ds = self.reference.dataset
        if getattr(ds, "foot_contact", None) is None:
            raise ConfigError("the MT contact-force term needs the dataset's foot_contact (packed before it existed: "
                              "pack the spec again)", ds.path)
        qpos, qvel = self._dataset_qpos(np.asarray(ds.qpos, dtype=float), np.asarray(ds.qvel, dtype=float))
        self._ref_q, self._ref_qd = qpos[:, self.act_qpos], qvel[:, self.act_dof]
        a, v = self.root_qpos, self.root_dof
        quat = R.normalize(qpos[:, a + 3:a + 7])
        self._ref_quat_h = self._orientation_heading(quat)
        self._ref_ang = qvel[:, v + 3:v + 6]
        self._ref_xy = qpos[:, a:a + 2].copy()
        self._ref_yaw = R.yaw_of_quat(quat)
        self._ref_support = support_share(np.asarray(ds.foot_contact, dtype=bool))
        starts, frames = np.asarray(ds.clip_offsets, dtype=np.int64), np.asarray(ds.clip_frames, dtype=np.int64)
        self._clip_start = np.repeat(starts, frames)  # per dataset frame: its clip's first frame and length
        self._clip_len = np.repeat(frames, frames)
        self._frame_clip = np.repeat(np.arange(len(starts)), frames)
        self._clips_of_skill = [np.flatnonzero(np.asarray(ds.clip_skill) == k) for k in range(self.num_skills)]
        self._clip_offsets, self._clip_frames = starts, frames
        cuts = {c["clip"]: c for c in (ds.cycles or {}).get("clips", [])}
        dt = 1.0 / float(ds.fps)

        def wrap(angle: float) -> float:
            return (angle + np.pi) % (2 * np.pi) - np.pi

        loop = np.zeros((len(starts), 3))  # (c_x, c_y, dyaw) of x -> R(dyaw) x + c
        for c, (st, n) in enumerate(zip(starts, frames)):
            p0, y0, last = self._ref_xy[st], self._ref_yaw[st], st + n - 1
            cut = cuts.get(str(ds.clip_names[c]))
            if cut is not None:
                dx, dy = cut["loop_displacement"]
                pb = p0 + np.array([np.cos(y0) * dx - np.sin(y0) * dy, np.sin(y0) * dx + np.cos(y0) * dy])
                dyaw = float(cut["loop_yaw"])
            else:
                pb = self._ref_xy[last] + dt * qvel[last, v:v + 2]
                rate = wrap(self._ref_yaw[last] - self._ref_yaw[last - 1]) if n > 1 else 0.0
                dyaw = float(wrap(self._ref_yaw[last] + rate - y0))
            cs, sn = np.cos(dyaw), np.sin(dyaw)
            loop[c] = (pb[0] - (cs * p0[0] - sn * p0[1]), pb[1] - (sn * p0[0] + cs * p0[1]), dyaw)
        self._clip_loop = loop
        legs = set(self.robot.groups.get("legs", self.joints))
        self._lower = np.array([j in legs for j in self.joints])

    def _ref_next(self, frame: np.ndarray) -> np.ndarray:
        """The next frame of each env's clip, looping at the clip's end."""
        st = self._clip_start[frame]
        return st + (frame - st + 1) % self._clip_len[frame]

    def _anchor_tracking(self, ids: np.ndarray, qpos: np.ndarray) -> None:
        """Align the tracked clip of envs ``ids`` to their state ``qpos`` (rows of ``ids``): the SE(2) map that
        takes the reference frame's root xy and yaw onto the env's root xy and yaw."""
        f = self.ref_frame[ids]
        a = self.root_qpos
        th = R.yaw_of_quat(R.normalize(qpos[:, a + 3:a + 7])) - self._ref_yaw[f]
        c, s = np.cos(th), np.sin(th)
        p = self._ref_xy[f]
        self._ref_anchor[ids, 0] = qpos[:, a] - (c * p[:, 0] - s * p[:, 1])
        self._ref_anchor[ids, 1] = qpos[:, a + 1] - (s * p[:, 0] + c * p[:, 1])
        self._ref_anchor[ids, 2] = th

    def _advance_tracking(self) -> None:
        """One reference frame on; an env whose clip loops composes its anchor with the clip's loop map."""
        f = self.ref_frame
        nxt = self._ref_next(f)
        w = np.flatnonzero(nxt <= f)
        if len(w):
            lp = self._clip_loop[self._frame_clip[f[w]]]
            th = self._ref_anchor[w, 2]
            c, s = np.cos(th), np.sin(th)
            self._ref_anchor[w, 0] += c * lp[:, 0] - s * lp[:, 1]
            self._ref_anchor[w, 1] += s * lp[:, 0] + c * lp[:, 1]
            self._ref_anchor[w, 2] = th + lp[:, 2]
        self.ref_frame = nxt

    def restart_tracking(self, ids: Sequence[int]) -> None:
        """MT: track a random clip of each env's current skill from its first frame, aligned to the env's current
        root pose (after ``skill`` was changed from outside, e.g. by ``trainer eval`` or a schedule)."""
        ids = np.asarray(ids, dtype=np.int64)
        for k in ids:
            self.ref_frame[k] = self._clip_offsets[self.rng.choice(self._clips_of_skill[self.skill[k]])]
        self._anchor_tracking(ids, self._qpos[ids])

    def reference_position(self) -> np.ndarray:
        """MT: ``(N, 2)`` world xy of the reference root at ``ref_frame`` (the anchored, looped clip trajectory)."""
        p = self._ref_xy[self.ref_frame]
        t = self._ref_anchor
        c, s = np.cos(t[:, 2]), np.sin(t[:, 2])
        return np.stack([t[:, 0] + c * p[:, 0] - s * p[:, 1], t[:, 1] + s * p[:, 0] + c * p[:, 1]], axis=1)

    def foot_forces(self) -> np.ndarray:
        """``(N, 2)`` vertical ground contact force on the left and right foot over the robot's weight ``m g``
        (nominal masses), from the last physics substep's contacts."""
        return np.abs(self._sensordata[:, self._sensor["contact_force_feet"] + 2]) / self.robot_weight

    @staticmethod
    def _orientation_heading(quat: np.ndarray) -> np.ndarray:
        q = R.quat_mul(R.yaw_quat(-R.yaw_of_quat(quat)), quat)
        return np.where(q[:, :1] < 0, -q, q)

    def tracking_errors(self, quat: np.ndarray, v_local_xy: np.ndarray) -> dict[str, np.ndarray]:
        """Squared errors ``(N,)`` of the MT terms (:data:`TRACKING_TERMS`) at the current state vs ``ref_frame``.

        ``position``: root xy against :meth:`reference_position` (m^2); ``contact_force``:
        :func:`trainer.rewards.contact_force_error` of :meth:`foot_forces` against the reference frame's
        support shares (0 with the robot's whole weight on the reference's stance feet, shared equally).
        """
        f = self.ref_frame
        q, qd = self._qpos[:, self.act_qpos], self._qvel[:, self.act_dof]
        dq = q - self._ref_q[f]
        qh = self._orientation_heading(quat)
        dot = np.abs((qh * self._ref_quat_h[f]).sum(axis=1)).clip(max=1.0)
        ang = self._qvel[:, self.root_dof + 3:self.root_dof + 6]
        xy = self._qpos[:, self.root_qpos:self.root_qpos + 2]
        return {
            "q_lower": (dq[:, self._lower] ** 2).sum(1),
            "q_upper": (dq[:, ~self._lower] ** 2).sum(1),
            "qdot": ((qd - self._ref_qd[f]) ** 2).sum(1),
            "position": ((xy - self.reference_position()) ** 2).sum(1),
            "velocity": ((self.target_vel - v_local_xy) ** 2).sum(1),
            "orientation": (2.0 * np.arccos(dot)) ** 2,  # roll/pitch angle between root and reference (yaw-free)
            "angular_velocity": ((ang - self._ref_ang[f]) ** 2).sum(1),
            "torque": (self._force ** 2).sum(1),
            "contact_force": contact_force_error(self.foot_forces(), self._ref_support[f]),
        }

    def _policy_obs(self) -> Any:
        return self.xp.concat([self.xp.reshape(self.pol_hist, (self.num_envs, -1)), self._tail()], axis=1)

    def _value_obs(self) -> Any:
        return self.xp.concat([self.xp.reshape(self.val_hist, (self.num_envs, -1)), self._tail()], axis=1)

    def _to_torch(self, x: Any) -> torch.Tensor:
        """float32 tensor on ``device`` (numpy: one host copy; a device tensor of the warp backend: as is)."""
        if isinstance(x, np.ndarray):
            return self._dev(torch.from_numpy(x.astype(np.float32)))
        return x.to(self.device, torch.float32)

    def _tensor(self, x: Any, copy: bool = False) -> torch.Tensor:
        """A bool/int backend array as a tensor on ``device``, dtype kept."""
        if isinstance(x, np.ndarray):
            return self._dev(torch.from_numpy(x.copy() if copy else x))
        return (x.clone() if copy else x).to(self.device)

    def _dev(self, t: torch.Tensor) -> torch.Tensor:
        return t if self.device.type == "cpu" else t.to(self.device)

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

    def _like(self, a: Any, dtype: Any = None) -> Any:
        """``a`` (host or device array) as an array of the backend, float arrays in the backend's float dtype."""
        if self.xp is np:
            return np.asarray(a, dtype=dtype)
        t = torch.as_tensor(a, device=self.physics.device)
        return t.to(self.physics.dtype) if dtype is float else t

    def _reset_envs(self, ids: np.ndarray, rsi: np.ndarray | None = None) -> None:
        """Reset envs ``ids``; ``rsi`` (bool per id) forces the reference/nominal choice."""
        xp = self.xp
        ids = self._like(ids)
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
        rsi = self._like(rsi)
        if self.dr is not None:
            self._randomize_model(ids)

        qpos = xp.tile(self.nominal_qpos, (n, 1))
        qvel = xp.zeros((n, m.nv), dtype=qpos.dtype, device=self.physics.device)
        r = self._ids(rsi)
        ref = None
        if len(r):
            ref = self.reference.states(len(r), skill=self._host(self.skill[ids[r]]))
            qpos[r], qvel[r] = self._dataset_qpos(self._like(ref.qpos, float), self._like(ref.qvel, float))
            qpos[r, self.root_qpos:self.root_qpos + 2] = 0.0
        self.reference_frame[ids] = -1
        if len(r):
            self.reference_frame[ids[r]] = self._like(ref.frame)
        if cfg.reference_tracking:  # MT: RSI envs track from their frame, the others from a clip's start
            for k in np.flatnonzero(~rsi):
                c = rng.choice(self._clips_of_skill[self.skill[ids[k]]])
                self.ref_frame[ids[k]] = self._clip_offsets[c]
            if len(r):
                self.ref_frame[ids[r]] = np.asarray(ref.frame)
        a, v = self.root_qpos, self.root_dof
        if cfg.random_heading:
            yaw = rng.uniform(-np.pi, np.pi, n)
            qpos[:, a + 3:a + 7] = X.normalize(X.quat_mul(X.yaw_quat(yaw), qpos[:, a + 3:a + 7]))
            qvel[:, v:v + 3] = _rotate_z(qvel[:, v:v + 3], xp.cos(yaw), xp.sin(yaw))  # world-frame linear velocity
        if cfg.reference_tracking:
            self._anchor_tracking(ids, qpos)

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
            hist[r] = self._like(ref.feature_history, float)[:, -self.amp_history:]
        self.amp_hist[ids] = hist
        quat = qpos[:, a + 3:a + 7]
        pol, val = self._frames(ids, quat, noise=True)
        self.pol_hist[ids] = pol[:, None]
        self.val_hist[ids] = val[:, None]
        self.episode_step[ids] = 0
        self.episode_return[ids] = 0.0
        self.feet_air_time[ids] = 0.0
        self._feet_down[ids] = True
        if self.dr is not None:
            lo, hi = self.dr.action_delay_s
            delay = xp.astype(xp.floor(rng.uniform(lo, hi, n) / self.robot.timestep + 1e-9), xp.int64)
            self.delay[ids] = xp.clip(delay, 0, self._max_delay)
            self.push_countdown[ids] = self._push_interval(n)

    def reset_to(self, ids: Sequence[int], rsi: bool) -> None:
        """Reset ``ids`` from reference states (``rsi=True``) or the nominal pose (tests and tools)."""
        ids = self._like(np.asarray(ids, dtype=np.int64))
        self._reset_envs(ids, self._like(np.full(len(ids), bool(rsi))))

    def set_state(self, ids: Sequence[int], qpos: np.ndarray, qvel: np.ndarray | None = None,
                  continue_history: bool = False) -> None:
        """Overwrite the state of ``ids`` (this model's layout) and recompute derived quantities and histories.

        By default the histories restart at the new state (its velocity features 0, as for a robot at rest);
        ``continue_history`` treats the new state as the next control step instead: its features, with
        velocities differenced from the previous state, are shifted into the AMP history as
        :meth:`step` does (a kinematic replay through the environment's own feature path).
        """
        ids = self._like(np.asarray(ids, dtype=np.int64))
        self._qpos[ids] = self._like(qpos, float)
        self._qvel[ids] = 0.0 if qvel is None else self._like(qvel, float)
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
    def _push_interval(self, n: int) -> Any:
        xp = self.xp
        lo, hi = self.dr.push_interval_s
        return xp.astype(xp.clip(xp.round(self.rng.uniform(lo, hi, n) / self.control_dt), 1, None), xp.int64)

    def _apply_pushes(self) -> None:
        self.push_countdown -= 1
        ids = self._ids(self.push_countdown <= 0)
        if len(ids) == 0:
            return
        lo, hi = self.dr.push_velocity
        v = self.root_dof
        self._qvel[ids, v:v + 2] += self.rng.uniform(lo, hi, (len(ids), 2))
        self.push_countdown[ids] = self._push_interval(len(ids))
        self.physics.forward(ids)

    def _randomize_model(self, ids: Any) -> None:
        xp, d, rng, n = self.xp, self.dr, self.rng, len(ids)
        bodies = self._robot_bodies_x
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

    # ------------------------------------------------------------------ state for checkpoints
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue bit-identically (simulation rows, histories, RNG)."""
        copy = (lambda a: a.copy() if isinstance(a, np.ndarray) else a.clone())  # MT tables stay numpy
        return {
            "sim_state": self.physics.get_state(),
            "arrays": {k: copy(getattr(self, k)) for k in (
                "skill", "target_vel", "episode_step", "episode_return", "target", "prev_action", "delay",
                "_target_hist", "push_countdown", "pol_hist", "val_hist", "amp_hist", "_warn_count",
                "reference_frame", "termination_counts", "ref_frame", "_ref_anchor", "feet_air_time", "_feet_down")},
            "model_fields": None if self.dr is None else {
                k: copy(getattr(self, k)) for k in ("_mass", "_inertia", "_friction", "_frictionloss", "_armature")},
            "rng": self.rng.bit_generator.state,
            "reference_rng": None if self.reference is None else self.reference.rng.bit_generator.state,
            "total_steps": self.total_steps,
            # the state one control step ago (velocity features difference against it)
            "feature_prev": None if self._feat_prev is None else {
                k: copy(getattr(self._feat_prev, k)) for k in FeatureState.FIELDS},
        }

    def set_state_dict(self, state: dict[str, Any]) -> None:
        for k, v in state["arrays"].items():
            dst = getattr(self, k)
            dst[...] = v if isinstance(dst, np.ndarray) else self._like(v)
        if self.dr is not None and state["model_fields"] is not None:
            for k, v in state["model_fields"].items():
                getattr(self, k)[...] = v if self.xp is np else self._like(v)
        self.physics.set_state(state["sim_state"])  # recomputes constants and derived fields
        self.rng.bit_generator.state = state["rng"]
        if self.reference is not None and state["reference_rng"] is not None:
            self.reference.rng.bit_generator.state = state["reference_rng"]
        self.total_steps = int(state["total_steps"])
        prev = state.get("feature_prev")
        if prev is None:  # a checkpoint from before the difference operator: restart the velocities
            self._feat_prev = None
        else:
            self._feat_prev = FeatureState(**{k: v.copy() if self.xp is np else self._like(v)
                                              for k, v in prev.items()})

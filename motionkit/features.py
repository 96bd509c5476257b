"""Discriminator features: THE one implementation, shared by the packer and the trainer's environment.

The AMP discriminator must see reference data and policy data through exactly
the same function, or it learns to tell them apart by their implementation
instead of by their motion. So both sides go through this module:

    reference clip ----state_from_qpos (FK)--\\
                                               >-- FeatureState --compute_features--> (N, D) rows
    MuJoCo (env) ---state_from_arrays---------/    (+ the state   --amp_observation--> (N, H*D + S) AMP windows
                    (batched qpos/xpos, MuJoCo C or Warp)           one control step earlier)

One velocity operator. Every velocity feature (joint_vel, feet_vel_local, root_lin_vel_local,
root_ang_vel_local) is the BACKWARD DIFFERENCE of two consecutive control-rate (30 Hz) states,
``(x(t) - x(t-1)) / dt``, computed by :func:`compute_features` from the state at t and the state one
step earlier, which both sides have: the packer from consecutive clip frames (:func:`sequence_features`),
the environment from the state it reached and the one before. Neither side's own velocity (MuJoCo's
instantaneous ``qvel``, the clip's central differences) enters a feature: at 30 Hz those differ by
1.5-6x at light joints, which a discriminator separates trivially. Angular velocity is the rotation
vector of ``q(t) q(t-1)^-1`` over dt.

A :class:`FeatureSpec` is built from a :class:`~motionkit.robot.RobotSpec` and
an ordered list of feature-set names (:data:`FEATURES`); its
:class:`FeatureLayout` names every column (group, slice, unit, frame). The
layout is written into every packed dataset so a reader can check that its
own features line up column for column.

Conventions: SI units; world Z up; quaternions wxyz; "local" = the robot's
heading frame (origin at the root body, rotated by the root's yaw only, see
:func:`motionkit.retarget.post.heading_frame`). Every function here
that computes features is array-namespace generic (numpy on the host, torch
tensors on any device, :mod:`motionkit.array_ops`). Joint features use the
ACTUATED joints in actuator order (what the policy commands); passive
closed-chain joints are not features. Feet and hands are the origins of the
bodies named in robot.toml ``[feet]`` / ``[hands]`` (left, right).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from motionkit import array_ops as X
from motionkit.errors import ConfigError
from motionkit.robot import RobotSpec

SIDES = ("left", "right")
XYZ = ("x", "y", "z")

# The paper's discriminator observation (Piseno et al., III-A): joint positions,
# joint velocities, feet and hand positions in the local frame. BHL adds
# feet_vel_local (section IV-B).
PAPER_FEATURES = ("joint_pos", "joint_vel", "feet_pos_local", "hands_pos_local")
PAPER_HISTORY = 3


# --------------------------------------------------------------------------- state


@dataclass
class FeatureState:
    """Robot positions both sides have, time/batch-first ``(N, ...)``. World frame, SI units.

    ``joint_pos`` holds the ACTUATED joints in actuator order. Velocities are not part of a state: a
    velocity feature is the difference of two states (module docstring).
    """

    root_pos: np.ndarray  # (N, 3) m
    root_quat: np.ndarray  # (N, 4) wxyz
    joint_pos: np.ndarray  # (N, J) rad (m for slide joints)
    feet_pos: np.ndarray  # (N, 2, 3) m, foot body origins (left, right)
    hands_pos: np.ndarray  # (N, H, 3) m, hand body origins (H = 0 without arms)

    FIELDS = ("root_pos", "root_quat", "joint_pos", "feet_pos", "hands_pos")

    @property
    def num(self) -> int:
        return int(self.root_pos.shape[0])

    def take(self, rows: Any) -> "FeatureState":
        """The states of ``rows`` (an index array or slice), as copies."""
        xp = X.namespace(self.root_pos)
        return FeatureState(**{k: xp.asarray(getattr(self, k)[rows], copy=True) for k in self.FIELDS})

    def assign(self, rows: Any, other: "FeatureState") -> None:
        """Overwrite the states of ``rows`` with ``other`` (same field shapes past the first axis)."""
        for k in self.FIELDS:
            getattr(self, k)[rows] = getattr(other, k)


# --------------------------------------------------------------------------- feature sets


@dataclass(frozen=True)
class _Step:
    """What a feature is computed from: the state at t, the state at t-1 and the step ``dt`` (s)."""

    now: FeatureState
    prev: FeatureState | None
    dt: float | None
    heading: tuple[Any, Any]  # (cos, sin) of the root yaw at t

    def diff(self, name: str) -> Any:
        """Backward difference ``(x(t) - x(t-1)) / dt`` of state field ``name``."""
        if self.prev is None or self.dt is None:
            raise ValueError("velocity features need the state one control step earlier and dt "
                             "(compute_features(state, spec, previous=..., dt=...))")
        return (getattr(self.now, name) - getattr(self.prev, name)) / self.dt

    def angular_velocity(self) -> Any:
        """World angular velocity (N, 3): rotation vector of ``q(t) q(t-1)^-1`` over dt."""
        if self.prev is None or self.dt is None:
            raise ValueError("root_ang_vel_local needs the state one control step earlier and dt")
        return rotation_vector(self.now.root_quat, self.prev.root_quat) / self.dt


@dataclass(frozen=True)
class _FeatureDef:
    unit: str
    frame: str
    doc: str
    columns: Callable[["FeatureSpec"], list[str]]
    compute: Callable[[_Step], Any]  # -> (N, width)
    velocity: bool = False  # a backward difference of two states


def rotation_vector(q: Any, q_prev: Any) -> Any:
    """Rotation vectors (N, 3), world frame, of the rotations taking ``q_prev`` to ``q`` (wxyz, (N, 4))."""
    xp = X.namespace(q)
    conj = xp.concat([q_prev[:, :1], -q_prev[:, 1:]], axis=1)
    d = X.quat_mul(X.normalize(q), X.normalize(conj))
    d = xp.where(d[:, :1] < 0, -d, d)
    v = d[:, 1:]
    n = xp.linalg.vector_norm(v, axis=1)
    angle = 2.0 * xp.atan2(n, d[:, 0])
    scale = xp.where(n > 1e-12, angle / xp.where(n > 1e-12, n, xp.ones_like(n)), 2.0 * xp.ones_like(n))
    return v * scale[:, None]


def _to_heading(v: Any, heading: tuple[Any, Any]) -> Any:
    """World vectors ``(N, ..., 3)`` into the heading frame (rotation by minus the root yaw)."""
    c, s = heading
    return X.rotate_z(v, c, -s)


def _points_local(points: Any, state: FeatureState, heading: tuple[Any, Any]) -> Any:
    """Points ``(N, K, 3)`` relative to the root, in the heading frame, flattened ``(N, 3K)``."""
    xp = X.namespace(points)
    rel = points - state.root_pos[:, None, :]
    return xp.reshape(_to_heading(rel, heading), (state.num, -1))


def _vectors_local(vectors: Any, heading: tuple[Any, Any]) -> Any:
    xp = X.namespace(vectors)
    return xp.reshape(_to_heading(vectors, heading), (vectors.shape[0], -1))


def _xyz(names: Sequence[str]) -> list[str]:
    return [f"{n}.{a}" for n in names for a in XYZ]


FEATURES: dict[str, _FeatureDef] = {
    "joint_pos": _FeatureDef(
        "rad (m for slide joints)", "joint", "actuated joint positions, actuator order",
        lambda fs: list(fs.joints), lambda st: st.now.joint_pos),
    "joint_vel": _FeatureDef(
        "rad/s (m/s for slide joints)", "joint",
        "actuated joint velocities, actuator order: backward difference of joint_pos over one control step",
        lambda fs: list(fs.joints), lambda st: st.diff("joint_pos"), velocity=True),
    "feet_pos_local": _FeatureDef(
        "m", "heading", "foot body origins (left, right) relative to the root, heading frame",
        lambda fs: _xyz(SIDES), lambda st: _points_local(st.now.feet_pos, st.now, st.heading)),
    "hands_pos_local": _FeatureDef(
        "m", "heading", "hand body origins (left, right) relative to the root, heading frame",
        lambda fs: _xyz(fs.hand_sides), lambda st: _points_local(st.now.hands_pos, st.now, st.heading)),
    "feet_vel_local": _FeatureDef(
        "m/s", "heading", "world velocity of the foot body origins (backward difference of their world "
        "positions over one control step), rotated into the heading frame at t",
        lambda fs: _xyz(SIDES), lambda st: _vectors_local(st.diff("feet_pos"), st.heading), velocity=True),
    "root_height": _FeatureDef(
        "m", "world", "root body origin height above the floor (z = 0)",
        lambda fs: ["z"], lambda st: st.now.root_pos[:, 2:3]),
    "root_lin_vel_local": _FeatureDef(
        "m/s", "heading", "root linear velocity (backward difference of root_pos), heading frame at t",
        lambda fs: list(XYZ), lambda st: _to_heading(st.diff("root_pos"), st.heading), velocity=True),
    "root_ang_vel_local": _FeatureDef(
        "rad/s", "heading", "root angular velocity (rotation vector of q(t) q(t-1)^-1 over dt), heading frame at t",
        lambda fs: list(XYZ), lambda st: _to_heading(st.angular_velocity(), st.heading), velocity=True),
    "gravity_local": _FeatureDef(
        "1", "root body", "unit gravity direction (0, 0, -1) in the root body frame (tilt)",
        lambda fs: list(XYZ),
        lambda st: _gravity_local(st.now.root_quat)),
}

# How every velocity feature is computed (written into packed datasets; see the module docstring)
VELOCITY_OPERATOR = "backward difference of consecutive control-step states"


def _gravity_local(quat: Any) -> Any:
    """Unit gravity (0, 0, -1) in the frame of the root quaternions ``(N, 4)``: minus row 3 of R(q)."""
    xp = X.namespace(quat)
    w, x, y, z = (X.normalize(quat)[:, i] for i in range(4))
    return xp.stack([-2.0 * (x * z - w * y), -2.0 * (y * z + w * x), -(1.0 - 2.0 * (x * x + y * y))], axis=1)


# --------------------------------------------------------------------------- layout


@dataclass(frozen=True)
class FeatureGroup:
    """One feature set's columns ``[start, stop)`` in a feature row."""

    name: str
    start: int
    stop: int
    unit: str
    frame: str
    columns: tuple[str, ...]

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)

    @property
    def width(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True)
class FeatureLayout:
    """Column layout of a feature row: ``groups`` in order, ``dim`` columns in all."""

    groups: tuple[FeatureGroup, ...]

    @property
    def dim(self) -> int:
        return self.groups[-1].stop if self.groups else 0

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.groups)

    def group(self, name: str) -> FeatureGroup:
        for g in self.groups:
            if g.name == name:
                return g
        raise KeyError(f"no feature group '{name}' (have: {', '.join(self.names)})")

    def __contains__(self, name: object) -> bool:
        return name in self.names

    @property
    def column_names(self) -> list[str]:
        """Every column as ``group/column``, e.g. ``joint_pos/left_knee_joint``, ``feet_pos_local/left.x``."""
        return [f"{g.name}/{c}" for g in self.groups for c in g.columns]

    def as_list(self) -> list[tuple[str, slice, str]]:
        """``[(name, slice, unit), ...]`` per column group."""
        return [(g.name, g.slice, g.unit) for g in self.groups]

    def joint_columns(self, joints: Sequence[str],
                      groups: Sequence[str] = ("joint_pos", "joint_vel")) -> dict[str, np.ndarray]:
        """Column indices of ``joints`` in each joint feature group present in ``groups``."""
        out = {}
        for gname in groups:
            if gname not in self:
                continue
            g = self.group(gname)
            idx = []
            for j in joints:
                if j not in g.columns:
                    raise KeyError(f"joint '{j}' is not a column of {gname}")
                idx.append(g.start + g.columns.index(j))
            out[gname] = np.array(idx, dtype=np.int64)
        return out

    def to_json(self) -> str:
        return json.dumps([
            {"name": g.name, "start": g.start, "stop": g.stop, "unit": g.unit, "frame": g.frame,
             "columns": list(g.columns)} for g in self.groups
        ])

    @classmethod
    def from_json(cls, text: str) -> "FeatureLayout":
        items = json.loads(text)
        return cls(tuple(
            FeatureGroup(d["name"], int(d["start"]), int(d["stop"]), d["unit"], d["frame"], tuple(d["columns"]))
            for d in items
        ))


# --------------------------------------------------------------------------- spec


@dataclass
class _ModelIndex:
    root_qpos: int
    root_dof: int
    joint_qpos: np.ndarray
    joint_dof: np.ndarray
    feet: np.ndarray
    hands: np.ndarray
    root_body: int
    feet_roots: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    _on_device: dict[str, dict[str, Any]] = field(default_factory=dict, repr=False)

    def arrays_like(self, x: Any) -> dict[str, Any]:
        """The index arrays as integer arrays of ``x``'s namespace and device (cached per device)."""
        if isinstance(x, np.ndarray):
            return {k: getattr(self, k) for k in ("joint_qpos", "joint_dof", "feet", "hands", "feet_roots")}
        key = str(x.device)
        hit = self._on_device.get(key)
        if hit is None:
            xp = X.namespace(x)
            hit = {k: xp.asarray(getattr(self, k), device=x.device)
                   for k in ("joint_qpos", "joint_dof", "feet", "hands", "feet_roots")}
            self._on_device[key] = hit
        return hit


@dataclass
class FeatureSpec:
    """Which features of which robot, and where every column lives. Build with :meth:`build`."""

    robot: str
    features: tuple[str, ...]
    joints: tuple[str, ...]  # actuated joints, actuator order
    root_body: str
    feet_bodies: tuple[str, str]
    hand_bodies: tuple[str, ...]
    hand_sides: tuple[str, ...]
    layout: FeatureLayout
    _index_cache: dict[int, tuple[Any, _ModelIndex]] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def build(cls, robot: RobotSpec, features: Sequence[str] = PAPER_FEATURES) -> "FeatureSpec":
        """Feature spec of ``robot`` for the ordered feature-set names ``features`` (see :data:`FEATURES`)."""
        features = tuple(features)
        if not features:
            raise ConfigError("the feature list is empty")
        unknown = [f for f in features if f not in FEATURES]
        if unknown:
            raise ConfigError(f"unknown feature(s) {unknown} (known: {', '.join(FEATURES)})")
        dup = sorted({f for f in features if features.count(f) > 1})
        if dup:
            raise ConfigError(f"feature(s) listed twice: {dup}")
        hand_sides = tuple(s for s in SIDES if s in robot.hands)
        if "hands_pos_local" in features and not hand_sides:
            raise ConfigError(f"robot {robot.name} has no hands ([hands] is empty in its robot.toml); "
                              "remove 'hands_pos_local' from the features")
        fs = cls(
            robot=robot.name,
            features=features,
            joints=tuple(robot.actuated_joints),
            root_body=robot.root_body,
            feet_bodies=(robot.feet["left"].body, robot.feet["right"].body),
            hand_bodies=tuple(robot.hands[s] for s in hand_sides),
            hand_sides=hand_sides,
            layout=FeatureLayout(()),
        )
        groups = []
        start = 0
        for name in features:
            d = FEATURES[name]
            cols = tuple(d.columns(fs))
            groups.append(FeatureGroup(name, start, start + len(cols), d.unit, d.frame, cols))
            start += len(cols)
        fs.layout = FeatureLayout(tuple(groups))
        return fs

    @property
    def dim(self) -> int:
        return self.layout.dim

    @property
    def has_velocity(self) -> bool:
        """Whether some feature is a velocity (needs the previous state)."""
        return any(FEATURES[f].velocity for f in self.features)

    def velocity_columns(self) -> np.ndarray:
        """Boolean mask ``(dim,)`` of the velocity features' columns."""
        mask = np.zeros(self.dim, dtype=bool)
        for g in self.layout.groups:
            mask[g.slice] = FEATURES[g.name].velocity
        return mask

    def index(self, model: mujoco.MjModel) -> _ModelIndex:
        """qpos/dof addresses and body ids in ``model``, looked up by name (robot model or scene model alike)."""
        key = id(model)
        hit = self._index_cache.get(key)
        if hit is not None and hit[0] is model:
            return hit[1]

        def body(name: str) -> int:
            b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
            if b < 0:
                raise ConfigError(f"model has no body '{name}' (robot {self.robot})")
            return b

        def joint(name: str) -> int:
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j < 0:
                raise ConfigError(f"model has no joint '{name}' (robot {self.robot})")
            return j

        rb = body(self.root_body)
        rj = model.body_jntadr[rb]
        if rj < 0 or model.jnt_type[rj] != mujoco.mjtJoint.mjJNT_FREE:
            raise ConfigError(f"root body '{self.root_body}' has no free joint")
        jids = [joint(j) for j in self.joints]
        idx = _ModelIndex(
            root_qpos=int(model.jnt_qposadr[rj]),
            root_dof=int(model.jnt_dofadr[rj]),
            joint_qpos=np.array([model.jnt_qposadr[j] for j in jids], dtype=np.int64),
            joint_dof=np.array([model.jnt_dofadr[j] for j in jids], dtype=np.int64),
            feet=np.array([body(b) for b in self.feet_bodies], dtype=np.int64),
            hands=np.array([body(b) for b in self.hand_bodies], dtype=np.int64),
            root_body=rb,
        )
        idx.feet_roots = np.asarray(model.body_rootid[idx.feet], dtype=np.int64)
        self._index_cache[key] = (model, idx)
        return idx

    def describe(self) -> dict[str, Any]:
        return {"robot": self.robot, "features": list(self.features), "joints": list(self.joints),
                "feet_bodies": list(self.feet_bodies), "hand_bodies": list(self.hand_bodies), "dim": self.dim}


# --------------------------------------------------------------------------- compute


def compute_features(state: FeatureState, spec: FeatureSpec, previous: FeatureState | None = None,
                     dt: float | None = None) -> Any:
    """Feature rows ``(N, spec.dim)`` of the states ``state``, columns as in ``spec.layout``.

    ``previous`` holds the same N states one control step (``dt`` s) earlier; velocity features are the
    backward differences between the two (module docstring), so they need both.

    Array-namespace generic: numpy state arrays give float64 numpy rows, torch
    tensors give rows of their dtype on their device (the MuJoCo Warp backend).
    """
    n = state.num
    if tuple(state.joint_pos.shape) != (n, len(spec.joints)):
        raise ValueError(f"joint_pos must be (N, {len(spec.joints)}) for robot {spec.robot}, got "
                         f"{tuple(state.joint_pos.shape)}")
    if previous is not None and previous.num != n:
        raise ValueError(f"previous has {previous.num} states, state has {n}")
    xp = X.namespace(state.root_quat)
    yaw = X.yaw_of_quat(state.root_quat)
    step = _Step(state, previous, dt, (xp.cos(yaw), xp.sin(yaw)))
    if xp is np:
        out = np.empty((n, spec.dim))
        for g in spec.layout.groups:
            out[:, g.slice] = FEATURES[g.name].compute(step)
        return out
    return xp.concat([FEATURES[g.name].compute(step) for g in spec.layout.groups], axis=1)


def sequence_features(states: FeatureState, spec: FeatureSpec, dt: float) -> np.ndarray:
    """Feature rows ``(T, D)`` of a time series of states ``dt`` apart (a clip's frames).

    Row t's velocities difference frames t and t-1; row 0, which has no earlier frame, takes row 1's
    velocities (no AMP window contains row 0: windows end at t >= history, see motionkit.pack).
    """
    T = states.num
    if T < 2:
        raise ValueError(f"a feature sequence needs at least 2 frames, got {T}")
    prev = states.take(np.concatenate([[0], np.arange(T - 1)]))
    rows = compute_features(states, spec, prev, dt)
    vel = spec.velocity_columns()
    rows[0, vel] = rows[1, vel]
    return rows


def amp_observation(feature_history: np.ndarray, skill: np.ndarray | int | None, num_skills: int) -> np.ndarray:
    """AMP discriminator observations from feature histories: ``[f(t-H+1), ..., f(t), one-hot(skill)]``.

    ``feature_history`` is ``(N, H, D)``, oldest step first; ``skill`` holds skill
    ids ``(N,)`` (or one id for all). With ``num_skills == 0`` no one-hot is
    appended. The packer builds every stored window with this function; an
    environment must use it too.
    """
    if not hasattr(feature_history, "__dlpack__") or isinstance(feature_history, np.ndarray):
        fh = np.asarray(feature_history)
        n, h, d = fh.shape
        out = np.zeros((n, h * d + num_skills), dtype=fh.dtype)
        out[:, : h * d] = fh.reshape(n, h * d)
        if num_skills:
            ids = np.broadcast_to(np.asarray(skill, dtype=np.int64), (n,))
            if ids.size and (ids.min() < 0 or ids.max() >= num_skills):
                raise ValueError(f"skill ids must be in [0, {num_skills})")
            out[np.arange(n), h * d + ids] = 1
        return out
    xp = X.namespace(feature_history)  # device tensors (MuJoCo Warp): the same layout, no host round trip
    fh = feature_history
    n, h, d = fh.shape
    parts = [xp.reshape(fh, (n, h * d))]
    if num_skills:
        ids = xp.asarray(skill, device=fh.device)
        parts.append(xp.astype(ids[:, None] == xp.arange(num_skills, device=fh.device)[None], fh.dtype))
    return xp.concat(parts, axis=1)


# --------------------------------------------------------------------------- state builders


def state_from_clip(clip: Any, spec: FeatureSpec) -> FeatureState:
    """States of every frame of a :class:`~motionkit.clip.RobotClip` from its stored position arrays
    (``root_pos``, ``root_quat``, ``joint_pos`` picked by name, ``feet_pos_world``, ``hands_pos_world``).

    The packer uses :func:`state_from_qpos` (forward kinematics of the clip's ``qpos``, the environment's
    path); this reads the clip's own arrays, which agree with it to float precision (tests/test_features.py).
    """
    from motionkit.errors import SchemaError

    if clip.robot != spec.robot:
        raise SchemaError(f"clip '{clip.clip}' is of robot {clip.robot}, not {spec.robot}")
    names = list(clip.joint_names)
    missing = [j for j in spec.joints if j not in names]
    if missing:
        raise SchemaError(f"clip '{clip.clip}' lacks actuated joint(s) {missing}")
    cols = np.array([names.index(j) for j in spec.joints], dtype=np.int64)
    if clip.hands_pos_world.shape[1] != len(spec.hand_bodies):
        raise SchemaError(f"clip '{clip.clip}' has {clip.hands_pos_world.shape[1]} hands, robot {spec.robot} "
                          f"has {len(spec.hand_bodies)}")
    return FeatureState(
        root_pos=np.asarray(clip.root_pos, dtype=float),
        root_quat=np.asarray(clip.root_quat, dtype=float),
        joint_pos=np.asarray(clip.joint_pos, dtype=float)[:, cols],
        feet_pos=np.asarray(clip.feet_pos_world, dtype=float),
        hands_pos=np.asarray(clip.hands_pos_world, dtype=float),
    )


def state_from_qpos(model: mujoco.MjModel, spec: FeatureSpec, qpos: np.ndarray) -> FeatureState:
    """States of configurations ``qpos (N, nq)`` of ``model``, body positions by forward kinematics."""
    qpos = np.asarray(qpos, dtype=float)
    d = mujoco.MjData(model)
    xpos = np.empty((qpos.shape[0], model.nbody, 3))
    for t in range(qpos.shape[0]):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, d)
        xpos[t] = d.xpos
    return state_from_arrays(spec, model, qpos, xpos)


def state_from_arrays(spec: FeatureSpec, model: mujoco.MjModel, qpos: Any, xpos: Any) -> FeatureState:
    """State from batched MuJoCo arrays ``qpos (N, nq)`` and ``xpos (N, nbody, 3)``.

    ``xpos`` must be computed from this ``qpos`` (after ``mj_step`` body positions lag one step behind
    ``qpos``; run ``mj_kinematics`` or ``mj_forward`` first). This is the environment's path, for MuJoCo C
    and MuJoCo Warp batches alike. numpy inputs are used as float64; torch tensors stay in their dtype on
    their device. Every field is a copy.
    """
    idx = spec.index(model)
    if isinstance(qpos, np.ndarray) or not hasattr(qpos, "__dlpack__"):  # numpy or array-likes: float64 numpy
        qpos = np.asarray(qpos, dtype=float)
        xpos = np.asarray(xpos, dtype=float)
    xp = X.namespace(qpos)
    ix = idx.arrays_like(qpos)
    a = idx.root_qpos
    return FeatureState(
        root_pos=xp.asarray(qpos[:, a : a + 3], copy=True),
        root_quat=X.normalize(qpos[:, a + 3 : a + 7]),
        joint_pos=xp.asarray(qpos[:, ix["joint_qpos"]], copy=True),
        feet_pos=xp.asarray(xpos[:, ix["feet"]], copy=True),
        hands_pos=xp.asarray(xpos[:, ix["hands"]], copy=True),
    )


def state_from_mjdata(
    model: mujoco.MjModel,
    data: mujoco.MjData | Sequence[mujoco.MjData],
    spec: FeatureSpec,
    forward: bool = True,
) -> FeatureState:
    """State of one ``MjData`` (N = 1) or a list of them (one row each).

    With ``forward`` (default) the kinematics are recomputed from each data's qpos first, so the state
    describes the current configuration even right after ``mj_step`` (whose body positions lag one
    step). Pass ``forward=False`` when ``mj_forward`` has just run.
    """
    datas = [data] if isinstance(data, mujoco.MjData) else list(data)
    if forward:
        for d in datas:
            mujoco.mj_kinematics(model, d)
    qpos = np.stack([d.qpos for d in datas])
    xpos = np.stack([d.xpos for d in datas])
    return state_from_arrays(spec, model, qpos, xpos)


def features_from_mjdata(model: mujoco.MjModel, data: mujoco.MjData | Sequence[mujoco.MjData],
                         spec: FeatureSpec, previous: FeatureState | None = None, dt: float | None = None,
                         forward: bool = True) -> np.ndarray:
    """Shortcut: ``compute_features(state_from_mjdata(...), spec, previous, dt)``."""
    return compute_features(state_from_mjdata(model, data, spec, forward=forward), spec, previous, dt)

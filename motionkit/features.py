"""Discriminator features: THE one implementation, shared by the packer and the trainer's environment.

The AMP discriminator must see reference data and policy data through exactly
the same function, or it learns to tell them apart by their implementation
instead of by their motion. So both sides go through this module:

    reference clip ----state_from_clip----\\
                                            >-- FeatureState --compute_features--> (N, D) rows
    MuJoCo (env) ---state_from_mjdata-----/                   --amp_observation--> (N, H*D + S) AMP windows
                    state_from_arrays (batched qpos/qvel/xpos/cvel, e.g. MJX or MuJoCo Warp)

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
    """Robot state arrays both sides have, time/batch-first ``(N, ...)``. World frame, SI units.

    ``joint_pos``/``joint_vel`` hold the ACTUATED joints in actuator order.
    ``feet_vel``, ``root_lin_vel`` and ``root_ang_vel`` may be None when no
    requested feature needs them.
    """

    root_pos: np.ndarray  # (N, 3) m
    root_quat: np.ndarray  # (N, 4) wxyz
    joint_pos: np.ndarray  # (N, J) rad (m for slide joints)
    joint_vel: np.ndarray  # (N, J) rad/s
    feet_pos: np.ndarray  # (N, 2, 3) m, foot body origins (left, right)
    hands_pos: np.ndarray  # (N, H, 3) m, hand body origins (H = 0 without arms)
    feet_vel: np.ndarray | None = None  # (N, 2, 3) m/s, linear velocity of the foot body origins
    root_lin_vel: np.ndarray | None = None  # (N, 3) m/s, root body origin
    root_ang_vel: np.ndarray | None = None  # (N, 3) rad/s

    @property
    def num(self) -> int:
        return int(self.root_pos.shape[0])


# --------------------------------------------------------------------------- feature sets


@dataclass(frozen=True)
class _FeatureDef:
    unit: str
    frame: str
    doc: str
    columns: Callable[["FeatureSpec"], list[str]]
    compute: Callable[[FeatureState, tuple[Any, Any]], Any]  # (state, (cos, sin) of the root yaw) -> (N, width)
    needs: tuple[str, ...] = ()  # FeatureState fields beyond the always-present ones


def _to_heading(v: Any, heading: tuple[Any, Any]) -> Any:
    """World vectors ``(N, ..., 3)`` into the heading frame (rotation by minus the root yaw)."""
    c, s = heading
    return X.rotate_z(v, c, -s)


def _points_local(points: Any, state: FeatureState, heading: tuple[Any, Any]) -> Any:
    xp = X.namespace(points)
    rel = points - state.root_pos[:, None, :]
    return xp.reshape(_to_heading(rel, heading), (state.num, -1))


def _vectors_local(vectors: Any, heading: tuple[Any, Any]) -> Any:
    xp = X.namespace(vectors)
    return xp.reshape(_to_heading(vectors, heading), (vectors.shape[0], -1))


def _xyz(names: Sequence[str]) -> list[str]:
    return [f"{n}.{a}" for n in names for a in XYZ]


def _need(state: FeatureState, name: str) -> np.ndarray:
    v = getattr(state, name)
    if v is None:
        raise ValueError(f"FeatureState.{name} is required by the requested features but is None")
    return v


FEATURES: dict[str, _FeatureDef] = {
    "joint_pos": _FeatureDef(
        "rad (m for slide joints)", "joint", "actuated joint positions, actuator order",
        lambda fs: list(fs.joints), lambda s, h: s.joint_pos),
    "joint_vel": _FeatureDef(
        "rad/s (m/s for slide joints)", "joint", "actuated joint velocities, actuator order",
        lambda fs: list(fs.joints), lambda s, h: s.joint_vel),
    "feet_pos_local": _FeatureDef(
        "m", "heading", "foot body origins (left, right) relative to the root, heading frame",
        lambda fs: _xyz(SIDES), lambda s, h: _points_local(s.feet_pos, s, h)),
    "hands_pos_local": _FeatureDef(
        "m", "heading", "hand body origins (left, right) relative to the root, heading frame",
        lambda fs: _xyz(fs.hand_sides), lambda s, h: _points_local(s.hands_pos, s, h)),
    "feet_vel_local": _FeatureDef(
        "m/s", "heading", "world linear velocity of the foot body origins, rotated into the heading frame",
        lambda fs: _xyz(SIDES), lambda s, h: _vectors_local(_need(s, "feet_vel"), h), ("feet_vel",)),
    "root_height": _FeatureDef(
        "m", "world", "root body origin height above the floor (z = 0)",
        lambda fs: ["z"], lambda s, h: s.root_pos[:, 2:3]),
    "root_lin_vel_local": _FeatureDef(
        "m/s", "heading", "root linear velocity, heading frame",
        lambda fs: list(XYZ), lambda s, h: _to_heading(_need(s, "root_lin_vel"), h), ("root_lin_vel",)),
    "root_ang_vel_local": _FeatureDef(
        "rad/s", "heading", "root angular velocity, heading frame",
        lambda fs: list(XYZ), lambda s, h: _to_heading(_need(s, "root_ang_vel"), h), ("root_ang_vel",)),
    "gravity_local": _FeatureDef(
        "1", "root body", "unit gravity direction (0, 0, -1) in the root body frame (tilt)",
        lambda fs: list(XYZ),
        lambda s, h: _gravity_local(s.root_quat)),
}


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
    def needs(self) -> set[str]:
        """Optional :class:`FeatureState` fields the features need."""
        return {n for f in self.features for n in FEATURES[f].needs}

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


def compute_features(state: FeatureState, spec: FeatureSpec) -> Any:
    """Feature rows ``(N, spec.dim)`` from state arrays, columns as in ``spec.layout``.

    Array-namespace generic: numpy state arrays give float64 numpy rows, torch
    tensors give rows of their dtype on their device (the MuJoCo Warp backend).
    """
    n = state.num
    if tuple(state.joint_pos.shape) != (n, len(spec.joints)) or tuple(state.joint_vel.shape) != (n, len(spec.joints)):
        raise ValueError(f"joint arrays must be (N, {len(spec.joints)}) for robot {spec.robot}, got "
                         f"{tuple(state.joint_pos.shape)} and {tuple(state.joint_vel.shape)}")
    xp = X.namespace(state.root_quat)
    yaw = X.yaw_of_quat(state.root_quat)
    heading = (xp.cos(yaw), xp.sin(yaw))
    if xp is np:
        out = np.empty((n, spec.dim))
        for g in spec.layout.groups:
            out[:, g.slice] = FEATURES[g.name].compute(state, heading)
        return out
    return xp.concat([FEATURES[g.name].compute(state, heading) for g in spec.layout.groups], axis=1)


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


def state_from_clip(clip: Any, spec: FeatureSpec, robot: RobotSpec | None = None) -> FeatureState:
    """State arrays of every frame of a :class:`~motionkit.clip.RobotClip`.

    Positions come from the clip's stored arrays (``root_pos``, ``root_quat``,
    ``joint_pos``/``joint_vel`` picked by name, ``feet_pos_world``,
    ``hands_pos_world``). Foot velocities, which clips do not store, are
    computed by MuJoCo from the clip's ``qpos``/``qvel`` exactly as
    :func:`state_from_mjdata` does (so both sides agree), which needs ``robot``
    (loaded by name when not given).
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
    state = FeatureState(
        root_pos=np.asarray(clip.root_pos, dtype=float),
        root_quat=np.asarray(clip.root_quat, dtype=float),
        joint_pos=np.asarray(clip.joint_pos, dtype=float)[:, cols],
        joint_vel=np.asarray(clip.joint_vel, dtype=float)[:, cols],
        feet_pos=np.asarray(clip.feet_pos_world, dtype=float),
        hands_pos=np.asarray(clip.hands_pos_world, dtype=float),
        root_lin_vel=np.asarray(clip.root_lin_vel_world, dtype=float),
        root_ang_vel=np.asarray(clip.root_ang_vel_world, dtype=float),
    )
    if "feet_vel" in spec.needs:
        robot = robot if robot is not None else RobotSpec.load(clip.robot)
        state.feet_vel = feet_velocity_from_qpos(robot.model, spec, clip.qpos, clip.qvel)
    return state


def feet_velocity_from_qpos(model: mujoco.MjModel, spec: FeatureSpec, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """(N, 2, 3) world linear velocities of the foot body origins for configurations ``qpos``/``qvel``."""
    idx = spec.index(model)
    d = mujoco.MjData(model)
    n = qpos.shape[0]
    xpos = np.empty((n, 2, 3))
    cvel = np.empty((n, 2, 6))
    com = np.empty((n, 2, 3))
    roots = model.body_rootid[idx.feet]
    for t in range(n):
        d.qpos[:] = qpos[t]
        d.qvel[:] = qvel[t]
        _kinematics(model, d, velocities=True)
        xpos[t] = d.xpos[idx.feet]
        cvel[t] = d.cvel[idx.feet]
        com[t] = d.subtree_com[roots]
    return _point_velocity(xpos, cvel, com)


def _point_velocity(xpos: Any, cvel: Any, subtree_com: Any) -> Any:
    """Linear velocity of body origins from MuJoCo's ``cvel`` ([angular, linear] at the root subtree's CoM)."""
    w = cvel[..., :3]
    v = cvel[..., 3:]
    return v + X.namespace(xpos).linalg.cross(w, xpos - subtree_com)


def _kinematics(model: mujoco.MjModel, d: mujoco.MjData, velocities: bool) -> None:
    mujoco.mj_kinematics(model, d)
    if velocities:
        mujoco.mj_comPos(model, d)
        mujoco.mj_comVel(model, d)


def state_from_arrays(
    spec: FeatureSpec,
    model: mujoco.MjModel,
    qpos: np.ndarray,
    qvel: np.ndarray,
    xpos: np.ndarray,
    cvel: np.ndarray | None = None,
    subtree_com: np.ndarray | None = None,
) -> FeatureState:
    """State from batched MuJoCo arrays: ``qpos (N, nq)``, ``qvel (N, nv)``, ``xpos (N, nbody, 3)`` and,
    for foot velocities, ``cvel (N, nbody, 6)`` and ``subtree_com (N, nbody, 3)``.

    The arrays must be consistent: ``xpos``/``cvel``/``subtree_com`` computed
    from this ``qpos``/``qvel`` (after ``mj_step`` they lag one step behind
    ``qpos``; run ``mj_forward`` or kinematics + ``mj_comPos`` + ``mj_comVel``
    first). This is the path for MJX / MuJoCo Warp batches. numpy inputs are
    used as float64; torch tensors stay in their dtype on their device.
    """
    idx = spec.index(model)
    if isinstance(qpos, np.ndarray) or not hasattr(qpos, "__dlpack__"):  # numpy or array-likes: float64 numpy
        qpos = np.asarray(qpos, dtype=float)
        qvel = np.asarray(qvel, dtype=float)
        xpos = np.asarray(xpos, dtype=float)
    xp = X.namespace(qpos)
    ix = idx.arrays_like(qpos)
    a, v = idx.root_qpos, idx.root_dof
    quat = X.normalize(qpos[:, a + 3 : a + 7])
    state = FeatureState(
        root_pos=xp.asarray(qpos[:, a : a + 3], copy=True),
        root_quat=quat,
        joint_pos=qpos[:, ix["joint_qpos"]],
        joint_vel=qvel[:, ix["joint_dof"]],
        feet_pos=xpos[:, ix["feet"]],
        hands_pos=xpos[:, ix["hands"]],
        root_lin_vel=xp.asarray(qvel[:, v : v + 3], copy=True),  # free joint: linear velocity in the world frame
        root_ang_vel=X.quat_rotate(quat, qvel[:, v + 3 : v + 6]),  # free joint: angular velocity in the body frame
    )
    if "feet_vel" in spec.needs:
        if cvel is None or subtree_com is None:
            raise ValueError("feet_vel_local needs cvel and subtree_com")
        if xp is np:
            cvel, subtree_com = np.asarray(cvel), np.asarray(subtree_com)
        state.feet_vel = _point_velocity(xpos[:, ix["feet"]], cvel[:, ix["feet"]], subtree_com[:, ix["feet_roots"]])
    return state


def state_from_mjdata(
    model: mujoco.MjModel,
    data: mujoco.MjData | Sequence[mujoco.MjData],
    spec: FeatureSpec,
    forward: bool = True,
) -> FeatureState:
    """State of one ``MjData`` (N = 1) or a list of them (one row each).

    With ``forward`` (default) the kinematics (and, for foot velocities,
    ``mj_comPos``/``mj_comVel``) are recomputed from each data's qpos/qvel
    first, so the features always describe the current state even right after
    ``mj_step`` (whose body positions lag one step). Pass ``forward=False``
    when ``mj_forward`` has just run.
    """
    datas = [data] if isinstance(data, mujoco.MjData) else list(data)
    vel = "feet_vel" in spec.needs
    if forward:
        for d in datas:
            _kinematics(model, d, vel)
    qpos = np.stack([d.qpos for d in datas])
    qvel = np.stack([d.qvel for d in datas])
    xpos = np.stack([d.xpos for d in datas])
    cvel = np.stack([d.cvel for d in datas]) if vel else None
    com = np.stack([d.subtree_com for d in datas]) if vel else None
    return state_from_arrays(spec, model, qpos, qvel, xpos, cvel, com)


def features_from_mjdata(model: mujoco.MjModel, data: mujoco.MjData | Sequence[mujoco.MjData],
                         spec: FeatureSpec, forward: bool = True) -> np.ndarray:
    """Shortcut: ``compute_features(state_from_mjdata(...), spec)``."""
    return compute_features(state_from_mjdata(model, data, spec, forward=forward), spec)

"""RobotSpec: everything robot-specific, loaded from ``robots/<name>/robot.toml``.

The schema is documented in ``docs/robot_toml.md``. Code never branches on a
robot's name: it asks the spec for joints, groups, feet, gains and IK targets.
Every name the file mentions is checked against the MJCF on load.
"""

from __future__ import annotations

import fnmatch
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np

from motionkit import paths
from motionkit.errors import ConfigError
from motionkit.typed_config import build, read_toml


# MuJoCo integrators a robot.toml may name in [sim] integrator. The default is implicitfast: the PD
# servos' damping (bias -kd qdot) is integrated implicitly, which keeps light joints stable where
# explicit Euler needs kd dt / M < ~2 (BHL's ankle roll has 15.5 at 1/180 s; docs/robot_toml.md).
Integrator = Literal["euler", "implicitfast", "implicit", "rk4"]
INTEGRATORS: tuple[str, ...] = Integrator.__args__
DEFAULT_INTEGRATOR = "implicitfast"


# Gait measurement (motionkit.quality.gait_statistics): a touchdown counts as a step only after the
# sole has risen this far above the floor since the foot left it, so contact flicker of a foot that
# slides or vibrates on the floor is not a step. 2 cm: below the 3-8 cm swing lift of human-derived
# walks on every robot, above the millimetre vibration of a shuffling or random policy.
DEFAULT_STEP_CLEARANCE = 0.02


# A clip's foot is on the floor for the gait figures when its lowest sole point is within this height
# (robot.toml [gait] contact_height): the physical contact a policy's contact sensors report, independent
# of how the retargeting labelled the human's contacts.
DEFAULT_CONTACT_HEIGHT = 0.005


def _check_targets(targets: "tuple[IKTarget, ...]", toml_path: Path) -> None:
    """What the typed reader cannot see: unique names, and the targets a target refers to."""
    names = [t.name for t in targets]
    if len(set(names)) != len(names):
        raise ConfigError("[[ik.targets]] names must be unique", toml_path)
    for t in targets:
        if t.relative_to is not None:
            if t.relative_to not in names:
                raise ConfigError(f"target '{t.name}': relative_to '{t.relative_to}' is not a target", toml_path)
            if t.anchor is None or t.robot_anchor is None:
                raise ConfigError(f"target '{t.name}': relative targets need anchor and robot_anchor", toml_path)
        if t.limb is not None:
            if t.limb[0] not in names or t.limb[1] not in names:
                raise ConfigError(f"target '{t.name}': limb must be [root_target, end_target, root_body, "
                                  "end_body] with two target names", toml_path)
            if t.relative_to is not None:
                raise ConfigError(f"target '{t.name}': limb and relative_to exclude each other", toml_path)


def _check_gait(gait: "_Gait", toml_path: Path) -> None:
    if not 0.0 <= gait.contact_height < 0.1:
        raise ConfigError(f"gait.contact_height must be a height in [0, 0.1) m, got {gait.contact_height!r}", toml_path)
    if not 0.0 < gait.step_clearance < 0.5:
        raise ConfigError(f"gait.step_clearance must be a height in (0, 0.5) m, got {gait.step_clearance!r}",
                          toml_path)


@dataclass(frozen=True)
class IKTarget:
    """One retargeting target: a robot frame that follows a human keypoint or frame.

    ``keypoint`` is a human keypoint (position only) or one of the derived
    frames ``pelvis``, ``torso``, ``left_foot``, ``right_foot`` (position and
    orientation). The robot frame is a site placed at ``offset`` in ``body``,
    oriented so that it is world-aligned (x forward, z up) at the nominal pose.

    World targets are scaled globally. A target with ``relative_to`` (another
    target's name) is expressed in that target's frame, anchored at the robot
    body ``robot_anchor`` that corresponds to the human keypoint ``anchor``,
    and scaled by the ratio of robot to human segment lengths anchor -> target.

    A middle joint of a two-bone limb (a knee) gives ``limb = [root_target,
    end_target, root_body, end_body]``: its target is placed by two-bone IK
    with the robot's own segment lengths between the robot root body and end
    body implied by those two targets, bent in the plane of the human limb.
    That keeps knee targets consistent with the feet whatever the robot's
    thigh/shin proportions, and fixes the bending direction.
    """

    name: str
    body: str
    keypoint: str
    position_weight: float = 1.0
    orientation_weight: float = 0.0
    offset: tuple[float, float, float] | None = None
    relative_to: str | None = None
    anchor: str | None = None
    robot_anchor: str | None = None
    limb: tuple[str, str, str, str] | None = None
    # relative targets: keep at least this far (m) out from the parent frame's x-z plane,
    # on the anchor's side (G1: hands clear of the hips when the arms swing back)
    min_lateral: float | None = None

    @property
    def site(self) -> str:
        return f"mk_target_{self.name}"


@dataclass(frozen=True)
class IKSettings:
    """robot.toml ``[ik]``: the solver settings and its ``[[ik.targets]]``."""

    targets: tuple[IKTarget, ...] = ()
    posture_weight: float = 0.05
    # joint-name glob -> posture weight for those joints (e.g. stiff passive springs), default posture_weight
    posture_weights: dict[str, float] = field(default_factory=dict)
    # Two-pass smoothing: the first pass's joint trajectory is low-passed at smooth_hz (0: off)
    # and a second pass re-solves every frame from it, with the posture task pulling toward it
    # at refine_weight. Removes frame-level jitter of redundant joints without sliding the feet.
    smooth_hz: float = 6.0
    refine_weight: float = 5.0
    refine_iterations: int = 1
    damping: float = 1e-3
    iterations: int = 2  # QP steps a frame at least
    max_iterations: int = 2  # ... and at most, while the step is larger than step_tolerance
    step_tolerance: float = 0.01  # rad (max |dq| of a step) below which a frame counts as converged
    first_frame_iterations: int = 60
    swing_orientation_factor: float = 0.05  # foot orientation weight multiplier while the foot is in the air
    # ... while the swing foot's target is within the leg's reach (default: swing_orientation_factor); the
    # factor falls to swing_orientation_factor where the target is moved out to the reach (a runner's heel
    # kicked up behind, targets.REACH_BLEND)
    swing_orientation_factor_in_reach: float | None = None
    # foot position weight multiplier while the foot is in contact: planted feet hold their place
    # against the posture pull (the refine pass's smoothed reference above all)
    stance_position_factor: float = 5.0
    # the refine pass low-passes the swing/stance switch of the foot orientation weights at this cutoff
    weight_smooth_hz: float = 3.0
    max_foot_pitch: float = 0.7  # rad, foot pitch targets (relative to flat) are clamped to +-this
    swing_clearance: float = 0.01  # m, lowest target height of a foot in the air
    # weight of the per-frame pull of each two-bone knee hinge toward the human's knee flexion (clipped
    # to the hinge's limits), in place of the nominal posture (0: off). Position tasks barely see a knee
    # near full extension (the hip-ankle distance changes with the square of the angle there), so
    # without it a knee the targets want bent by 0.3 rad settles straight for a few mm of pelvis error.
    knee_weight: float = 0.0
    # body pairs [[a, b], ...] that solvers with collision avoidance (placo) keep apart
    self_collision_pairs: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class Foot:
    body: str
    points: np.ndarray  # (P, 3) sole points in the body frame


@dataclass(frozen=True)
class ScaleRule:
    rule: Literal["leg_length", "height", "fixed"] = "leg_length"  # height: pelvis height ratio
    bodies: tuple[str, str] | None = None
    at: Literal["zero", "nominal"] = "zero"
    factor: float | None = None  # for rule = "fixed"


# The tables of robot.toml as the typed reader (motionkit.typed_config) reads them; RobotSpec._from_file
# turns them into a RobotSpec. Schema: docs/robot_toml.md.
@dataclass(frozen=True)
class _Joints:
    passive: tuple[str, ...] = ()


@dataclass(frozen=True)
class _Nominal:
    root_height: float
    joints: dict[str, float | tuple[float, ...]] = field(default_factory=dict)  # hinge/slide: angle; ball: wxyz


@dataclass(frozen=True)
class _PD:
    kp: dict[str, float] = field(default_factory=dict)  # joint-name glob -> gain, first match wins
    kd: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class _Foot:
    body: str
    points: tuple[tuple[float, float, float], ...]  # sole points in the body frame


@dataclass(frozen=True)
class _Termination:
    min_root_height: float | None = None
    max_tilt_deg: float | None = None
    ground_contact_allowed: list[str] | None = None


@dataclass(frozen=True)
class _Sim:
    timestep: float = 0.005
    substeps: int = 6
    integrator: Integrator = DEFAULT_INTEGRATOR


@dataclass(frozen=True)
class _Gait:
    step_clearance: float = DEFAULT_STEP_CLEARANCE
    contact_height: float = DEFAULT_CONTACT_HEIGHT


@dataclass(frozen=True)
class _Limits:
    velocity: dict[str, float] = field(default_factory=lambda: {"*": 20.0})


@dataclass(frozen=True)
class _RobotFile:
    name: str
    model: str
    root_body: str
    nominal: _Nominal
    scene: str | None = None  # default: model
    torso_body: str | None = None  # default: root_body
    description: str = ""
    joints: _Joints = _Joints()
    groups: dict[str, tuple[str, ...]] = field(default_factory=dict)
    pd: _PD = _PD()
    feet: dict[str, _Foot] = field(default_factory=dict)
    hands: dict[str, str] = field(default_factory=dict)
    termination: _Termination = _Termination()
    sim: _Sim = _Sim()
    scale: ScaleRule = ScaleRule()
    ik: IKSettings | None = None
    limits: _Limits = _Limits()
    gait: _Gait = _Gait()


@dataclass
class RobotSpec:
    """A robot as motionkit sees it. Build with :meth:`load`."""

    name: str
    directory: Path
    model_file: Path
    scene_file: Path
    root_body: str
    torso_body: str
    passive_joints: tuple[str, ...]
    groups: dict[str, tuple[str, ...]]
    nominal_root_height: float
    nominal_joints: dict[str, float | tuple[float, ...]]  # hinge/slide: angle; ball: quaternion wxyz
    kp: dict[str, float]
    kd: dict[str, float]
    feet: dict[str, Foot]
    hands: dict[str, str]
    termination: dict[str, Any]
    timestep: float
    substeps: int
    integrator: str  # MuJoCo integrator of every simulation (robot.toml [sim] integrator; see INTEGRATORS)
    step_clearance: float  # m, robot.toml [gait] step_clearance: a step counts once the sole rose this high
    contact_height: float  # m, robot.toml [gait] contact_height: a clip's foot is down within this height
    scale: ScaleRule
    ik: IKSettings | None
    velocity_limit: dict[str, float] = field(default_factory=lambda: {"*": 20.0})
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def control_dt(self) -> float:
        """The control step (s): robot.toml ``[sim] timestep x substeps``, the one source of the control rate."""
        return self.timestep * self.substeps

    @property
    def control_rate(self) -> float:
        """Control steps per second (Hz, 30 for every shipped robot): ``1 / control_dt``."""
        return 1.0 / self.control_dt

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, name_or_path: str | Path) -> "RobotSpec":
        """Load ``robots/<name>/robot.toml`` (or a path to a robot.toml or its folder)."""
        p = Path(name_or_path)
        if p.suffix == ".toml":
            toml_path = p
        elif (p / "robot.toml").is_file():  # a robot folder; a folder without one (say ./g1/ of outputs) is a name
            toml_path = p / "robot.toml"
        else:
            toml_path = paths.robots_dir() / str(name_or_path) / "robot.toml"
        if not toml_path.is_file():
            raise ConfigError(
                f"unknown robot '{name_or_path}' (known: {', '.join(available()) or 'none'})", toml_path
            )
        toml_path = toml_path.absolute()  # the spec's paths stay valid when the working directory changes
        raw = read_toml(toml_path)
        spec = cls._from_dict(raw, toml_path)
        spec._check_names(toml_path)
        return spec

    @classmethod
    def _from_dict(cls, raw: dict[str, Any], toml_path: Path) -> "RobotSpec":
        """The spec of a parsed robot.toml: keys and types checked by the typed reader (one error naming the
        file and the dotted key), then the checks between keys."""
        f: _RobotFile = build(_RobotFile, raw, toml_path)
        if set(f.feet) != {"left", "right"}:
            raise ConfigError("[feet] needs exactly 'left' and 'right'", toml_path)
        _check_gait(f.gait, toml_path)
        if f.ik is not None:
            _check_targets(f.ik.targets, toml_path)
        d = toml_path.parent
        return cls(
            name=f.name,
            directory=d,
            model_file=d / f.model,
            scene_file=d / (f.scene if f.scene is not None else f.model),
            root_body=f.root_body,
            torso_body=f.torso_body if f.torso_body is not None else f.root_body,
            passive_joints=f.joints.passive,
            groups=f.groups,
            nominal_root_height=f.nominal.root_height,
            nominal_joints=f.nominal.joints,
            kp=f.pd.kp,
            kd=f.pd.kd,
            feet={side: Foot(body=ft.body, points=np.asarray(ft.points, dtype=float).reshape(-1, 3))
                  for side, ft in f.feet.items()},
            hands=f.hands,
            # only the keys the file gives (the env's defaults stand for the others)
            termination={k: getattr(f.termination, k) for k in raw.get("termination", {})},
            timestep=f.sim.timestep,
            substeps=f.sim.substeps,
            integrator=f.sim.integrator,
            step_clearance=f.gait.step_clearance,
            contact_height=f.gait.contact_height,
            scale=f.scale,
            ik=f.ik,
            velocity_limit=f.limits.velocity,
            raw=raw,
        )

    def _check_names(self, toml_path: Path) -> None:
        """Every body and joint robot.toml names is in the MJCF. The names come from the parsed MJCF (an
        MjSpec: no compile, no model loaded: a process that needs only the IK model loads only that)."""
        if not self.model_file.is_file():
            raise ConfigError(f"model file not found: {self.model_file}", toml_path)
        ms = mujoco.MjSpec.from_file(str(self.model_file))
        bodies = {b.name for b in ms.bodies}
        joints = {j.name for j in ms.joints if j.type != mujoco.mjtJoint.mjJNT_FREE}  # as joint_names
        def need_body(b: str, what: str) -> None:
            if b not in bodies:
                raise ConfigError(f"{what}: no body '{b}' in {self.model_file.name}", toml_path)
        def need_joint(j: str, what: str) -> None:
            if j not in joints:
                raise ConfigError(f"{what}: no joint '{j}' in {self.model_file.name}", toml_path)
        need_body(self.root_body, "root_body")
        need_body(self.torso_body, "torso_body")
        for j in self.passive_joints:
            need_joint(j, "[joints] passive")
        for g, js in self.groups.items():
            for j in js:
                need_joint(j, f"[groups] {g}")
        for j in self.nominal_joints:
            need_joint(j, "[nominal.joints]")
        for side, f in self.feet.items():
            need_body(f.body, f"[feet.{side}]")
        for side, b in self.hands.items():
            need_body(b, f"[hands] {side}")
        if self.ik is not None:
            for t in self.ik.targets:
                need_body(t.body, f"[[ik.targets]] {t.name}")
                if t.robot_anchor is not None:
                    need_body(t.robot_anchor, f"[[ik.targets]] {t.name} robot_anchor")
                if t.limb is not None:
                    need_body(t.limb[2], f"[[ik.targets]] {t.name} limb root body")
                    need_body(t.limb[3], f"[[ik.targets]] {t.name} limb end body")
        if self.scale.bodies is not None:
            for b in self.scale.bodies:
                need_body(b, "[scale] bodies")

    # ------------------------------------------------------------------ models
    def build_spec(self, with_targets: bool = True) -> mujoco.MjSpec:
        """The robot MJCF as an MjSpec, with a site per IK target when asked."""
        spec = mujoco.MjSpec.from_file(str(self.model_file))
        if with_targets and self.ik is not None:
            frames = self._target_site_frames()
            for t in self.ik.targets:
                pos, quat = frames[t.name]
                body = spec.body(t.body)
                body.add_site(name=t.site, pos=pos, quat=quat, size=[0.01, 0.01, 0.01], group=5)
        return spec

    @cached_property
    def model(self) -> mujoco.MjModel:
        """The robot model alone (no IK sites), as written in the MJCF (compiled once, then read
        from the model cache, see :func:`cached_model`)."""
        return cached_model(self, "model", lambda: mujoco.MjModel.from_xml_path(str(self.model_file)))

    @cached_property
    def ik_model(self) -> mujoco.MjModel:
        """The robot model with one site per IK target (see :class:`IKTarget`)."""
        return cached_model(self, "ik", lambda: self.build_spec(with_targets=True).compile())

    @property
    def _lookup_model(self) -> mujoco.MjModel:
        """The model the body and joint lookups below read (joint names, actuators, qpos and dof addresses,
        limits, qpos0): the IK model. It is the robot model plus one site per IK target, with the same bodies,
        joints and actuators in the same order, so either gives the same answers; retargeting and the quality
        checks load the IK model anyway, and this way load no second model (31 MB for G1)."""
        return self.ik_model

    def _target_site_frames(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Site pose in its body frame per target: position = offset (feet: sole centre),
        orientation = inverse of the body's world orientation at the nominal pose."""
        m = self.model
        d = mujoco.MjData(m)
        d.qpos[:] = self.nominal_qpos(m)
        mujoco.mj_kinematics(m, d)
        out = {}
        foot_by_body = {f.body: f for f in self.feet.values()}
        assert self.ik is not None
        for t in self.ik.targets:
            bid = m.body(t.body).id
            R = d.xmat[bid].reshape(3, 3)
            if t.offset is not None:
                pos = np.asarray(t.offset, dtype=float)
            elif t.body in foot_by_body and t.keypoint.endswith("_foot"):
                pts = foot_by_body[t.body].points
                world = pts @ R.T
                low = world[:, 2].min()
                centre_world = np.array([world[:, 0].mean(), world[:, 1].mean(), low])
                pos = R.T @ centre_world  # sole centre, in body frame
            else:
                pos = np.zeros(3)
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, R.T.copy().ravel())  # body->aligned frame rotation
            out[t.name] = (pos, q)
        return out

    # ------------------------------------------------------------------ joints
    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        """All non-free joints of the model in qpos order."""
        m = self._lookup_model
        return tuple(
            m.joint(i).name for i in range(m.njnt) if m.jnt_type[i] != mujoco.mjtJoint.mjJNT_FREE
        )

    @cached_property
    def actuated_joints(self) -> tuple[str, ...]:
        """Joints driven by actuators, in actuator order."""
        m = self._lookup_model
        out = []
        for a in range(m.nu):
            if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
                raise ConfigError(f"actuator {m.actuator(a).name} does not drive a joint", self.model_file)
            out.append(m.joint(m.actuator_trnid[a, 0]).name)
        return tuple(out)

    @cached_property
    def hinge_joints(self) -> tuple[str, ...]:
        """Joints stored as one qpos entry (hinge and slide), in qpos order: the clip's joint_pos columns."""
        m = self._lookup_model
        return tuple(
            m.joint(i).name
            for i in range(m.njnt)
            if int(m.jnt_type[i]) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        )

    def qpos_indices(self, joints: tuple[str, ...] | list[str], model: mujoco.MjModel | None = None) -> np.ndarray:
        m = self._lookup_model if model is None else model
        return np.array([m.jnt_qposadr[m.joint(j).id] for j in joints], dtype=int)

    def dof_indices(self, joints: tuple[str, ...] | list[str], model: mujoco.MjModel | None = None) -> np.ndarray:
        m = self._lookup_model if model is None else model
        return np.array([m.jnt_dofadr[m.joint(j).id] for j in joints], dtype=int)

    def joint_limits(self, joints: tuple[str, ...] | list[str] | None = None) -> np.ndarray:
        """(J, 2) position limits; +-inf for unlimited joints."""
        m = self._lookup_model
        joints = self.hinge_joints if joints is None else joints
        out = np.empty((len(joints), 2))
        for k, j in enumerate(joints):
            jid = m.joint(j).id
            out[k] = m.jnt_range[jid] if m.jnt_limited[jid] else (-np.inf, np.inf)
        return out

    def group_joints(self, group: str) -> tuple[str, ...]:
        if group not in self.groups:
            raise ConfigError(
                f"unknown joint group '{group}' for robot {self.name} (known: {', '.join(self.groups)})",
                self.directory / "robot.toml",
            )
        return self.groups[group]

    def nominal_qpos(self, model: mujoco.MjModel | None = None) -> np.ndarray:
        """Full qpos at the nominal pose: root at (0, 0, root_height), upright, joints as listed."""
        m = self._lookup_model if model is None else model
        q = m.qpos0.copy()
        jid = m.body(self.root_body).jntadr[0]
        if jid >= 0 and m.jnt_type[jid] == mujoco.mjtJoint.mjJNT_FREE:
            a = m.jnt_qposadr[jid]
            q[a : a + 3] = (0.0, 0.0, self.nominal_root_height)
            q[a + 3 : a + 7] = (1.0, 0.0, 0.0, 0.0)
        for j, v in self.nominal_joints.items():
            a = m.jnt_qposadr[m.joint(j).id]
            vals = np.atleast_1d(np.asarray(v, dtype=float))
            if vals.size == 4:
                vals = vals / np.linalg.norm(vals)
            q[a : a + vals.size] = vals
        return q

    def gain(self, table: dict[str, float], joint: str) -> float:
        """First glob in ``table`` matching ``joint``."""
        for pattern, value in table.items():
            if fnmatch.fnmatchcase(joint, pattern):
                return float(value)
        raise ConfigError(f"no gain matches joint '{joint}'", self.directory / "robot.toml")

    def velocity_limits(self, joints: tuple[str, ...] | list[str]) -> np.ndarray:
        return np.array([self.gain(self.velocity_limit, j) for j in joints])


def _model_cache_dir() -> Path | None:
    """Where compiled models are kept: $MOTIONKIT_CACHE, else $XDG_CACHE_HOME/motionkit or
    ~/.cache/motionkit, plus /models; None when MOTIONKIT_CACHE is "off" (no cache)."""
    env = os.environ.get("MOTIONKIT_CACHE")
    if env == "off":
        return None
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "motionkit"
    return base / "models"


def cached_model(spec: "RobotSpec", kind: str, build: Callable[[], mujoco.MjModel]) -> mujoco.MjModel:
    """``build()``'s model, compiled once and then read back from a binary MJB file.

    ``kind`` names what ``build`` makes of the robot's files ("model", "ik", ...): the key holds it, not the
    code of ``build``, so a change to what a kind's build adds needs a new kind name.

    Compiling a robot's MJCF decodes its meshes (G1: 0.3-0.4 s, most of a retarget process's fixed
    cost); a saved model loads in a tenth of that. The file is keyed by the MuJoCo version, ``kind``, the
    model file's name and the relative path and bytes of every file in the robot's directory (G1's 7 MB
    hash in about 10 ms), so an edited model or mesh compiles afresh while a fresh clone, a worktree or a
    copied robot folder reuse the entry. The cache keeps the ``_CACHE_KEEP`` most recently used entries
    of each robot name and kind and deletes older ones when it writes a new one. Without a writable cache
    directory the model is compiled every time.
    """
    import hashlib

    d = _model_cache_dir()
    if d is None:
        return build()
    h = hashlib.sha256(f"{mujoco.__version__}|{kind}|{spec.model_file.name}".encode())
    for f in sorted(p for p in spec.directory.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
        h.update(f"|{f.relative_to(spec.directory)}|".encode())
        h.update(f.read_bytes())
    path = d / f"{spec.name}-{kind}-{h.hexdigest()[:20]}.mjb"
    if path.is_file():
        try:
            m = mujoco.MjModel.from_binary_path(str(path))
            os.utime(path)  # marks it used, for the pruning below
            return m
        except Exception:  # a damaged cache file: compile again and replace it
            pass
    m = build()
    try:
        d.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        mujoco.mj_saveModel(m, str(tmp), None)
        os.replace(tmp, path)  # atomic: concurrent processes never read half a file
        _prune_cache(d, f"{spec.name}-{kind}-")
    except OSError:
        pass  # read-only or full: the cache is an optimisation only
    return m


_CACHE_KEEP = 3
"""Entries the model cache keeps per robot name and kind (the most recently used)."""


def _prune_cache(d: Path, prefix: str) -> None:
    """Delete all but the ``_CACHE_KEEP`` most recently used ``prefix*.mjb`` entries of cache folder ``d``."""
    entries = []
    for p in d.glob(f"{prefix}*.mjb"):
        try:
            entries.append((p.stat().st_mtime, p))
        except OSError:  # deleted by a concurrent process
            pass
    for _, p in sorted(entries, reverse=True)[_CACHE_KEEP:]:
        p.unlink(missing_ok=True)


def available() -> list[str]:
    """Robot names with a robot.toml under the robots directory."""
    d = paths.robots_dir()
    if not d.is_dir():
        return []
    return sorted(p.parent.name for p in d.glob("*/robot.toml"))

"""One clip, one robot: BVH -> keypoints -> targets -> IK -> post-processing -> RobotClip."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from motionkit import rotations as R
from motionkit.clip import RobotClip
from motionkit.errors import MotionkitError
from motionkit.fileio import sha256_file
from motionkit.retarget import post
from motionkit.retarget.post import equality_residual, sole_heights, sole_points  # noqa: F401  (re-exported)
from motionkit.retarget.solver import make_solver
from motionkit.retarget.solver_common import SolveResult, pair_collision_depth, target_residuals
from motionkit.retarget.targets import RobotGeometry, Targets, build_targets, lowpass, prepare_human
from motionkit.robot import RobotSpec


@dataclass
class RetargetStats:
    frames: int
    seconds: float  # wall time of the solve and post-processing
    worst_residual: float  # m, over all targets and frames
    worst_penetration: float  # m, deepest sole point below the floor (>= 0)
    worst_constraint: float  # max |equality residual|

    @property
    def fps(self) -> float:
        return self.frames / max(self.seconds, 1e-9)


def load_keypoints(bvh: Path, skeleton: str | None, frames: tuple[int, int] | None = None):
    """Read a BVH with its skeleton map and return (keypoints, the skeleton as the clip records it: a built-in
    map's name or a user's map file's path, :func:`motionkit.skeleton.recorded_name`)."""
    from motionkit.skeleton import extract_keypoints, load_motion, recorded_name

    motion, skel = load_motion(bvh, skeleton)
    if frames is not None:
        start, end = frames
        if end > motion.num_frames:
            raise MotionkitError(f"frame range [{start}, {end}) exceeds the clip's {motion.num_frames} frames", bvh)
        motion = motion.slice(start, end)
    return extract_keypoints(motion, skel), recorded_name(skel)


def _portable_path(path: Path) -> str:
    """The path relative to the project root when inside it (clips move with the repo), else absolute."""
    from motionkit.paths import PROJECT_ROOT

    p = Path(path).resolve()
    try:
        return str(p.relative_to(PROJECT_ROOT))
    except ValueError:
        return str(p)


def _clamp_to_limits(spec: RobotSpec, m: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """A copy of ``qpos`` with the hinge joints clamped to their limits. Joint limits are hard: this
    clamps whatever a solver left (a no-op for limit-aware QPs)."""
    qpos = qpos.copy()
    hidx = spec.qpos_indices(spec.hinge_joints, m)
    lim = spec.joint_limits(spec.hinge_joints)
    qpos[:, hidx] = np.clip(qpos[:, hidx], lim[:, 0], lim[:, 1])
    return qpos


@dataclass
class _Kinematics:
    """Per-frame world positions of one kinematics pass over a trajectory (T frames)."""

    foot_z: np.ndarray  # (T, 2) lowest sole point of each foot
    soles: list[np.ndarray]  # per foot (T, points, 3)
    feet: np.ndarray  # (T, 2, 3) foot bodies
    hands: np.ndarray  # (T, hands, 3) hand bodies
    site_pos: np.ndarray  # (T, targets, 3) IK target sites
    site_mat: np.ndarray  # (T, targets, 3, 3)
    cres: np.ndarray  # (T,) max |equality residual| (zeros without equalities)

    def lift(self, off: np.ndarray) -> None:
        """Shift every position up by ``off`` (T,) per frame: a vertical root offset moves positions by it
        and leaves orientations and chain residuals unchanged."""
        self.foot_z += off[:, None]
        for arr in (self.feet, self.hands, self.site_pos, *self.soles):
            arr[..., 2] += off.reshape((-1,) + (1,) * (arr.ndim - 2))


def _kinematics(spec: RobotSpec, m: mujoco.MjModel, qpos: np.ndarray) -> _Kinematics:
    """Sole, foot, hand and IK-site positions and equality residuals of every frame of ``qpos``."""
    assert spec.ik is not None
    d = mujoco.MjData(m)
    T = qpos.shape[0]
    feet_b = [m.body(spec.feet[s].body).id for s in ("left", "right")]
    hand_b = [m.body(spec.hands[s]).id for s in ("left", "right") if s in spec.hands]
    sites = [m.site(tg.site).id for tg in spec.ik.targets]
    k = _Kinematics(foot_z=np.empty((T, 2)),
                    soles=[np.empty((T, len(spec.feet[s].points), 3)) for s in ("left", "right")],
                    feet=np.empty((T, 2, 3)), hands=np.empty((T, len(hand_b), 3)),
                    site_pos=np.empty((T, len(sites), 3)), site_mat=np.empty((T, len(sites), 3, 3)), cres=np.zeros(T))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        k.foot_z[t] = sole_heights(spec, m, d)
        for i, pts in enumerate(sole_points(spec, m, d)):
            k.soles[i][t] = pts
        k.feet[t] = d.xpos[feet_b]
        k.hands[t] = d.xpos[hand_b]
        k.site_pos[t] = d.site_xpos[sites]
        k.site_mat[t] = d.site_xmat[sites].reshape(-1, 3, 3)
        if m.neq:
            k.cres[t] = equality_residual(m, d)
    return k


def _contact_labels(spec: RobotSpec, soles: list[np.ndarray], targets: Targets) -> np.ndarray:
    """Contact labels from the robot's own feet (docs/formats.md): a sole point within [gait]
    contact_height of the floor that does not slide faster than validate's skating threshold (planted,
    or rolling over heel or toe); the human's label only where that speed is undefined."""
    from motionkit.quality import Thresholds  # here, not at the top: motionkit.quality is the heavier import

    return post.physical_contact(soles, targets.fps, spec.contact_height,
                                 Thresholds.default().skating_max_p95, targets.contact)


def finish_clip(
    spec: RobotSpec,
    qpos: np.ndarray,
    targets: Targets,
    *,
    clip_name: str,
    solver_settings: dict,
    source: Path | None = None,
    skeleton: str = "",
    skill: str = "",
) -> tuple[RobotClip, float, float]:
    """Ground contact, limits, velocities and features: the same for every solver.

    Returns the clip, the worst penetration (m) and the worst constraint residual.
    """
    m = spec.ik_model
    root_j = m.body(spec.root_body).jntadr[0]
    ra = m.jnt_qposadr[root_j]
    hinge = spec.hinge_joints
    hidx = spec.qpos_indices(hinge, m)
    qpos = _clamp_to_limits(spec, m, qpos)

    # One kinematics pass: the ground offset below moves the root vertically only (_Kinematics.lift).
    kin = _kinematics(spec, m, qpos)
    off = post.ground_offsets(kin.foot_z, targets.contact)
    qpos[:, ra + 2] += off
    kin.lift(off)
    contact = _contact_labels(spec, kin.soles, targets)
    resid, resid_rot = target_residuals(spec, kin.site_pos, kin.site_mat, targets)

    qvel = post.qvel_from_qpos(m, qpos, targets.fps)
    root_pos = qpos[:, ra : ra + 3]
    root_quat = R.normalize(qpos[:, ra + 3 : ra + 7])
    heading = post.heading_frame(root_quat)
    lin_w = qvel[:, m.jnt_dofadr[root_j] : m.jnt_dofadr[root_j] + 3]
    ang_body = qvel[:, m.jnt_dofadr[root_j] + 3 : m.jnt_dofadr[root_j] + 6]
    ang_w = R.quat_rotate(root_quat, ang_body)
    didx = spec.dof_indices(hinge, m)
    clip = RobotClip(
        robot=spec.name,
        clip=clip_name,
        joint_names=list(hinge),
        target_names=list(targets.names),
        fps=float(targets.fps),
        root_pos=root_pos.copy(),
        root_quat=root_quat,
        joint_pos=qpos[:, hidx],
        joint_vel=qvel[:, didx],
        qpos=qpos,
        qvel=qvel,
        root_lin_vel_world=lin_w.copy(),
        root_ang_vel_world=ang_w,
        root_lin_vel_local=post.vec_to_local(lin_w, heading),
        root_ang_vel_local=post.vec_to_local(ang_w, heading),
        feet_pos_world=kin.feet,
        feet_pos_local=post.to_local(kin.feet, root_pos, heading),
        hands_pos_world=kin.hands,
        hands_pos_local=post.to_local(kin.hands, root_pos, heading),
        foot_contact=contact.copy(),
        source_contact=np.asarray(targets.contact, dtype=bool).copy(),
        foot_height=kin.foot_z,
        ik_residual=resid,
        ik_residual_rot=resid_rot,
        constraint_residual=kin.cres,
        source_path=_portable_path(source) if source else "",
        source_sha256=sha256_file(source) if source and source.is_file() else "",
        skeleton=skeleton,
        solver=str(solver_settings.get("solver", "")),
        solver_settings=solver_settings,
        skill=skill,
    )
    penetration = float(max(0.0, -kin.foot_z.min()))
    return clip, penetration, float(kin.cres.max())




def clip_from_qpos(spec: RobotSpec, qpos: np.ndarray, fps: float, contact: np.ndarray, *, clip_name: str,
                   skill: str = "") -> RobotClip:
    """A schema-complete clip from a qpos trajectory (robot-model layout) as it is: no clamping, no ground
    offset, no IK residuals (zeros). For drawing simulated motion (policy rollouts) with :mod:`motionkit.viz`."""
    m = spec.ik_model
    d = mujoco.MjData(m)
    qpos = np.asarray(qpos, dtype=float)
    T = qpos.shape[0]
    root_j = m.body(spec.root_body).jntadr[0]
    ra, va = m.jnt_qposadr[root_j], m.jnt_dofadr[root_j]
    hinge = spec.hinge_joints
    feet_b = [m.body(spec.feet[s].body).id for s in ("left", "right")]
    hand_b = [m.body(spec.hands[s]).id for s in ("left", "right") if s in spec.hands]
    feet, hands, foot_z = np.empty((T, 2, 3)), np.empty((T, len(hand_b), 3)), np.empty((T, 2))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        feet[t], hands[t], foot_z[t] = d.xpos[feet_b], d.xpos[hand_b], sole_heights(spec, m, d)
    qvel = post.qvel_from_qpos(m, qpos, fps)
    root_pos = qpos[:, ra:ra + 3].copy()
    root_quat = R.normalize(qpos[:, ra + 3:ra + 7])
    heading = post.heading_frame(root_quat)
    lin_w = qvel[:, va:va + 3].copy()
    ang_w = R.quat_rotate(root_quat, qvel[:, va + 3:va + 6])
    K = len(spec.ik.targets) if spec.ik else 0
    return RobotClip(
        robot=spec.name, clip=clip_name, joint_names=list(hinge),
        target_names=[tg.name for tg in spec.ik.targets] if spec.ik else [], fps=float(fps),
        root_pos=root_pos, root_quat=root_quat, joint_pos=qpos[:, spec.qpos_indices(hinge, m)],
        joint_vel=qvel[:, spec.dof_indices(hinge, m)], qpos=qpos.copy(), qvel=qvel,
        root_lin_vel_world=lin_w, root_ang_vel_world=ang_w,
        root_lin_vel_local=post.vec_to_local(lin_w, heading), root_ang_vel_local=post.vec_to_local(ang_w, heading),
        feet_pos_world=feet, feet_pos_local=post.to_local(feet, root_pos, heading),
        hands_pos_world=hands, hands_pos_local=post.to_local(hands, root_pos, heading),
        foot_contact=np.asarray(contact, dtype=bool).copy(), foot_height=foot_z,
        ik_residual=np.zeros((T, K)), ik_residual_rot=np.zeros((T, K)), constraint_residual=np.zeros(T),
        solver="simulation", skill=skill,
    )


def _swing_height_correction(spec: RobotSpec, targets: Targets, qpos: np.ndarray) -> Targets:
    """Swing-foot targets lowered by how far the first pass's lowest sole point rode above the
    scaled human's (a foot that pitches less than its target, as Cassie's and Digit's, rides
    higher: the target lifts the sole centre for the pitch), smoothly in time. Never raised: a
    foot lower than the human's is one held within the leg's reach."""
    m = spec.ik_model
    d = mujoco.MjData(m)
    T = qpos.shape[0]
    z = np.empty((T, 2))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        z[t] = sole_heights(spec, m, d)
    pos = dict(targets.pos)
    hz = spec.ik.smooth_hz if spec.ik is not None else 6.0
    for tg in spec.ik.targets:
        if tg.name not in targets.sole_height:
            continue
        i = 0 if tg.keypoint.startswith("left") else 1
        swing = lowpass((~targets.contact[:, i]).astype(float), targets.fps, hz).clip(0.0, 1.0)
        err = lowpass(np.maximum(z[:, i] - targets.sole_height[tg.name], 0.0) * swing, targets.fps, hz) * swing
        p = pos[tg.name].copy()
        p[:, 2] -= err
        sw = ~targets.contact[:, i]
        p[sw, 2] = np.maximum(p[sw, 2], spec.ik.swing_clearance)
        pos[tg.name] = p
    return dataclasses.replace(targets, pos=pos)


def _stance_weight(contact: np.ndarray, blend: int) -> np.ndarray:
    """(T,) 1 on the frames of ``contact``, falling to 0 over ``blend`` frames before and after each
    contact (smoothstep, like the foot lock's blend)."""
    T = len(contact)
    idx = np.flatnonzero(contact)
    if idx.size == 0:
        return np.zeros(T)
    dist = np.abs(np.arange(T)[:, None] - idx[None, :]).min(axis=1).astype(float)
    u = np.clip(1.0 - dist / (blend + 1), 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _sole_offsets(spec: RobotSpec, feet) -> dict[str, np.ndarray]:
    """Foot target name -> its foot's sole points ``(P, 3)`` in the target's site frame, for ``feet``
    ``[(IKTarget, side index), ...]`` (sites are world-aligned at the nominal pose)."""
    m = spec.ik_model
    dn = mujoco.MjData(m)
    dn.qpos[:] = spec.nominal_qpos(m)
    mujoco.mj_kinematics(m, dn)
    local = {}
    for tg, i in feet:
        f = spec.feet["left" if i == 0 else "right"]
        b, st = m.body(f.body).id, m.site(tg.site).id
        world = dn.xpos[b] + f.points @ dn.xmat[b].reshape(3, 3).T
        local[tg.name] = (world - dn.site_xpos[st]) @ dn.site_xmat[st].reshape(3, 3)
    return local


def _pivot_correction(spec: RobotSpec, targets: Targets, qpos: np.ndarray) -> Targets:
    """Planted-foot targets moved so that the foot pivots about the sole edge on the floor.

    The foot target is the sole centre, held still (the foot lock) while the human has the foot in
    contact; the foot pitches with the human's, so at heel-off it turned about its centre and the toe
    edge on the floor slid back (0.1-0.2 m/s), at touchdown the heel edge forward. Here, for each
    frame in (or blending into) the source contact, the first pass's foot orientation gives each sole
    point's offset from the centre; the centre target moves by how far the points that are lowest
    (softmin over their heights, a few mm wide) moved relative to the same foot flat at the same
    heading, and is raised by how far below the centre they are: the edge on the floor stays where the
    flat foot's would be, at the human's sole height. Flat, the correction is zero. Horizontal
    corrections are blended out over the foot lock's blend after lift-off (the free human centre
    already includes the pitch there)."""
    from motionkit.retarget.targets import ContactParams

    m = spec.ik_model
    d = mujoco.MjData(m)
    T = qpos.shape[0]
    feet = [(tg, 0 if tg.keypoint.startswith("left") else 1) for tg in spec.ik.targets
            if tg.name in targets.sole_height]
    if not feet:
        return targets
    local = _sole_offsets(spec, feet)
    mats = {tg.name: np.empty((T, 3, 3)) for tg, _ in feet}
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        for tg, _ in feet:
            mats[tg.name][t] = d.site_xmat[m.site(tg.site).id].reshape(3, 3)
    blend = int(round(ContactParams().blend_time * targets.fps))
    tau = 0.5 * spec.contact_height
    pos = dict(targets.pos)
    for tg, i in feet:
        Rt = mats[tg.name]
        off = np.einsum("tij,pj->tpi", Rt, local[tg.name])  # (T, P, 3) achieved
        yaw = np.arctan2(Rt[:, 1, 0], Rt[:, 0, 0])
        c, s_ = np.cos(yaw), np.sin(yaw)
        Rz = np.zeros((T, 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s_, s_, c, 1.0
        flat = np.einsum("tij,pj->tpi", Rz, local[tg.name])
        z = off[..., 2]
        w = np.exp(-(z - z.min(axis=1, keepdims=True)) / tau)
        w /= w.sum(axis=1, keepdims=True)
        shift = np.einsum("tp,tpk->tk", w, flat[..., :2] - off[..., :2])
        lift = -np.einsum("tp,tp->t", w, z)
        k = _stance_weight(targets.contact[:, i], blend)
        p = pos[tg.name].copy()
        p[:, :2] += k[:, None] * shift
        # the height: in contact, the lowest points at the human's sole height under the achieved
        # orientation (instead of the target pitch's lift), blended with the first pass's target
        p[:, 2] = (1 - k) * p[:, 2] + k * (targets.sole_height[tg.name] + lift)
        sw = ~targets.contact[:, i]
        p[sw, 2] = np.maximum(p[sw, 2], spec.ik.swing_clearance)
        pos[tg.name] = p
    return dataclasses.replace(targets, pos=pos)


@dataclass
class _FeetPass:
    """A solved pass's feet, as finish_clip will have them: each foot's sole points ``(T, P, 3)`` in the
    world after the ground offset, and each foot target's site orientation ``(T, 3, 3)``."""

    soles: list[np.ndarray]
    mats: dict[str, np.ndarray]


def _feet_pass(spec: RobotSpec, targets: Targets, qpos: np.ndarray, feet) -> _FeetPass:
    """The sole points (lifted by post.ground_offsets on ``targets.contact``) and foot-site orientations of
    ``qpos``, for ``feet`` ``[(IKTarget, side index), ...]``."""
    m = spec.ik_model
    d = mujoco.MjData(m)
    T = qpos.shape[0]
    soles = [np.empty((T, len(spec.feet[s].points), 3)) for s in ("left", "right")]
    mats = {tg.name: np.empty((T, 3, 3)) for tg, _ in feet}
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        for i, pts in enumerate(sole_points(spec, m, d)):
            soles[i][t] = pts
        for tg, _ in feet:
            mats[tg.name][t] = d.site_xmat[m.site(tg.site).id].reshape(3, 3)
    off = post.ground_offsets(np.stack([p[..., 2].min(axis=-1) for p in soles], axis=-1), targets.contact)
    for p in soles:
        p[..., 2] += off[:, None]
    return _FeetPass(soles=soles, mats=mats)


def _feet_slide(spec: RobotSpec, targets: Targets, feet: _FeetPass) -> bool:
    """Whether a foot slides over the human's contact as the skating check measures it: over an interval where
    the human has the foot down at both ends and the robot sole is on the floor, the floor points
    (post.floor_point_speed) move faster than validate's skating threshold (quality.toml [skating] max_p95)."""
    from motionkit.quality import Thresholds  # here, not at the top: motionkit.quality is the heavier import

    limit = Thresholds.default().skating_max_p95
    both = targets.contact[:-1] & targets.contact[1:]
    for i, p in enumerate(feet.soles):
        speed, on = post.floor_point_speed(p, targets.fps, spec.contact_height)
        if (speed[both[:, i] & on] > limit).any():
            return True
    return False


def _floor_hold(spec: RobotSpec, targets: Targets, centre: np.ndarray, soles: np.ndarray, mats: np.ndarray,
                local: np.ndarray, side: int) -> np.ndarray:
    """(T, 2) horizontal offset of one foot's centre target ``centre`` (T, 3) that keeps its sole points on the
    floor still from frame to frame over each of the human's contacts, under the foot orientations ``mats``
    (T, 3, 3) (site frame; ``local``: the sole points in it; ``soles``: the points in the world, lifted). Per
    interval t-1 -> t the points are those floor_point_speed measures (on the floor at both ends, else the one
    lowest over the interval; none when the foot is not on the floor at both ends: the offset carries). Within
    a contact that fixes the offset up to a constant: the median over the contact's frames is taken out, so the
    foot stays where it stands for most of the contact and the frames that disagree (a landing foot still
    turning or still arriving) move to it. Blended in before touchdown and out after lift-off over the foot
    lock's blend."""
    from motionkit.retarget.targets import ContactParams, _runs

    T = len(centre)
    z = soles[..., 2]
    low = z <= spec.contact_height
    contact = targets.contact[:, side]
    shift = np.zeros((T, 2))
    blend = int(round(ContactParams().blend_time * targets.fps))
    for s, e in _runs(contact):
        rel = np.zeros((e - s, 2))
        for t in range(s + 1, e):
            pts = low[t - 1] & low[t]
            if not pts.any():
                if not (low[t - 1].any() and low[t].any()):
                    rel[t - s] = rel[t - s - 1]
                    continue
                pts[np.argmin(np.maximum(z[t - 1], z[t]))] = True
            r = local[pts].mean(axis=0)
            rel[t - s] = rel[t - s - 1] + (centre[t - 1, :2] - centre[t, :2]) + ((mats[t - 1] - mats[t]) @ r)[:2]
        rel -= np.median(rel, axis=0)
        shift[s:e] = rel
        for j in range(1, blend + 1):
            u = 1.0 - j / (blend + 1)
            w = u * u * (3.0 - 2.0 * u)
            if s - j >= 0 and not contact[s - j]:
                shift[s - j] += w * rel[0]
            if e - 1 + j < T and not contact[e - 1 + j]:
                shift[e - 1 + j] += w * rel[-1]
    return shift


def _replant(spec: RobotSpec, planted: Targets, second: np.ndarray) -> Targets | None:
    """The second pass's foot targets again for a clip whose feet slide in its second pass ``second`` over the
    human's contact (:func:`_feet_slide`, after the ground offset finish_clip applies); None when none does.

    Why they slide: the second pass starts every frame from the low-passed first pass. On a run the human's
    landing foot turns 5-22 degrees (median 10) in its last 0.1 s of swing; the first pass's foot, whose
    orientation weight is low in swing, makes most of that turn in its last swing frame, and the low-pass
    spreads the turn into the contact: on the shipped runs the second pass's landing foot still lagged its
    planted heading by 2.6-3.7 degrees on the first contact frame and finished turning over the next interval about its centre, which the
    position target holds, so its heel edge on the floor slid sideways at 0.12-0.16 m/s. (The pivot correction
    holds the edge on the floor against pitch, from the first pass's feet; it leaves the heading alone.)

    Here the pivot correction is taken from the feet the second pass reached, and over each contact the centre
    target also moves so that, under the second pass's foot orientations, the sole points on the floor stay
    where they were the frame before (:func:`_floor_hold`): the foot turns about the edge on the floor. Solved
    again from the same reference, the feet reach nearly the same orientations, so the edge stays put."""
    feet = [(tg, 0 if tg.keypoint.startswith("left") else 1) for tg in spec.ik.targets
            if tg.name in planted.sole_height]
    reached = _feet_pass(spec, planted, second, feet)
    if not feet or not _feet_slide(spec, planted, reached):
        return None
    targets = _pivot_correction(spec, planted, second)
    local = _sole_offsets(spec, feet)
    pos = dict(targets.pos)
    for tg, i in feet:
        p = pos[tg.name].copy()
        p[:, :2] += _floor_hold(spec, targets, p, reached.soles[i], reached.mats[tg.name], local[tg.name], i)
        pos[tg.name] = p
    return dataclasses.replace(targets, pos=pos)


def refine(spec: RobotSpec, backend, targets: Targets, first: SolveResult) -> SolveResult:
    """Second pass of the two-pass smoothing ([ik] smooth_hz, refine_weight): low-pass the
    first pass's joints and re-solve from them. Backends without a ``reference`` solve
    keep their first pass. A clip whose feet then slide over the human's contact is solved again
    from the same reference with its planted feet re-planted (:func:`_replant`), up to REPLANT_ROUNDS
    times while a foot still slides; its settings record ``replanted`` (and ``replant_rounds`` when more than one)."""
    import inspect

    hz = spec.ik.smooth_hz if spec.ik is not None else 0.0
    if not hz or "reference" not in inspect.signature(backend.solve).parameters:
        return first
    m = spec.ik_model
    ref = first.qpos.copy()
    hidx = spec.qpos_indices(spec.hinge_joints, m)
    ref[:, hidx] = lowpass(ref[:, hidx], targets.fps, hz)
    root = m.jnt_qposadr[m.body(spec.root_body).jntadr[0]]
    ref[:, root : root + 3] = lowpass(ref[:, root : root + 3], targets.fps, hz)
    lim = spec.joint_limits(spec.hinge_joints)
    ref[:, hidx] = np.clip(ref[:, hidx], lim[:, 0], lim[:, 1])
    # The foot orientation weights switch at every touchdown and lift-off; on the second pass they
    # change smoothly (low-passed at weight_smooth_hz), so the joints do not jerk at the switch.
    whz = spec.ik.weight_smooth_hz if spec.ik is not None else 0.0
    if whz and targets.orientation_scale:
        targets = dataclasses.replace(targets, orientation_scale={
            n: np.clip(lowpass(np.asarray(v, dtype=float), targets.fps, whz), np.min(v), np.max(v))
            for n, v in targets.orientation_scale.items()})
    planted = targets
    if targets.sole_height:
        planted = _swing_height_correction(spec, targets, first.qpos)
        targets = _pivot_correction(spec, planted, first.qpos)
    second = backend.solve(targets, reference=ref)
    replant = _replant(spec, planted, second.qpos) if targets.sole_height else None
    rounds = 0
    while replant is not None and rounds < REPLANT_ROUNDS:
        # each round re-plants from the feet the last solve reached: a landing foot the first round left
        # turning (a run's two-frame contact) is held where it stands after it
        second = backend.solve(replant, reference=ref)
        rounds += 1
        replant = _replant(spec, planted, second.qpos) if rounds < REPLANT_ROUNDS else None
    second.settings = {**first.settings, **second.settings, "passes": 2}
    if rounds:
        second.settings["replanted"] = True
    if rounds > 1:
        second.settings["replant_rounds"] = rounds
    return second


# at most this many re-plant solves a clip (refine): one left BHL's landing foot on the held-out run_normal_001
# (second skeleton map, knee_weight 0.3) sliding at 0.116 m/s over its two-frame contact; a second, from the
# feet the first reached, holds it (docs/quality.md, "BHL knee range")
REPLANT_ROUNDS = 3
# m: a clip whose [ik] self_collision_pairs penetrate deeper than this after the first solve is
# solved again with collision avoidance (see retarget_clip)
COLLISION_REPAIR_DEPTH = 0.001
# at most this many collision-repair solves a clip (_collision_repair)
COLLISION_REPAIR_ROUNDS = 3


# Per-process caches (a batch retargets many clips for the same robot): the robot's measured
# geometry and its solver backends, keyed by the RobotSpec object (kept alive by the entry).
_GEOMETRY: dict[int, tuple[RobotSpec, RobotGeometry]] = {}
_SOLVERS: dict[tuple, tuple[RobotSpec, object]] = {}


def _geometry(spec: RobotSpec) -> RobotGeometry:
    hit = _GEOMETRY.get(id(spec))
    if hit is None or hit[0] is not spec:
        hit = _GEOMETRY[id(spec)] = (spec, RobotGeometry.measure(spec))
    return hit[1]


def _solver(name: str, spec: RobotSpec, options: dict):
    """A solver backend for ``spec``, built once per (robot spec, solver, options) in a process:
    backends keep no state between solves (each starts from the clip's first frame)."""
    key = (id(spec), name, tuple(sorted((k, repr(v)) for k, v in options.items())))
    hit = _SOLVERS.get(key)
    if hit is None or hit[0] is not spec:
        hit = _SOLVERS[key] = (spec, make_solver(name, spec, **options))
    return hit[1]


def _can_repair(backend, options: dict) -> bool:
    """Whether ``backend`` has an optional collision avoidance that is off (mink without --self-collision)."""
    import inspect

    params = inspect.signature(type(backend).__init__).parameters
    return "self_collision" in params and not getattr(backend, "self_collision", True) and \
        not options.get("self_collision", False)


def _collision_repair(spec: RobotSpec, solver: str, options: dict, targets: Targets, result: SolveResult) -> SolveResult:
    """Collision repair: a clip whose bodies interpenetrate deeper than COLLISION_REPAIR_DEPTH, on a pair of
    [ik] self_collision_pairs or on any pair the self_collision check counts (motionkit.quality
    .self_collision_depths: not adjacent, not touching at the nominal pose), is solved again with the solver's
    collision avoidance on the listed pairs and on every counted pair found interpenetrating (about half the
    speed, paid by these clips only); up to COLLISION_REPAIR_ROUNDS times while a solve leaves a pair it did not
    avoid interpenetrating. The settings record ``collision_repair``."""
    from motionkit.quality import self_collision_depths

    listed = {tuple(sorted(p)) for p in spec.ik.self_collision_pairs}
    avoid: set[tuple[str, str]] = set()
    repaired = False
    for _ in range(COLLISION_REPAIR_ROUNDS):
        hits = {p for p, v in self_collision_depths(spec, result.qpos).items() if v > COLLISION_REPAIR_DEPTH}
        new = hits - listed - avoid
        if not new and (repaired or (not hits and pair_collision_depth(spec, result.qpos) <= COLLISION_REPAIR_DEPTH)):
            break
        avoid |= new
        backend = _solver(solver, spec, {**options, "self_collision": True, "collision_pairs": tuple(sorted(avoid))})
        result = refine(spec, backend, targets, backend.solve(targets))
        repaired = True
    if repaired:
        result.settings["collision_repair"] = True
    return result


def retarget_clip(
    bvh: str | Path,
    spec: RobotSpec,
    *,
    solver: str = "mink",
    fps: float | None = None,
    skeleton: str | None = None,
    frames: tuple[int, int] | None = None,
    clip_name: str | None = None,
    skill: str = "",
    progress: Callable[[int], None] | None = None,
    solver_options: dict | None = None,
) -> tuple[RobotClip, RetargetStats]:
    """Retarget one BVH file to one robot. See the module doc for the stages.

    ``fps``: the clip's frame rate; default the robot's control rate (robot.toml [sim] timestep x substeps),
    the only rate ``motionkit pack`` takes."""
    bvh = Path(bvh)
    fps = spec.control_rate if fps is None else fps
    keypoints, skel_name = load_keypoints(bvh, skeleton, frames)
    human = prepare_human(keypoints)
    geom = _geometry(spec)
    targets = build_targets(human, spec, geom, fps)
    options = dict(solver_options or {})
    backend = _solver(solver, spec, options)
    t0 = time.perf_counter()
    result = backend.solve(targets, progress=progress)
    result = refine(spec, backend, targets, result)
    if _can_repair(backend, options):
        result = _collision_repair(spec, solver, options, targets, result)
    clip, pen, cres = finish_clip(
        spec, result.qpos, targets, clip_name=clip_name or bvh.stem, solver_settings=result.settings,
        source=bvh, skeleton=skel_name, skill=skill,
    )
    seconds = time.perf_counter() - t0
    clip.source_frames = list(frames) if frames else []
    clip.model_sha256 = sha256_file(spec.model_file)
    clip.solver_settings = {**result.settings, "scale": targets.scale, "height_ratio": targets.height_ratio, "fps": fps}
    stats = RetargetStats(
        frames=clip.num_frames, seconds=seconds, worst_residual=float(clip.ik_residual.max()),
        worst_penetration=pen, worst_constraint=cres,
    )
    return clip, stats

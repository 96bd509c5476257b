"""From human keypoints to per-frame IK targets for one robot.

Steps, all vectorised over frames:

1. :func:`prepare_human`: normalise the motion (floor at z = 0 under the stance
   feet, origin under the first pelvis position, X forward at the first
   heading), detect foot contacts (heel and toe separately), lock planted feet,
   derive frames (pelvis, torso, feet) from keypoint *positions* only (no BVH
   rest-pose rotation offsets are needed), and measure bone lengths.
2. :class:`RobotGeometry`: the robot's leg length, straight-leg pelvis height,
   segment lengths, anchor offsets, limb lengths and stance width, measured on
   the MuJoCo model.
3. :func:`build_targets`: scale the human to the robot (no hand-tuned scale
   tables: ratios of measured lengths; pelvis height affine; limbs hang from the
   robot's own shoulders; knees by two-bone IK; step width mapped to the robot's
   stance; swing feet kept clear of the floor) and resample to the output rate
   (positions linearly, rotations by slerp).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from motionkit import rotations as R
from motionkit.errors import MotionkitError
from motionkit.filters import lowpass
from motionkit.retarget.post import resample_linear, resample_quat
from motionkit.robot import IKTarget, RobotSpec

# Parent of each keypoint on the human kinematic tree (for bone lengths).
KEYPOINT_PARENT = {
    "left_hip": "pelvis", "right_hip": "pelvis",
    "left_knee": "left_hip", "right_knee": "right_hip",
    "left_ankle": "left_knee", "right_ankle": "right_knee",
    "left_toe": "left_ankle", "right_toe": "right_ankle",
    "spine": "pelvis", "chest": "spine", "neck": "chest", "head": "chest",
    "left_shoulder": "chest", "right_shoulder": "chest",
    "left_elbow": "left_shoulder", "right_elbow": "right_shoulder",
    "left_wrist": "left_elbow", "right_wrist": "right_elbow",
}
SIDES = ("left", "right")
# m: swing-foot targets stay this much beyond the leg's shortest reach (a leg at its joint limit
# is where the IK converges slowest)
REACH_MARGIN = 0.03
# m: a swing foot's orientation weight falls from [ik] swing_orientation_factor_in_reach to
# swing_orientation_factor as its target is moved out to the leg's reach, over this much of the move
REACH_BLEND = 0.01


@dataclass(frozen=True)
class ContactParams:
    """Human foot-contact detection: a foot is in contact when its sole is low and slow."""

    max_height: float = 0.035  # m above the stance height
    max_speed: float = 0.45  # m/s horizontal speed of the foot centre
    min_frames: int = 2  # shorter contact or swing runs are merged away
    toe_joint_height: float = 0.02  # m, assumed height of the toe joint above the floor at stance
    blend_time: float = 0.1  # s, foot-lock blend before touchdown and after lift-off


@dataclass
class HumanMotion:
    """A normalised human motion at its source rate, metres, world Z up."""

    fps: float
    points: dict[str, np.ndarray]  # keypoint -> (T, 3)
    frames: dict[str, np.ndarray]  # pelvis/torso/left_foot/right_foot -> (T, 3, 3)
    sole: np.ndarray  # (T, 2, 3) foot centre on the sole, z = sole height above the floor
    foot_pitch: np.ndarray  # (T, 2) foot pitch relative to the flat stance pitch (rad)
    contact: np.ndarray  # (T, 2) bool
    bone: dict[str, float]  # keypoint -> length of the bone from its parent (m)
    leg_length: float  # hip -> knee -> ankle (m)
    straight_pelvis_height: float  # pelvis height above the floor with straight legs (m)

    @property
    def num_frames(self) -> int:
        return int(self.sole.shape[0])

    def chain_length(self, anchor: str, keypoint: str) -> float:
        """Sum of bone lengths from ``anchor`` up the tree to ``keypoint``."""
        total, k = 0.0, keypoint
        while k != anchor:
            if k not in KEYPOINT_PARENT:
                raise MotionkitError(f"keypoint '{anchor}' is not an ancestor of '{keypoint}'")
            total += self.bone[k]
            k = KEYPOINT_PARENT[k]
        return total


def _runs_filter(flags: np.ndarray, min_frames: int) -> np.ndarray:
    """Flip runs shorter than ``min_frames`` (both values) to their neighbours' value."""
    out = flags.copy()
    if min_frames <= 1 or len(out) == 0:
        return out
    for _ in range(2):
        change = np.flatnonzero(np.diff(out.astype(np.int8))) + 1
        starts = np.concatenate([[0], change])
        ends = np.concatenate([change, [len(out)]])
        for s, e in zip(starts, ends):
            if e - s < min_frames and s > 0 and e < len(out):
                out[s:e] = out[s - 1]
    return out


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges where ``flags`` is true."""
    d = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def lock_feet(xy: np.ndarray, yaw: np.ndarray, contact: np.ndarray, blend_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Foot locking: during each contact the foot centre and heading are held at their
    median over the contact; the swing before and after is blended into the lock
    over ``blend_frames`` so the trajectory stays continuous. Removes the sliding a
    mocap foot shows while "planted" (and that contact thresholds let through)."""
    xy = xy.copy()
    yaw = np.unwrap(yaw)
    out_yaw = yaw.copy()
    T = len(xy)
    for s, e in _runs(contact):
        lock_xy = np.median(xy[s:e], axis=0)
        lock_yaw = float(np.median(yaw[s:e]))
        d_in, d_out = lock_xy - xy[s], lock_xy - xy[e - 1]
        y_in, y_out = lock_yaw - yaw[s], lock_yaw - yaw[e - 1]
        xy_new = xy.copy()
        xy_new[s:e] = lock_xy
        out_yaw[s:e] = lock_yaw
        for k in range(1, blend_frames + 1):
            u = 1.0 - k / (blend_frames + 1)
            w = u * u * (3.0 - 2.0 * u)  # smoothstep: no kink where the blend starts
            if s - k >= 0 and not contact[s - k]:
                xy_new[s - k] += w * d_in
                out_yaw[s - k] += w * y_in
            if e - 1 + k < T and not contact[e - 1 + k]:
                xy_new[e - 1 + k] += w * d_out
                out_yaw[e - 1 + k] += w * y_out
        xy = xy_new
    return xy, out_yaw


def detect_contacts(heights: list[np.ndarray], points: list[np.ndarray], fps: float, p: ContactParams) -> np.ndarray:
    """(T,) contact flags of one foot: any of its points (heel/ankle, toe) low and slow.

    ``heights`` are each point's height above its stance height, ``points`` its
    (T, 2) horizontal track. Testing points separately catches heel strike (the
    heel is planted while the toe still moves) and toe-off (the reverse), i.e.
    the double support that a whole-foot test misses.
    """
    T = len(heights[0])
    flags = np.zeros(T, dtype=bool)
    for h, xy in zip(heights, points):
        speed = np.linalg.norm(np.gradient(xy, 1.0 / fps, axis=0), axis=-1) if T > 1 else np.zeros(T)
        flags |= (h < p.max_height) & (speed < p.max_speed)
    return _runs_filter(flags, p.min_frames)


def _robust_foot_yaw(v: np.ndarray, pelvis_yaw: np.ndarray, min_horizontal: float = 0.5,
                     max_relative: float = np.radians(60.0)) -> np.ndarray:
    """Foot heading from the ankle->toe vector ``v`` (T, 3).

    When the foot points steeply down (push-off, swing) its horizontal part is
    short and its yaw meaningless, and once the vector tips past the vertical
    (the toe behind the ankle) its yaw is off by half a turn: frames whose
    horizontal part is short or whose heading is more than ``max_relative``
    from the pelvis heading are not used; there the foot's yaw relative to the
    pelvis is interpolated from the neighbouring well-defined frames.
    """
    horiz = np.linalg.norm(v[:, :2], axis=-1)
    raw = np.arctan2(v[:, 1], v[:, 0])
    rel = np.arctan2(np.sin(raw - pelvis_yaw), np.cos(raw - pelvis_yaw))
    ok = (horiz > min_horizontal * np.linalg.norm(v, axis=-1).clip(1e-9)) & (np.abs(rel) < max_relative)
    if ok.any() and not ok.all():
        idx = np.flatnonzero(ok)
        rel = np.interp(np.arange(len(rel)), idx, np.unwrap(rel[idx]))
    elif not ok.any():
        rel = np.zeros_like(rel)
    return pelvis_yaw + rel


# Keypoints prepare_human needs from every skeleton map.
REQUIRED_KEYPOINTS = ("pelvis", "left_hip", "right_hip", "left_ankle", "right_ankle", "left_toe", "right_toe",
                      "spine", "left_shoulder", "right_shoulder")


def _keypoint_tracks(keypoints, filter_hz: float | None) -> dict[str, np.ndarray]:
    """Every keypoint's (T, 3) trajectory, low-passed at ``filter_hz``; an error naming a missing required one."""
    fps = float(keypoints.fps)
    P = {n: lowpass(np.asarray(keypoints.get(n), dtype=float), fps, filter_hz) for n in keypoints.names}
    for need in REQUIRED_KEYPOINTS:
        if need not in P:
            raise MotionkitError(f"skeleton map gives no '{need}' keypoint", keypoints.source)
    return P


def _to_start_frame(P: dict[str, np.ndarray], fps: float) -> dict[str, np.ndarray]:
    """``P`` with the origin under the first pelvis position and X along the heading of the first half second
    (the pelvis frame from the hip line and the spine)."""
    T = P["pelvis"].shape[0]
    pelvis_R = R.frame_from_yz(P["left_hip"] - P["right_hip"], P["spine"] - P["pelvis"])
    yaw = R.yaw_of_matrix(pelvis_R)
    n0 = max(1, min(T, int(round(0.5 * fps))))
    yaw0 = float(np.arctan2(np.sin(yaw[:n0]).mean(), np.cos(yaw[:n0]).mean()))
    Rz = R.axis_rotation("Z", -yaw0)
    origin = P["pelvis"][0] * np.array([1.0, 1.0, 0.0])
    return {n: (p - origin) @ Rz.T for n, p in P.items()}


def _to_floor(P: dict[str, np.ndarray], toe_joint_height: float
              ) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, float]]:
    """``P`` lowered onto the floor (z = 0 ``toe_joint_height`` below the lower toe joint's stance height: robust to
    soles below the floor), with the toe and ankle joints' stance heights (5th percentiles) above it per side."""
    toe_stance = {s: np.percentile(P[f"{s}_toe"][:, 2], 5) for s in SIDES}
    ankle_stance = {s: np.percentile(P[f"{s}_ankle"][:, 2], 5) for s in SIDES}
    floor = min(toe_stance.values()) - toe_joint_height
    P = {n: p - np.array([0.0, 0.0, floor]) for n, p in P.items()}
    toe_stance = {s: v - floor for s, v in toe_stance.items()}
    ankle_stance = {s: v - floor for s, v in ankle_stance.items()}
    return P, toe_stance, ankle_stance


def _trunk_frames(P: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The (T, 3, 3) pelvis, torso and trunk frames from keypoint positions."""
    return {
        "pelvis": R.frame_from_yz(P["left_hip"] - P["right_hip"], P["spine"] - P["pelvis"]),
        # The trunk line runs from the hip midpoint to the base of the neck (the head joint without
        # a neck keypoint): the shoulder joints sit behind it, and aiming the robot's torso at them
        # leaned it back by 3-5 degrees where the person stands upright.
        "torso": R.frame_from_yz(
            P["left_shoulder"] - P["right_shoulder"],
            P["neck" if "neck" in P else "head"] - 0.5 * (P["left_hip"] + P["right_hip"]),
        ),
        # The same line with the hips' lateral axis: the pelvis target of a robot with no torso
        # target (one rigid trunk, e.g. BHL and Cassie) takes this frame.
        "trunk": R.frame_from_yz(
            P["left_hip"] - P["right_hip"],
            P["neck" if "neck" in P else "head"] - 0.5 * (P["left_hip"] + P["right_hip"]),
        ),
    }


@dataclass
class _FootTrack:
    """One foot over the clip: sole centre and height, heading, pitch from the flat stance, contact."""

    centre: np.ndarray  # (T, 2) sole centre (locked while planted, low-passed)
    height: np.ndarray  # (T,) sole height above the floor
    pitch: np.ndarray  # (T,) pitch relative to the flat stance pitch (rad)
    yaw: np.ndarray  # (T,) heading (rad; locked while planted, low-passed)
    contact: np.ndarray  # (T,) bool


def _foot_track(a: np.ndarray, t: np.ndarray, ankle_stance: float, toe_stance: float, pelvis_yaw: np.ndarray,
                fps: float, contact: ContactParams, filter_hz: float | None) -> _FootTrack:
    """The foot from its ankle ``a`` and toe ``t`` joints (T, 3) and their stance heights."""
    v = t - a
    foot_yaw = _robust_foot_yaw(v, pelvis_yaw)
    # Pitch in the foot's vertical plane, signed along its heading: it keeps growing (past
    # 90 degrees from the horizontal) when the toe swings behind the ankle.
    along = v[:, 0] * np.cos(foot_yaw) + v[:, 1] * np.sin(foot_yaw)
    pitch = np.arctan2(-v[:, 2], along)
    height = np.maximum(np.minimum(a[:, 2] - ankle_stance, t[:, 2] - toe_stance), 0.0)
    centre = 0.5 * (a[:, :2] + t[:, :2])
    c = detect_contacts([a[:, 2] - ankle_stance, t[:, 2] - toe_stance], [a[:, :2], t[:, :2]], fps, contact)
    centre, foot_yaw = lock_feet(centre, foot_yaw, c, blend_frames=int(round(contact.blend_time * fps)))
    centre, foot_yaw = lowpass(centre, fps, filter_hz), lowpass(foot_yaw, fps, filter_hz)
    flat = c & (height < 0.5 * contact.max_height)
    rest_pitch = float(np.median(pitch[flat])) if flat.any() else float(np.median(pitch))
    return _FootTrack(centre=centre, height=height, pitch=pitch - rest_pitch, yaw=foot_yaw, contact=c)


def _bone_lengths(P: dict[str, np.ndarray]) -> dict[str, float]:
    """Median length of every bone of :data:`KEYPOINT_PARENT` whose two keypoints the skeleton has."""
    bone = {}
    for k, parent in KEYPOINT_PARENT.items():
        if k in P and parent in P:
            bone[k] = float(np.median(np.linalg.norm(P[k] - P[parent], axis=-1)))
    return bone


def prepare_human(keypoints, contact: ContactParams = ContactParams(), filter_hz: float | None = None) -> HumanMotion:
    """Normalise keypoints (see module doc). ``keypoints`` is a :class:`motionkit.skeleton.Keypoints`.

    ``filter_hz`` low-passes the keypoint trajectories first (mocap jitter becomes
    robot joint jitter otherwise); walking and running live well below 6 Hz.
    """
    fps = float(keypoints.fps)
    P = _to_start_frame(_keypoint_tracks(keypoints, filter_hz), fps)
    P, toe_stance, ankle_stance = _to_floor(P, contact.toe_joint_height)
    T = P["pelvis"].shape[0]
    sole = np.zeros((T, 2, 3))
    pitch_rel = np.zeros((T, 2))
    contacts = np.zeros((T, 2), dtype=bool)
    frames = _trunk_frames(P)
    pelvis_yaw = R.yaw_of_matrix(frames["pelvis"])
    for i, s in enumerate(SIDES):
        foot = _foot_track(P[f"{s}_ankle"], P[f"{s}_toe"], ankle_stance[s], toe_stance[s], pelvis_yaw, fps, contact,
                           filter_hz)
        pitch_rel[:, i] = foot.pitch
        frames[f"{s}_foot"] = R.axis_rotation("Z", foot.yaw) @ R.axis_rotation("Y", pitch_rel[:, i])
        sole[:, i, :2] = foot.centre
        sole[:, i, 2] = foot.height
        contacts[:, i] = foot.contact

    bone = _bone_lengths(P)
    leg = 0.5 * sum(bone[f"{s}_knee"] + bone[f"{s}_ankle"] for s in SIDES)
    hip_mid = 0.5 * (P["left_hip"] + P["right_hip"])
    pelvis_above_hips = float(np.median(P["pelvis"][:, 2] - hip_mid[:, 2]))
    ankle_height = float(np.mean(list(ankle_stance.values())))
    straight = pelvis_above_hips + leg + ankle_height
    return HumanMotion(
        fps=fps, points=P, frames=frames, sole=sole, foot_pitch=pitch_rel, contact=contacts,
        bone=bone, leg_length=leg, straight_pelvis_height=straight,
    )


@dataclass
class RobotGeometry:
    """Lengths measured on the robot model that the scaling needs."""

    leg_length: float
    straight_pelvis_height: float  # root height above the lowest sole point at the scale configuration
    foot_half_length: dict[str, float]
    segment: dict[str, float] = field(default_factory=dict)  # target name -> robot anchor->body length
    anchor_offset: dict[str, np.ndarray] = field(default_factory=dict)  # target -> anchor pos in parent frame
    # limb targets: name -> (upper length, lower length, root body in root-target frame, end body in end-target frame)
    limb: dict[str, tuple[float, float, np.ndarray, np.ndarray]] = field(default_factory=dict)
    # foot target name -> lateral offset (m) of its site from the pelvis target's site at the nominal pose
    foot_lateral: dict[str, float] = field(default_factory=dict)
    # limb targets: name -> offsets (m) of root -> middle and middle -> end along the middle joint's
    # hinge axis (a thigh that steps out sideways, as on G1 and BHL, puts the knee beside the hip-ankle line)
    limb_offset: dict[str, tuple[float, float]] = field(default_factory=dict)
    # foot target name -> (leg root body position in the pelvis target's frame at the nominal pose,
    # shortest leg-root -> foot-site distance the leg can fold to within its joint limits)
    foot_reach: dict[str, tuple[np.ndarray, float]] = field(default_factory=dict)

    @classmethod
    def measure(cls, spec: RobotSpec) -> "RobotGeometry":
        m = spec.ik_model
        d = mujoco.MjData(m)
        sc = spec.scale
        if sc.at == "zero":
            d.qpos[:] = m.qpos0
            root = m.body(spec.root_body).jntadr[0]
            a = m.jnt_qposadr[root]
            d.qpos[a : a + 7] = (0, 0, spec.nominal_root_height, 1, 0, 0, 0)
        else:
            d.qpos[:] = spec.nominal_qpos(m)
        mujoco.mj_kinematics(m, d)

        def body_pos(b: str) -> np.ndarray:
            return d.xpos[m.body(b).id].copy()

        lowest = min(_lowest_sole_z(spec, m, d, side) for side in SIDES)
        root_z = body_pos(spec.root_body)[2]
        if sc.bodies is not None:
            leg = float(np.linalg.norm(body_pos(sc.bodies[0]) - body_pos(sc.bodies[1])))
        else:
            leg = float(root_z - lowest)
        half = {}
        dn0 = mujoco.MjData(m)
        dn0.qpos[:] = spec.nominal_qpos(m)
        mujoco.mj_kinematics(m, dn0)
        for side in SIDES:
            f = spec.feet[side]
            b = m.body(f.body).id
            world_x = f.points @ dn0.xmat[b].reshape(3, 3)[0]  # forward extent when standing
            half[side] = 0.5 * float(np.ptp(world_x)) if len(world_x) else 0.0
        geom = cls(leg_length=leg, straight_pelvis_height=float(root_z - lowest), foot_half_length=half)
        if spec.ik is not None:
            # Anchor offsets are measured at the nominal pose, where target sites are world-aligned.
            dn = mujoco.MjData(m)
            dn.qpos[:] = spec.nominal_qpos(m)
            mujoco.mj_kinematics(m, dn)
            targets = {t.name: t for t in spec.ik.targets}
            pelvis_t = next((t for t in spec.ik.targets if t.keypoint == "pelvis"), None)
            for t in spec.ik.targets:
                if pelvis_t is not None and t.keypoint in ("left_foot", "right_foot"):
                    ps, fs = m.site(pelvis_t.site).id, m.site(t.site).id
                    geom.foot_lateral[t.name] = float(dn.site_xpos[fs, 1] - dn.site_xpos[ps, 1])
                    root_b = _leg_root(m, m.body(t.body).id, m.body(spec.root_body).id)
                    if root_b is not None:
                        Rp = dn.site_xmat[ps].reshape(3, 3)
                        geom.foot_reach[t.name] = (Rp.T @ (dn.xpos[root_b] - dn.site_xpos[ps]),
                                                   _shortest_reach(m, spec.nominal_qpos(m), root_b, m.body(t.body).id, fs))
                if t.limb is not None:
                    root_t, end_t, root_b, end_b = t.limb
                    upper = float(np.linalg.norm(body_pos(t.body) - body_pos(root_b)))
                    lower = float(np.linalg.norm(body_pos(end_b) - body_pos(t.body)))
                    rs, es = m.site(targets[root_t].site).id, m.site(targets[end_t].site).id
                    in_root = dn.site_xmat[rs].reshape(3, 3).T @ (dn.xpos[m.body(root_b).id] - dn.site_xpos[rs])
                    in_end = dn.site_xmat[es].reshape(3, 3).T @ (dn.xpos[m.body(end_b).id] - dn.site_xpos[es])
                    geom.limb[t.name] = (upper, lower, in_root, in_end)
                    geom.limb_offset[t.name] = _limb_offsets(m, dn, t.body, root_b, end_b, rs)
                if t.relative_to is None:
                    continue
                assert t.robot_anchor is not None
                geom.segment[t.name] = float(np.linalg.norm(body_pos(t.body) - body_pos(t.robot_anchor)))
                parent_site = m.site(targets[t.relative_to].site).id
                Rp = dn.site_xmat[parent_site].reshape(3, 3)
                geom.anchor_offset[t.name] = Rp.T @ (dn.xpos[m.body(t.robot_anchor).id] - dn.site_xpos[parent_site])
        return geom


def _limb_offsets(m: mujoco.MjModel, d: mujoco.MjData, mid: str, root: str, end: str,
                  root_site: int) -> tuple[float, float]:
    """Offsets of root -> middle and middle -> end bodies along the middle body's hinge axis
    at the pose in ``d``, the axis signed like (forward x down) of the root target's frame
    (so the offset is positive outward on a left leg). (0, 0) when the body has no hinge."""
    b = m.body(mid).id
    hinge = [j for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])
             if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE] if m.body_jntnum[b] > 0 else []
    if not hinge:
        return 0.0, 0.0
    axis = d.xaxis[hinge[0]].copy()
    Rr = d.site_xmat[root_site].reshape(3, 3)
    pr, pm, pe = (d.xpos[m.body(n).id] for n in (root, mid, end))
    if np.dot(axis, np.cross(Rr[:, 0], pe - pr)) < 0:
        axis = -axis
    return float(np.dot(pm - pr, axis)), float(np.dot(pe - pm, axis))


def _leg_root(m: mujoco.MjModel, body: int, root: int) -> int | None:
    """The ancestor of ``body`` whose parent is the ``root`` body (the leg's first link)."""
    b = body
    while b > 0 and m.body_parentid[b] != root:
        b = int(m.body_parentid[b])
    return b if b > 0 else None


def _shortest_reach(m: mujoco.MjModel, q0: np.ndarray, leg_root: int, foot: int, site: int) -> float:
    """Shortest distance from the leg root body to the foot site that the leg's own hinge joints
    reach within their limits (closed chains projected), by coordinate search from ``q0``:
    each joint between the two bodies tries its limits and its middle, keeping what folds more."""
    from motionkit.retarget.solver_common import project_equalities

    path, b = [], foot
    while b != leg_root and b > 0:
        path.append(b)
        b = int(m.body_parentid[b])
    joints = [j for b in path for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])
              if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and m.jnt_limited[j]]
    d = mujoco.MjData(m)

    def dist(q: np.ndarray) -> tuple[float, np.ndarray]:
        d.qpos[:] = q
        if m.neq:
            project_equalities(m, d)
        mujoco.mj_kinematics(m, d)
        return float(np.linalg.norm(d.site_xpos[site] - d.xpos[leg_root])), d.qpos.copy()

    best, q = dist(q0)
    for _ in range(2):
        for j in joints:
            a = m.jnt_qposadr[j]
            lo, hi = m.jnt_range[j]
            for v in (lo, hi, 0.5 * (lo + hi)):
                trial = q.copy()
                trial[a] = v
                dd, qq = dist(trial)
                if dd < best - 1e-6:
                    best, q = dd, qq
    return best


def _lowest_sole_z(spec: RobotSpec, m: mujoco.MjModel, d: mujoco.MjData, side: str) -> float:
    f = spec.feet[side]
    b = m.body(f.body).id
    world = d.xpos[b] + f.points @ d.xmat[b].reshape(3, 3).T
    return float(world[:, 2].min())


@dataclass
class Targets:
    """Per-frame targets at the output rate. World targets are in the world frame;
    relative targets in their parent target's frame."""

    fps: float
    names: list[str]
    pos: dict[str, np.ndarray]  # (T, 3)
    quat: dict[str, np.ndarray]  # (T, 4) wxyz
    contact: np.ndarray  # (T, 2) bool
    scale: float
    height_ratio: float
    orientation_scale: dict[str, np.ndarray] = field(default_factory=dict)  # (T,) weight multipliers
    position_scale: dict[str, np.ndarray] = field(default_factory=dict)  # (T,) weight multipliers
    # foot targets: (T,) height (m) the foot's lowest sole point should have (the scaled human's)
    sole_height: dict[str, np.ndarray] = field(default_factory=dict)
    # knee hinges of two-bone limb targets: joint name -> (T,) the human's knee flexion (rad, the
    # hinge's sign, clipped to its limits); the solvers pull the hinge to it at [ik] knee_weight
    joint_ref: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.contact.shape[0])


def _human_point(h: HumanMotion, key: str) -> np.ndarray:
    if key in h.points:
        return h.points[key]
    if key == "torso":
        return h.points["chest"]
    if key in ("left_foot", "right_foot"):
        return h.sole[:, SIDES.index(key.split("_")[0])]
    raise MotionkitError(f"unknown human keypoint or frame '{key}'")


def _two_bone_target(h: HumanMotion, t: IKTarget, geom: RobotGeometry, pos: dict, rot: dict) -> np.ndarray:
    """Middle-joint target from the robot's segment lengths, bent like the human limb."""
    assert t.limb is not None
    root_t, end_t = t.limb[0], t.limb[1]
    if root_t not in pos or end_t not in pos or root_t not in rot or end_t not in rot:
        raise MotionkitError(f"target '{t.name}': limb targets must come earlier and have orientations")
    upper, lower, in_root, in_end = geom.limb[t.name]
    a = pos[root_t] + np.einsum("tij,j->ti", R.quat_to_matrix(rot[root_t]), in_root)
    b = pos[end_t] + np.einsum("tij,j->ti", R.quat_to_matrix(rot[end_t]), in_end)
    ab = b - a
    u = ab / np.linalg.norm(ab, axis=-1, keepdims=True).clip(1e-9)
    # Bending direction: the human middle joint's offset from its root-end line.
    anchor = KEYPOINT_PARENT[t.keypoint]
    end = next(k for k, v in KEYPOINT_PARENT.items() if v == t.keypoint)
    hm, ha, he = h.points[t.keypoint], h.points[anchor], h.points[end]
    hu = he - ha
    hu /= np.linalg.norm(hu, axis=-1, keepdims=True).clip(1e-9)
    w = (hm - ha) - np.sum((hm - ha) * hu, axis=-1, keepdims=True) * hu
    # A nearly straight human limb gives a noisy direction: bias it towards the
    # end target's forward axis (knees bend over the toes), 2 cm of offset's worth.
    fwd = R.quat_to_matrix(rot[end_t])[..., :, 0]
    w = w + 0.02 * fwd
    w -= np.sum(w * u, axis=-1, keepdims=True) * u
    w /= np.linalg.norm(w, axis=-1, keepdims=True).clip(1e-9)
    # The limb bends in the plane normal to the middle hinge: move root and end into that plane
    # by their offsets along the hinge axis (normal to the bending direction and the limb line).
    off_u, off_l = geom.limb_offset.get(t.name, (0.0, 0.0))
    if off_u or off_l:
        n = np.cross(w, u)
        n /= np.linalg.norm(n, axis=-1, keepdims=True).clip(1e-9)
        a = a + off_u * n
        b = b - off_l * n
        upper = float(np.sqrt(max(upper**2 - off_u**2, 1e-12)))
        lower = float(np.sqrt(max(lower**2 - off_l**2, 1e-12)))
        ab = b - a
        u = ab / np.linalg.norm(ab, axis=-1, keepdims=True).clip(1e-9)
        w -= np.sum(w * u, axis=-1, keepdims=True) * u
        w /= np.linalg.norm(w, axis=-1, keepdims=True).clip(1e-9)
    d = np.clip(np.linalg.norm(ab, axis=-1), 1e-6, upper + lower - 1e-6)
    along = (upper**2 - lower**2 + d**2) / (2 * d)
    across = np.sqrt(np.clip(upper**2 - along**2, 0.0, None))
    return a + along[:, None] * u + across[:, None] * w


def _scale_factor(h: HumanMotion, spec: RobotSpec, geom: RobotGeometry) -> float:
    """The human -> robot length scale of robot.toml [scale]: a fixed factor, the straight-leg pelvis
    height ratio, or the leg length ratio."""
    sc = spec.scale
    if sc.rule == "fixed":
        return float(sc.factor)
    if sc.rule == "height":
        return geom.straight_pelvis_height / h.straight_pelvis_height
    return geom.leg_length / h.leg_length


@dataclass
class _Sources:
    """Targets at the human's frame rate, filled in robot.toml's target order (later targets read
    earlier ones)."""

    pos: dict[str, np.ndarray] = field(default_factory=dict)  # (T, 3)
    rot: dict[str, np.ndarray] = field(default_factory=dict)  # (T, 4) wxyz
    sole: dict[str, np.ndarray] = field(default_factory=dict)  # (T,) foot targets' lowest-point height
    fold: dict[str, np.ndarray] = field(default_factory=dict)  # (T,) m, how far _fold_to_reach moved foot targets


def _fold_to_reach(p: np.ndarray, h: HumanMotion, t: IKTarget, spec: RobotSpec, geom: RobotGeometry, side: int,
                   src: _Sources) -> None:
    """In place: a swing foot the leg cannot fold to (a runner's heel kicked up to the seat, on a leg
    whose knee stops early) is moved out along the hip -> foot line to the reach the leg has: else the
    IK drags the pelvis after it."""
    assert spec.ik is not None
    pelvis_t = next((o for o in spec.ik.targets if o.keypoint == "pelvis"), None)
    if t.name in geom.foot_reach and pelvis_t is not None and pelvis_t.name in src.rot:
        offset, reach = geom.foot_reach[t.name]
        hip = src.pos[pelvis_t.name] + R.quat_to_matrix(src.rot[pelvis_t.name]) @ offset
        v = p - hip
        dist = np.linalg.norm(v, axis=-1)
        w = 0.03  # m, width of the smooth bound (softplus): no kink in the trajectory
        lim = reach + REACH_MARGIN
        folded = lim + w * np.logaddexp(0.0, (dist - lim) / w)
        swing = ~h.contact[:, side]
        p[swing] = hip[swing] + v[swing] * (folded / dist.clip(1e-9))[swing, None]
        src.fold[t.name] = np.where(swing, folded - dist, 0.0)


def _step_width_shift(p: np.ndarray, h: HumanMotion, t: IKTarget, geom: RobotGeometry, s: float,
                      side: int) -> None:
    """In place. Step width: the human's mean lateral foot offset from the pelvis becomes the robot's
    nominal stance offset (robots' hips are wider or narrower than people's). Along the walking
    direction's normal: the pelvis heading, low-passed so that its sway within a step does not drag a
    planted foot sideways."""
    yaw = lowpass(np.unwrap(R.yaw_of_matrix(h.frames["pelvis"])), h.fps, 0.5)
    lateral_dir = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=-1)
    rel = p - s * h.points["pelvis"]
    human_lateral = float(np.median(np.sum(rel * lateral_dir, axis=-1)))
    if t.name in geom.foot_lateral:
        # Held still while the foot is planted (the heading turns under a planted foot
        # and would slide it), blended in and out like the foot lock.
        shift = (geom.foot_lateral[t.name] - human_lateral) * lateral_dir[:, :2]
        shift, _ = lock_feet(shift, np.zeros(len(shift)), h.contact[:, side],
                             blend_frames=int(round(ContactParams().blend_time * h.fps)))
        p[:, :2] += shift


def _foot_target(p: np.ndarray, h: HumanMotion, t: IKTarget, spec: RobotSpec, geom: RobotGeometry, s: float,
                 frame: np.ndarray | None, src: _Sources) -> np.ndarray:
    """In place on the scaled sole point ``p``: a foot target. A rigid robot foot cannot copy the toe
    break: its pitch is clamped and the sole centre lifted so the lowest sole corner stays at the human's
    height (recorded in ``src.sole``); then reach, swing clearance and step width. Returns its frame."""
    assert spec.ik is not None
    side = SIDES.index(t.keypoint.split("_")[0])
    pitch = np.clip(h.foot_pitch[:, side], -spec.ik.max_foot_pitch, spec.ik.max_foot_pitch)
    assert frame is not None
    frame = R.axis_rotation("Z", R.yaw_of_matrix(frame)) @ R.axis_rotation("Y", pitch)
    half = geom.foot_half_length[SIDES[side]]
    src.sole[t.name] = p[:, 2].copy()  # the lowest point's height, before the pitch lift
    p[:, 2] += half * np.abs(np.sin(pitch))
    _fold_to_reach(p, h, t, spec, geom, side, src)
    # A swinging foot stays clear of the floor (IK error would otherwise let it
    # dip below the planted foot at touchdown and lift the whole robot).
    swing = ~h.contact[:, side]
    p[swing, 2] = np.maximum(p[swing, 2], spec.ik.swing_clearance)
    _step_width_shift(p, h, t, geom, s, side)
    return frame


def _world_target(h: HumanMotion, t: IKTarget, spec: RobotSpec, geom: RobotGeometry, s: float,
                  frame: np.ndarray | None, src: _Sources) -> tuple[np.ndarray, np.ndarray | None]:
    """A world-frame target: the human point scaled by ``s``; the pelvis height affine, the feet by
    :func:`_foot_target`. Returns (positions, frame)."""
    p = _human_point(h, t.keypoint) * s
    if t.keypoint == "pelvis":
        # Affine in height: the straight-leg pelvis heights match, and the
        # drop below straight (leg compression) scales with the leg ratio.
        p[:, 2] = geom.straight_pelvis_height - s * (h.straight_pelvis_height - h.points["pelvis"][:, 2])
    elif t.keypoint.endswith("_foot"):
        frame = _foot_target(p, h, t, spec, geom, s, frame, src)
    return p, frame


def _relative_target(h: HumanMotion, t: IKTarget, spec: RobotSpec, geom: RobotGeometry, by_name: dict[str, IKTarget],
                     frame: np.ndarray | None, src: _Sources) -> tuple[np.ndarray, np.ndarray | None]:
    """A target in its parent target's frame (``by_name[t.relative_to]``): the human segment from the
    anchor, scaled to the robot's segment length. Returns (positions, frame in the parent's frame)."""
    assert spec.ik is not None and t.relative_to is not None
    parent = by_name[t.relative_to]
    Rp = h.frames.get(parent.keypoint)
    if Rp is None:
        raise MotionkitError(f"target '{t.name}': relative_to '{parent.name}' has no human frame")
    human_len = h.chain_length(t.anchor, t.keypoint)
    k = geom.segment[t.name] / human_len
    rel = np.einsum("tji,tj->ti", Rp, _human_point(h, t.keypoint) - _human_point(h, t.anchor))
    # Chain: when an earlier target in the same frame follows the anchor keypoint,
    # hang this segment from that target (elbow -> hand), else from the robot anchor.
    chain = next((o for o in spec.ik.targets[: spec.ik.targets.index(t)]
                  if o.keypoint == t.anchor and o.relative_to == t.relative_to), None)
    base = src.pos[chain.name] if chain is not None else geom.anchor_offset[t.name]
    p = base + k * rel
    if t.min_lateral is not None:
        side = np.sign(geom.anchor_offset[t.name][1]) or 1.0
        p[:, 1] = side * np.maximum(side * p[:, 1], t.min_lateral)
    if frame is not None:
        frame = np.einsum("tji,tjk->tik", Rp, frame)
    return p, frame


def _weight_scales(spec: RobotSpec, contact: np.ndarray,
                   fold: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Per-frame weight multipliers of the foot targets: (orientation, position), the swing foot's
    orientation and the stance foot's position scaled by robot.toml [ik]. In swing the orientation
    factor is ``swing_orientation_factor_in_reach`` (default ``swing_orientation_factor``) while the
    target lies within the leg's reach, falling to ``swing_orientation_factor`` as ``fold`` (T,) (m,
    how far the target was moved out to the reach) grows over REACH_BLEND."""
    assert spec.ik is not None
    lo = spec.ik.swing_orientation_factor
    hi = lo if spec.ik.swing_orientation_factor_in_reach is None else spec.ik.swing_orientation_factor_in_reach
    oscale, pscale = {}, {}
    for t in spec.ik.targets:
        if t.keypoint in ("left_foot", "right_foot"):
            c = contact[:, SIDES.index(t.keypoint.split("_")[0])]
            moved = fold.get(t.name, np.zeros(len(c)))
            oscale[t.name] = np.where(c, 1.0, lo + (hi - lo) * np.exp(-moved / REACH_BLEND))
            pscale[t.name] = np.where(c, spec.ik.stance_position_factor, 1.0)
    return oscale, pscale


def build_targets(h: HumanMotion, spec: RobotSpec, geom: RobotGeometry, fps: float) -> Targets:
    """Scale ``h`` to the robot and resample to ``fps`` (see module doc)."""
    if spec.ik is None:
        raise MotionkitError(f"robot {spec.name} has no [ik] section", spec.directory / "robot.toml")
    s = _scale_factor(h, spec, geom)
    ratio = geom.straight_pelvis_height / h.straight_pelvis_height  # reported only
    by_name: dict[str, IKTarget] = {t.name: t for t in spec.ik.targets}
    src = _Sources()
    # One rigid trunk: no torso target, or one on the pelvis target's body (Digit's base).
    pelvis_body = next((t.body for t in spec.ik.targets if t.keypoint == "pelvis"), None)
    rigid_trunk = all(t.body == pelvis_body for t in spec.ik.targets if t.keypoint == "torso")
    for t in spec.ik.targets:
        frame = h.frames.get(t.keypoint)
        if t.keypoint == "pelvis" and rigid_trunk and "trunk" in h.frames:
            frame = h.frames["trunk"]
        if t.relative_to is None:
            p, frame = _world_target(h, t, spec, geom, s, frame, src)
        else:
            p, frame = _relative_target(h, t, spec, geom, by_name, frame, src)
        if t.limb is not None:
            p = _two_bone_target(h, t, geom, src.pos, src.rot)
        src.pos[t.name] = p
        if frame is not None:
            src.rot[t.name] = R.matrix_to_quat(frame)
    pos = {n: resample_linear(p, h.fps, fps) for n, p in src.pos.items()}
    quat = {n: resample_quat(R.quat_continuous(q), h.fps, fps) for n, q in src.rot.items()}
    T = next(iter(pos.values())).shape[0]
    for n in by_name:
        if n not in quat:
            quat[n] = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
    contact = resample_linear(h.contact.astype(float), h.fps, fps) > 0.5
    fold = {n: resample_linear(v, h.fps, fps) for n, v in src.fold.items()}
    oscale, pscale = _weight_scales(spec, contact, fold)
    sole = {n: resample_linear(np.maximum(v, 0.0), h.fps, fps) for n, v in src.sole.items()}
    joint_ref = {j: resample_linear(v, h.fps, fps) for j, v in knee_references(h, spec).items()}
    return Targets(fps=fps, names=list(by_name), pos=pos, quat=quat, contact=contact, scale=s, height_ratio=ratio,
                   orientation_scale=oscale, position_scale=pscale, sole_height=sole, joint_ref=joint_ref)


def knee_hinge(m: mujoco.MjModel, body: str) -> int | None:
    """The first limited hinge joint of ``body`` (a two-bone limb's middle body), or None."""
    b = m.body(body).id
    for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
        if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            return j
    return None


def human_knee_flexion(h: HumanMotion, side: str) -> np.ndarray:
    """(T,) the human's knee flexion (rad): the angle between thigh (hip -> knee) and shin (knee -> ankle)."""
    a = h.points[f"{side}_knee"] - h.points[f"{side}_hip"]
    b = h.points[f"{side}_ankle"] - h.points[f"{side}_knee"]
    c = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)).clip(1e-12)
    return np.arccos(np.clip(c, -1.0, 1.0))


def knee_references(h: HumanMotion, spec: RobotSpec) -> dict[str, np.ndarray]:
    """Knee hinge joint name -> (T,) the human's flexion at the source rate, with the hinge's sign
    (the side of its range that is larger: knees bend one way) and clipped to its limits: the
    flexion the robot can copy. Only for knee targets (two-bone limbs ending at a knee keypoint) with
    a hinge joint on their body, and only when [ik] knee_weight > 0."""
    if spec.ik is None or spec.ik.knee_weight <= 0:
        return {}
    m = spec.ik_model
    out = {}
    for t in spec.ik.targets:
        if t.limb is None or t.keypoint not in ("left_knee", "right_knee"):
            continue
        j = knee_hinge(m, t.body)
        if j is None or f"{t.keypoint.split('_')[0]}_hip" not in h.points:
            continue
        lo, hi = (m.jnt_range[j] if m.jnt_limited[j] else (-np.pi, np.pi))
        sign = 1.0 if hi >= -lo else -1.0
        flex = human_knee_flexion(h, t.keypoint.split("_")[0])
        out[m.joint(j).name] = np.clip(sign * flex, lo, hi)
    return out

"""Style fidelity: how closely a robot clip keeps the look of its source motion.

`motionkit validate` reports three figures next to the same quantity measured on
the clip's source motion, normalised and scaled exactly as retargeting does
(:func:`~motionkit.retarget.targets.prepare_human`, times the clip's
``solver_settings["scale"]``, resampled to the clip's rate):

* **swing clearance** (per foot, m): median over the human's swing frames of
  the foot's lowest point above the floor (robot: lowest sole point; human: the
  lower of ankle and toe joint above their stance heights), and the **lift**:
  median over the swings of the highest such point in each swing.
* **torso pitch** (rad, forward lean positive): mean over the clip of the
  trunk's tilt in the heading's sagittal plane. Robot: the torso body's
  z axis, relative to its direction at the nominal pose; human: the line from
  the hip midpoint to the base of the neck (the head joint without a neck
  keypoint).
* **knee flexion** (rad, per leg with a two-bone knee target in robot.toml):
  minimum, maximum and range. Robot: the knee body's hinge angle (0 = straight
  leg, the convention of the shipped models); human: the angle between thigh
  and shin.

Goals (docs/quality.md): clearance within 20 % of the human's, torso pitch
within 2 degrees, knee range within 10 degrees as far as the joint limits allow.
The figures are reported, not checked: a style is what the data is for, and a
robot's limits decide how much of it is reachable.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from motionkit import rotations as R
from motionkit.clip import RobotClip
from motionkit.errors import MotionkitError
from motionkit.robot import RobotSpec

SIDES = ("left", "right")


@dataclass
class SourceStyle:
    """The source motion's style quantities at the clip's rate (T frames)."""

    contact: np.ndarray  # (T, 2) bool, the human's foot contacts
    sole_height: np.ndarray  # (T, 2) m, scaled lowest point of each foot above the floor
    trunk_pitch: np.ndarray  # (T,) rad, forward lean of the hip-midpoint -> neck line
    knee_flexion: np.ndarray  # (T, 2) rad, angle between thigh and shin


def source_path(recorded: str) -> Path:
    """The clip's recorded BVH path: as written, else relative to the project root."""
    from motionkit.paths import PROJECT_ROOT

    p = Path(recorded)
    if not p.is_file() and not p.is_absolute() and (PROJECT_ROOT / p).is_file():
        return PROJECT_ROOT / p
    return p


def _fit(x: np.ndarray, T: int) -> np.ndarray:
    """Trim or edge-pad ``x`` along axis 0 to T frames (resampling can differ by a frame)."""
    if len(x) >= T:
        return x[:T]
    pad = np.repeat(x[-1:], T - len(x), axis=0) if len(x) else np.zeros((T,) + x.shape[1:], dtype=x.dtype)
    return np.concatenate([x, pad])


def load_source(clip: RobotClip) -> SourceStyle | None:
    """The clip's source motion (its recorded ``source_path``, skeleton and frame range), or None
    when the clip records no source or the file is not there."""
    from motionkit.retarget.post import resample_linear
    from motionkit.retarget.targets import prepare_human
    from motionkit.skeleton import extract_keypoints, load_motion, recorded_map

    if not clip.source_path:
        return None
    path = source_path(clip.source_path)
    if not path.is_file():
        return None
    motion, skel = load_motion(path, recorded_map(clip.skeleton))
    frames = list(getattr(clip, "source_frames", []) or [])
    if len(frames) == 2:
        motion = motion.slice(int(frames[0]), int(frames[1]))
    h = prepare_human(extract_keypoints(motion, skel))
    s = float(clip.solver_settings.get("scale", 1.0))
    T = clip.num_frames
    P = h.points
    yaw = np.unwrap(R.yaw_of_matrix(h.frames["pelvis"]))
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
    trunk = P["neck" if "neck" in P else "head"] - 0.5 * (P["left_hip"] + P["right_hip"])
    pitch = np.arctan2(np.sum(trunk[:, :2] * fwd, axis=-1), trunk[:, 2])
    knee = np.stack([_angle(P[f"{side}_knee"] - P[f"{side}_hip"], P[f"{side}_ankle"] - P[f"{side}_knee"])
                     for side in SIDES], axis=-1)
    res = lambda x: _fit(resample_linear(x, h.fps, clip.fps), T)  # noqa: E731
    return SourceStyle(
        contact=res(h.contact.astype(float)) > 0.5,
        sole_height=res(h.sole[:, :, 2] * s),
        trunk_pitch=res(pitch),
        knee_flexion=res(knee),
    )


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T,) angle between the vectors a and b (T, 3)."""
    c = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)).clip(1e-12)
    return np.arccos(np.clip(c, -1.0, 1.0))


def _swing_stats(height: np.ndarray, swing: np.ndarray) -> tuple[float | None, float | None]:
    """(median height over swing frames, median over swings of each swing's peak height)."""
    from motionkit.quality.gait import runs

    if not swing.any():
        return None, None
    peaks = [float(height[a:b].max()) for a, b in runs(swing)]
    return float(np.median(height[swing])), float(np.median(peaks))


def robot_torso_pitch(clip: RobotClip, spec: RobotSpec) -> np.ndarray:
    """(T,) forward lean (rad) of the robot's torso body, relative to its nominal orientation,
    in the sagittal plane of the root's heading."""
    m = spec.ik_model
    d = mujoco.MjData(m)
    b = m.body(spec.torso_body).id
    d.qpos[:] = spec.nominal_qpos(m)
    mujoco.mj_kinematics(m, d)
    up0 = d.xmat[b].reshape(3, 3).T @ np.array([0.0, 0.0, 1.0])  # world up in the torso frame, nominal
    T = clip.num_frames
    up = np.empty((T, 3))
    for t in range(T):
        d.qpos[:] = clip.qpos[t]
        mujoco.mj_kinematics(m, d)
        up[t] = d.xmat[b].reshape(3, 3) @ up0
    yaw = R.yaw_of_quat(np.asarray(clip.root_quat))
    return np.arctan2(up[:, 0] * np.cos(yaw) + up[:, 1] * np.sin(yaw), up[:, 2])


def robot_knee_flexion(clip: RobotClip, spec: RobotSpec) -> dict[str, np.ndarray]:
    """side -> (T,) hinge angle of the knee body of the leg's two-bone knee target (0 = straight)."""
    return {side: q for side, (q, _) in _robot_knees(clip, spec).items()}


def _robot_knees(clip: RobotClip, spec: RobotSpec) -> dict[str, tuple[np.ndarray, tuple[float, float]]]:
    """side -> ((T,) |hinge angle|, the flexion the hinge's limits allow as (min, max))."""
    if spec.ik is None:
        return {}
    m = spec.ik_model
    out = {}
    for t in spec.ik.targets:
        if t.limb is None or t.keypoint not in ("left_knee", "right_knee"):
            continue
        b = m.body(t.body).id
        joints = [j for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])
                  if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        if not joints or m.joint(joints[0]).name not in clip.joint_names:
            continue
        j = joints[0]
        lo, hi = (float(x) for x in m.jnt_range[j]) if m.jnt_limited[j] else (-np.pi, np.pi)
        if hi < -lo:  # the knee bends towards negative angles: flexion = -q
            lo, hi = -hi, -lo
        allowed = (max(lo, 0.0), hi)
        out[t.keypoint.split("_")[0]] = (np.abs(clip.joint_pos[:, clip.joint_names.index(m.joint(j).name)]), allowed)
    return out


def style_figures(clip: RobotClip, spec: RobotSpec, source: SourceStyle | None,
                  sole_z: np.ndarray | None = None) -> dict[str, Any]:
    """The style figures of ``clip`` against its ``source`` (see the module doc); an empty dict
    without a source. ``sole_z`` (T, 2): the robot's lowest sole points (default clip.foot_height)."""
    if source is None or clip.num_frames < 2:
        return {}
    sole = np.asarray(clip.foot_height if sole_z is None else sole_z, dtype=float)
    out: dict[str, Any] = {"swing_clearance": {}, "swing_lift": {}}
    for i, side in enumerate(SIDES):
        swing = ~source.contact[:, i]
        rc, rl = _swing_stats(sole[:, i], swing)
        hc, hl = _swing_stats(source.sole_height[:, i], swing)
        out["swing_clearance"][side] = {"robot": rc, "human": hc}
        out["swing_lift"][side] = {"robot": rl, "human": hl}
    rp = robot_torso_pitch(clip, spec)
    out["torso_pitch"] = {"robot": float(rp.mean()), "human": float(source.trunk_pitch.mean())}
    knees = _robot_knees(clip, spec)
    out["knee_flexion"] = {}
    for i, side in enumerate(SIDES):
        if side not in knees:
            continue
        (r, (lo, hi)), h = knees[side], source.knee_flexion[:, i]
        hc = np.clip(h, lo, hi)  # the human's flexion as far as the robot's knee limits allow
        out["knee_flexion"][side] = {
            "robot": {"min": float(r.min()), "max": float(r.max()), "range": float(np.ptp(r))},
            "human": {"min": float(h.min()), "max": float(h.max()), "range": float(np.ptp(h))},
            "human_in_limits": {"min": float(hc.min()), "max": float(hc.max()), "range": float(np.ptp(hc)),
                                "limits": [lo, hi]},
        }
    return out


def style_summary(style: dict[str, Any]) -> dict[str, float | None]:
    """Headline numbers of :func:`style_figures`: clearance and lift ratios robot / human (mean of
    the feet), torso pitch difference robot - human (rad), knee range difference robot - human
    (rad, mean of the legs; the human's range clipped to the robot knee's limits). None where a figure is missing."""
    if not style:
        return {"clearance_ratio": None, "lift_ratio": None, "torso_pitch_diff": None, "knee_range_diff": None}

    def ratio(key: str) -> float | None:
        vals = [v["robot"] / v["human"] for v in style[key].values()
                if v["robot"] is not None and v["human"] is not None and v["human"] > 1e-6]
        return float(np.mean(vals)) if vals else None

    # against the human's range clipped to the knee's limits ("as far as the robot's limits allow");
    # reports written before that key existed compare with the unclipped range
    knees = [v["robot"]["range"] - v.get("human_in_limits", v["human"])["range"]
             for v in style.get("knee_flexion", {}).values()]
    tp = style["torso_pitch"]
    return {"clearance_ratio": ratio("swing_clearance"), "lift_ratio": ratio("swing_lift"),
            "torso_pitch_diff": tp["robot"] - tp["human"],
            "knee_range_diff": float(np.mean(knees)) if knees else None}


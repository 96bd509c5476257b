"""Post-processing of solved trajectories: resampling, ground contact, velocities, and the per-frame
kinematic measures (sole heights and points, equality residual) that the pipeline and the quality checks
share (here, not in the pipeline, so that motionkit.quality does not import the pipeline).

Everything here is vectorised over frames except the MuJoCo calls, which run
one C call a frame.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from motionkit import rotations as R

if TYPE_CHECKING:
    from motionkit.robot import RobotSpec


def sole_heights(spec: RobotSpec, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """(2,) lowest sole point of each foot (left, right) for the kinematics in ``data``."""
    out = np.empty(2)
    for i, side in enumerate(("left", "right")):
        f = spec.feet[side]
        b = model.body(f.body).id
        out[i] = (data.xpos[b, 2] + f.points @ data.xmat[b].reshape(3, 3)[2]).min()
    return out


def sole_points(spec: RobotSpec, model: mujoco.MjModel, data: mujoco.MjData) -> list[np.ndarray]:
    """Each foot's (left, right) sole points ``(P, 3)`` in the world for the kinematics in ``data``."""
    out = []
    for side in ("left", "right"):
        f = spec.feet[side]
        b = model.body(f.body).id
        out.append(data.xpos[b] + f.points @ data.xmat[b].reshape(3, 3).T)
    return out


def equality_residual(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Largest absolute equality-constraint residual (0 for models without equalities)."""
    if model.neq == 0:
        return 0.0
    mujoco.mj_fwdPosition(model, data)
    eq = data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    return float(np.abs(data.efc_pos[: data.nefc][eq]).max()) if eq.any() else 0.0



def num_resampled(T: int, fps_in: float, fps_out: float) -> int:
    """Output frame count covering the same duration: frames at k / fps_out <= (T-1) / fps_in."""
    if T <= 1:
        return T
    return int(np.floor((T - 1) / fps_in * fps_out + 1e-9)) + 1


def _sample_points(T: int, fps_in: float, fps_out: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = num_resampled(T, fps_in, fps_out)
    t = np.arange(n) / fps_out * fps_in  # fractional source index
    i0 = np.clip(np.floor(t).astype(int), 0, max(T - 2, 0))
    i1 = np.minimum(i0 + 1, T - 1)
    w = np.clip(t - i0, 0.0, 1.0)
    return i0, i1, w


def resample_linear(x: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """Linear resampling along axis 0."""
    x = np.asarray(x, dtype=float)
    if abs(fps_in - fps_out) < 1e-9 or len(x) <= 1:
        return x.copy()
    i0, i1, w = _sample_points(len(x), fps_in, fps_out)
    w = w.reshape((-1,) + (1,) * (x.ndim - 1))
    return (1 - w) * x[i0] + w * x[i1]


def resample_quat(q: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """Slerp resampling of a (T, ..., 4) wxyz quaternion trajectory along axis 0."""
    q = np.asarray(q, dtype=float)
    if abs(fps_in - fps_out) < 1e-9 or len(q) <= 1:
        return q.copy()
    i0, i1, w = _sample_points(len(q), fps_in, fps_out)
    w = w.reshape((-1,) + (1,) * (q.ndim - 2))
    return R.slerp(q[i0], q[i1], w)


def qvel_from_qpos(model: mujoco.MjModel, qpos: np.ndarray, fps: float) -> np.ndarray:
    """MuJoCo velocities by central differences on the configuration manifold
    (one-sided at the ends)."""
    T = qpos.shape[0]
    qvel = np.zeros((T, model.nv))
    if T < 2:
        return qvel
    dt = 1.0 / fps
    for t in range(T):
        a, b = max(t - 1, 0), min(t + 1, T - 1)
        mujoco.mj_differentiatePos(model, qvel[t], (b - a) * dt, qpos[a], qpos[b])
    return qvel


def ground_offsets(foot_z: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """Vertical root offsets (T,) that put the lowest contact foot on the floor.

    ``foot_z`` (T, 2) is each foot's lowest sole point, ``contact`` (T, 2) the
    contact flags. In contact frames the lowest contact foot is moved to z = 0;
    between contacts the offset is interpolated; finally no foot may end below
    the floor.
    """
    T = foot_z.shape[0]
    big = np.where(contact, foot_z, np.inf).min(axis=1)
    have = np.isfinite(big)
    off = np.zeros(T)
    if have.any():
        idx = np.flatnonzero(have)
        off = np.interp(np.arange(T), idx, -big[idx])
    lowest = foot_z.min(axis=1)
    return np.maximum(off, -lowest)


def heading_frame(root_quat: np.ndarray) -> np.ndarray:
    """(T, 3, 3) yaw-only rotation of the root (the robot-local 'heading' frame)."""
    return R.axis_rotation("Z", R.yaw_of_quat(root_quat))


def to_local(points: np.ndarray, root_pos: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """World points (T, K, 3) or vectors into the heading frame at the root."""
    rel = points - root_pos[:, None, :]
    return np.einsum("tji,tkj->tki", heading, rel)


def vec_to_local(v: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """World vectors (T, 3) into the heading frame."""
    return np.einsum("tji,tj->ti", heading, v)



def floor_point_speed(points: np.ndarray, fps: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal speed of the sole points of one foot that are on the floor, per interval t -> t + 1.

    ``points`` ``(T, P, 3)``: the foot's sole points (robot.toml ``[feet] points``) in the world at
    each frame; ``height``: the contact height (m, robot.toml ``[gait] contact_height``). A point is
    on the floor within ``height`` of z = 0. Over an interval, the floor points are those on the floor
    at both ends; when there is none although the foot has a point on the floor at both ends (the
    contact passed from one edge of the sole to another within the interval), the point that stays
    lowest over the interval (smallest max(z[t], z[t + 1])) stands in. The speed is
    ``|xy[t + 1] - xy[t]| * fps`` of the mean of those points: a foot rolling over its heel or toe
    edge reads ~0 (that edge does not move), a foot sliding flat reads its sliding speed.

    Returns ``(speed, on_floor)``, both ``(T - 1,)``: speed in m/s (0 where not on the floor) and
    whether the foot has a sole point on the floor at both ends of the interval.
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 3 or p.shape[-1] != 3:
        raise ValueError(f"points must be (T, P, 3), got shape {p.shape}")
    T = p.shape[0]
    if T < 2:
        return np.zeros(0), np.zeros(0, dtype=bool)
    low = p[..., 2] <= height  # (T, P)
    a, b = p[:-1], p[1:]
    on_floor = low[:-1].any(axis=1) & low[1:].any(axis=1)
    both = low[:-1] & low[1:]  # (T-1, P)
    lowest = np.argmin(np.maximum(a[..., 2], b[..., 2]), axis=1)
    none = ~both.any(axis=1)
    both[none, lowest[none]] = True
    w = both.astype(float)
    w /= w.sum(axis=1, keepdims=True)
    step = np.einsum("tp,tpk->tk", w, b[..., :2] - a[..., :2])
    speed = np.linalg.norm(step, axis=-1) * fps
    return np.where(on_floor, speed, 0.0), on_floor


def physical_contact(points, fps: float, height: float, max_speed: float, human: np.ndarray) -> np.ndarray:
    """Robot foot-contact labels ``(T, 2)`` from the feet's own motion (pipeline.finish_clip).

    ``points``: left and right foot's sole points in the world, each ``(T, P, 3)``; ``height``: the contact height
    (robot.toml ``[gait] contact_height``); ``max_speed``: the skating threshold (quality.toml
    ``[skating] max_p95``); ``human`` ``(T, 2)``: the human's contact labels.

    A foot is in contact at frame t when its lowest sole point is within ``height`` of the floor and
    its floor points (:func:`floor_point_speed`) move slower than ``max_speed`` over each interval
    next to t (t - 1 -> t, t -> t + 1) that has the foot on the floor at both ends: planted, or
    rolling over its heel or toe. A foot on the floor whose floor points slide faster over either
    interval (a slip, or a swing brushing the floor before a touchdown) is not, so two consecutive
    contact frames never enclose a slide. The human label decides only where the speed is not
    defined: a frame on the floor whose neighbours are both off it (or a one-frame clip).
    """
    feet = [np.asarray(f, dtype=float) for f in points]
    human = np.asarray(human, dtype=bool)
    T = feet[0].shape[0]
    out = np.zeros((T, 2), dtype=bool)
    for i, p in enumerate(feet):
        low = p[..., 2].min(axis=-1) <= height
        speed, on = floor_point_speed(p, fps, height)
        sliding = on & (speed >= max_speed)  # (T - 1,)
        measured = np.zeros(T, dtype=bool)
        slides = np.zeros(T, dtype=bool)
        measured[:-1] |= on
        measured[1:] |= on
        slides[:-1] |= sliding
        slides[1:] |= sliding
        out[:, i] = low & np.where(measured, ~slides, human[:, i])
    return out

"""Post-processing of solved trajectories: resampling, ground contact, velocities.

Everything here is vectorised over frames except the MuJoCo calls, which run
one C call a frame.
"""

from __future__ import annotations

import mujoco
import numpy as np

from motionkit import rotations as R

# Robot-side contact labels (pipeline.finish_clip): a foot the human has in the air counts as in
# contact below CONTACT_TOUCH_HEIGHT (and slow); a foot the human has down stops counting above
# CONTACT_LIFT_HEIGHT (m, lowest sole point above the floor).
CONTACT_TOUCH_HEIGHT = 0.002
CONTACT_LIFT_HEIGHT = 0.005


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


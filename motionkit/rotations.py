"""Vectorised rotation helpers. Quaternions are ``wxyz`` (scalar first), as in MuJoCo.

All functions accept arrays with arbitrary leading dimensions: quaternions
``(..., 4)``, rotation matrices ``(..., 3, 3)``, vectors ``(..., 3)``.
scipy's Rotation uses ``xyzw``; convert with :func:`wxyz_to_xyzw` /
:func:`xyzw_to_wxyz` at that boundary only.

The quaternion products, normalisation and heading (yaw) functions are those of
:mod:`motionkit.array_ops` (numpy arrays and torch tensors alike); this module adds the
numpy-only conversions (Euler angles, matrices, slerp) and accepts lists.
"""

from __future__ import annotations

import numpy as np

from motionkit import array_ops as _X

_AXES = {"X": 0, "Y": 1, "Z": 2}


def normalize(q: np.ndarray) -> np.ndarray:
    return _X.normalize(q if isinstance(q, np.ndarray) else np.asarray(q, dtype=float))


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def axis_rotation(axis: str, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about a principal axis ``'X'|'Y'|'Z'`` by ``angle`` (rad)."""
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    i = _AXES[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_to_matrix(angles: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles (rad), ``angles[..., i]`` about axis ``order[i]``.

    This is the BVH convention: R = R_order[0] @ R_order[1] @ R_order[2].
    """
    out = axis_rotation(order[0], angles[..., 0])
    for i in range(1, len(order)):
        out = out @ axis_rotation(order[i], angles[..., i])
    return out


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrices -> unit quaternions wxyz with w >= 0 (numerically robust)."""
    m = np.asarray(m, dtype=float)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # Candidate 4*component^2 for w, x, y, z; pick the largest for stability.
    cand = np.stack(
        [1 + tr, 1 + 2 * m[:, 0, 0] - tr, 1 + 2 * m[:, 1, 1] - tr, 1 + 2 * m[:, 2, 2] - tr], axis=-1
    )
    idx = np.argmax(cand, axis=-1)
    q = np.empty((m.shape[0], 4))
    r = np.sqrt(np.maximum(cand[np.arange(len(idx)), idx], 1e-300))
    # For each case, the other components from off-diagonal sums/differences.
    w = np.stack([r, (m[:, 2, 1] - m[:, 1, 2]) / r, (m[:, 0, 2] - m[:, 2, 0]) / r, (m[:, 1, 0] - m[:, 0, 1]) / r], -1)
    x = np.stack([(m[:, 2, 1] - m[:, 1, 2]) / r, r, (m[:, 0, 1] + m[:, 1, 0]) / r, (m[:, 0, 2] + m[:, 2, 0]) / r], -1)
    y = np.stack([(m[:, 0, 2] - m[:, 2, 0]) / r, (m[:, 0, 1] + m[:, 1, 0]) / r, r, (m[:, 1, 2] + m[:, 2, 1]) / r], -1)
    z = np.stack([(m[:, 1, 0] - m[:, 0, 1]) / r, (m[:, 0, 2] + m[:, 2, 0]) / r, (m[:, 1, 2] + m[:, 2, 1]) / r, r], -1)
    table = np.stack([w, x, y, z], axis=1)  # (N, case, 4)
    q = 0.5 * table[np.arange(len(idx)), idx]
    q = np.where(q[:, :1] < 0, -q, q)
    return normalize(q).reshape(shape + (4,))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    q = normalize(np.asarray(q, dtype=float))
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = np.asarray(a), np.asarray(b)
    return _X.quat_mul(*np.broadcast_arrays(a, b))


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` by quaternions ``q`` (broadcasting)."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q), v)


def quat_continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs along axis 0 so consecutive quaternions are in the same hemisphere."""
    q = np.array(q, dtype=float, copy=True)
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0))
    q[1:] *= flips[:, None]
    return q


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation between matching quaternions, ``t`` in [0, 1] (broadcast)."""
    t = np.asarray(t, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-8
    w0 = np.where(small, 1 - t, np.sin((1 - t) * theta) / np.where(small, 1, sin))
    w1 = np.where(small, t, np.sin(t * theta) / np.where(small, 1, sin))
    return normalize(w0 * q0 + w1 * q1)


def yaw_of_matrix(m: np.ndarray) -> np.ndarray:
    """Heading angle (rad) of the x axis of rotation matrices, projected on the ground."""
    return np.arctan2(m[..., 1, 0], m[..., 0, 0])


def yaw_of_quat(q: np.ndarray) -> np.ndarray:
    return _X.yaw_of_quat(np.asarray(q, dtype=float))


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    return _X.yaw_quat(np.asarray(yaw, dtype=float))


def frame_from_yz(y: np.ndarray, z_hint: np.ndarray) -> np.ndarray:
    """Right-handed rotation matrix with y along ``y`` and z as close as possible to ``z_hint``."""
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    x = np.cross(y, z_hint)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)

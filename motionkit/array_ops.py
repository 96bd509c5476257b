"""Array-namespace-generic helpers: the same code runs on numpy arrays and on torch tensors (any device).

The discriminator features (:mod:`motionkit.features`) and the trainer's
environment logic (:mod:`trainer.env`) are written once against the Python
array API, so that the MuJoCo-C backend computes them on numpy arrays on the
host and the MuJoCo Warp backend on torch tensors on the device (no copies
to the host). :func:`namespace` picks the namespace of an array: numpy
itself (numpy 2 implements the array API, and calling it directly costs
nothing extra) or ``array_api_compat.torch``.

Quaternions are wxyz, as in MuJoCo and :mod:`motionkit.rotations` (whose
numpy-only versions these match to rounding).
"""

from __future__ import annotations

from typing import Any

import numpy as np

Array = Any  # a numpy array or a torch tensor


def namespace(x: Array) -> Any:
    """The array-API namespace of ``x``: ``numpy`` for numpy arrays, ``array_api_compat.torch`` for tensors."""
    if isinstance(x, np.ndarray):
        return np
    import array_api_compat

    return array_api_compat.array_namespace(x)


def normalize(q: Array) -> Array:
    """``q / ||q||`` over the last axis."""
    xp = namespace(q)
    return q / xp.linalg.vector_norm(q, axis=-1, keepdims=True)


def quat_mul(a: Array, b: Array) -> Array:
    """Hamilton products of wxyz quaternions ``(..., 4)``."""
    xp = namespace(a)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return xp.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_rotate(q: Array, v: Array) -> Array:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)`` (body -> world)."""
    return _rotate(q[..., :1], q[..., 1:], v)


def quat_rotate_inv(q: Array, v: Array) -> Array:
    """Rotate vectors ``v (..., 3)`` by the inverse of unit quaternions ``q (..., 4)`` (world -> body)."""
    return _rotate(q[..., :1], -q[..., 1:], v)


def _rotate(w: Array, u: Array, v: Array) -> Array:
    xp = namespace(v)
    t = 2.0 * xp.linalg.cross(u, v)
    return v + w * t + xp.linalg.cross(u, t)


def yaw_of_quat(q: Array) -> Array:
    """Heading angle (rad) of the x axis of wxyz quaternions, projected on the ground."""
    xp = namespace(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return xp.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def yaw_quat(yaw: Array) -> Array:
    """wxyz quaternions of rotations by ``yaw`` about world z."""
    xp = namespace(yaw)
    zero = xp.zeros_like(yaw)
    return xp.stack([xp.cos(yaw / 2), zero, zero, xp.sin(yaw / 2)], axis=-1)


def rotate_z(v: Array, c: Array, s: Array) -> Array:
    """Rotate vectors ``v (N, ..., 2|3)`` about z by the angle with cosine ``c`` and sine ``s`` ``(N,)``.

    World -> heading frame: pass ``-s``. Components past the second are kept.
    """
    xp = namespace(v)
    shape = (c.shape[0],) + (1,) * (v.ndim - 2)
    c, s = xp.reshape(c, shape), xp.reshape(s, shape)
    x, y = v[..., 0], v[..., 1]
    parts = [c * x - s * y, s * x + c * y]
    if v.shape[-1] > 2:
        return xp.concat([xp.stack(parts, axis=-1), v[..., 2:]], axis=-1)
    return xp.stack(parts, axis=-1)

"""The heading frame (world yaw removed), for numpy arrays and torch tensors alike (:mod:`motionkit.array_ops`):
the one place the environment, its observations and motion tracking rotate into it."""

from __future__ import annotations

from typing import Any

from motionkit import array_ops as X


def heading_quat(quat: Any, yaw: Any = None) -> Any:
    """wxyz quaternions ``(N, 4)`` with their heading (yaw) removed, sign chosen so that w >= 0 (``yaw``: the
    heading of ``quat`` if already known)."""
    xp = X.namespace(quat)
    yaw = X.yaw_of_quat(quat) if yaw is None else yaw
    q = X.quat_mul(X.yaw_quat(-yaw), quat)
    return xp.where(q[:, :1] < 0, -q, q)


def heading_cos_sin(quat: Any) -> tuple[Any, Any, Any]:
    """(yaw, cos yaw, sin yaw) of wxyz quaternions ``(N, 4)``."""
    xp = X.namespace(quat)
    yaw = X.yaw_of_quat(quat)
    return yaw, xp.cos(yaw), xp.sin(yaw)


def to_heading(v: Any, c: Any, s: Any) -> Any:
    """World vectors ``(N, 2|3)`` in the heading frame of yaw cosine ``c``, sine ``s``."""
    return X.rotate_z(v, c, -s)


def from_heading(v: Any, c: Any, s: Any) -> Any:
    """Heading-frame (or yaw-rotated) vectors ``(N, 2|3)`` rotated by the yaw of cosine ``c``, sine ``s``."""
    return X.rotate_z(v, c, s)

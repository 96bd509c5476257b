"""motionkit: human motion capture to humanoid-robot training data.

Pipeline (one module a stage)::

    bvh.read -> skeleton.keypoints -> retarget (targets, solver, post) -> clip.write
    clip -> quality / viz ;  clips -> pack -> AMP dataset

Conventions: SI units, world Z up, X forward at the clip's first heading,
quaternions ``wxyz`` everywhere, arrays time-first ``(T, ...)``.
"""

import os as _os
import sys as _sys

__version__ = "0.1.0"

# MuJoCo picks its OpenGL backend when it is first imported. Without a display
# (servers, CI) GLFW cannot open a context, EGL renders offscreen: default to it
# unless the user chose a backend. Only rendering (PNG frames) depends on it.
if _sys.platform.startswith("linux") and "MUJOCO_GL" not in _os.environ and not (
        _os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY")):
    _os.environ["MUJOCO_GL"] = "egl"

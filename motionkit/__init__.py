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


def import_mujoco_headless() -> None:
    """Import MuJoCo without an OpenGL backend, for a process that renders nothing (``motionkit retarget``
    and its worker processes).

    MuJoCo imports its backend (PyOpenGL with EGL, or GLFW) when it is first imported: about 0.05 s of CPU
    time of a retarget process's start. A no-op when MuJoCo is imported already. The environment is left as it was,
    so child processes choose their backend as before; in this process, rendering afterwards fails
    (``mujoco.GLContext`` is missing; trainer.evaluation.render says so).
    """
    if "mujoco" in _sys.modules:
        return
    before = _os.environ.get("MUJOCO_GL")
    _os.environ["MUJOCO_GL"] = "disable"
    try:
        import mujoco  # noqa: F401
    finally:
        if before is None:
            del _os.environ["MUJOCO_GL"]
        else:
            _os.environ["MUJOCO_GL"] = before

"""Test-session set-up: import motionkit before any test module imports mujoco.

motionkit picks MuJoCo's offscreen OpenGL backend (EGL) on a machine without a
display; MuJoCo reads that choice once, when it is first imported.
"""

import motionkit  # noqa: F401

import logging  # noqa: E402

import mujoco  # noqa: E402


def _mujoco_warning(msg: str) -> None:
    """MuJoCo's default warning handler appends to MUJOCO_LOG.TXT in the working directory (the
    checkout when pytest runs there); send warnings to the log pytest captures instead. The
    per-model warning counters (``MjData.warning``) that trainer.physics checks are unaffected."""
    logging.getLogger("mujoco").warning(msg)


mujoco.set_mju_user_warning(_mujoco_warning)

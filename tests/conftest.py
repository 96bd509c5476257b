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
    per-model warning counters (``MjData.warning``) that trainer.backends check are unaffected."""
    logging.getLogger("mujoco").warning(msg)


mujoco.set_mju_user_warning(_mujoco_warning)


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def sfu_short_clips():
    """{robot: (RobotSpec, clip)}: the first second of the SFU walk (120 BVH frames -> 30 at 30 Hz) retargeted
    by the real pipeline to every robot; shared by the test modules that need real reference states."""
    from motionkit.paths import raw_mocap_dir
    from motionkit.retarget.pipeline import retarget_clip
    from motionkit.robot import RobotSpec

    sfu = raw_mocap_dir() / "sfu" / "0005_Walking001.bvh"
    out = {}
    for r in ("g1", "bhl", "cassie", "digit"):
        spec = RobotSpec.load(r)
        clip, _ = retarget_clip(sfu, spec, frames=(0, 120), clip_name="sfu_short", skill="walk")
        out[r] = (spec, clip)
    return out

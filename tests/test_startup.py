"""What a `motionkit retarget` process loads before it solves (issue 13 item 5, end-to-end speed): only the
backend asked for, no OpenGL backend, no progress bar off a terminal, one compiled robot model (the IK
model), the quality check's model from the model cache, each robot's spec once."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from motionkit.errors import MotionkitError
from motionkit.paths import PROJECT_ROOT, raw_mocap_dir

# Runs `motionkit retarget` in a fresh interpreter, then reports which of these modules it imported.
_PROBE = """
import json, os, sys
from motionkit import cli
gl = os.environ.get("MUJOCO_GL")
rc = cli.main(sys.argv[1:])
names = ("OpenGL", "glfw", "mink", "placo", "motionkit.retarget.placo_solver", "motionkit.retarget.pybullet_solver",
         "motionkit.retarget.mink_solver", "rich.progress")
from motionkit.retarget import batch
models = sorted(k for spec in batch._SPECS.values() for k in ("model", "ik_model") if k in spec.__dict__)
print(json.dumps({"rc": rc, "gl_kept": os.environ.get("MUJOCO_GL") == gl,
                  "loaded": [n for n in names if n in sys.modules], "models": models}))
"""


def _probe(*args: str, tmp_path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = os.pathsep.join([str(PROJECT_ROOT), env.get("PYTHONPATH", "")])
    p = subprocess.run([sys.executable, "-c", _PROBE, "retarget", *args, "--out", str(tmp_path / "out"), "--force"],
                       capture_output=True, text=True, env=env, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_mink_retarget_loads_no_gl_no_placo_no_progress_bar(tmp_path):
    clip = str(raw_mocap_dir() / "sfu" / "0005_Walking001.bvh")
    # the first process may compile (a cold model cache, as on a fresh clone: the IK model is built from the
    # robot model); a second one reads the cache
    cold = _probe(clip, "--robot", "bhl", tmp_path=tmp_path)
    assert cold["rc"] == 0 and set(cold["models"]) <= {"ik_model", "model"}
    out = _probe(clip, "--robot", "bhl", tmp_path=tmp_path)
    assert out["rc"] == 0 and out["gl_kept"]  # the environment is left as it was (child processes)
    assert out["loaded"] == ["mink", "motionkit.retarget.mink_solver"]
    assert out["models"] == ["ik_model"]  # the robot model alone is not loaded once the cache is warm


def test_unknown_solver_still_names_every_backend():
    from motionkit.retarget.solver import make_solver
    from motionkit.robot import RobotSpec

    with pytest.raises(MotionkitError, match="unknown solver 'nope' .known: mink, placo, pybullet"):
        make_solver("nope", RobotSpec.load("bhl"))


def test_headless_import_is_a_no_op_once_mujoco_is_imported(monkeypatch):
    from motionkit import import_mujoco_headless

    monkeypatch.setenv("MUJOCO_GL", "egl")
    import_mujoco_headless()
    assert os.environ["MUJOCO_GL"] == "egl" and sys.modules["mujoco"] is mujoco


def test_quality_floor_model_comes_from_the_cache(tmp_path, monkeypatch):
    from motionkit.quality import context
    from motionkit.robot import RobotSpec

    monkeypatch.setenv("MOTIONKIT_CACHE", str(tmp_path))
    spec = RobotSpec.load("bhl")
    first = context._floor_model(spec)  # compiled, then saved
    assert len(list((tmp_path / "models").glob("bhl-quality-floor-*.mjb"))) == 1
    again = context._floor_model(spec)  # read back
    assert again.ngeom == first.ngeom and again.geom(context.FLOOR_GEOM).id == first.geom(context.FLOOR_GEOM).id
    for attr in ("geom_size", "geom_pos", "geom_contype", "geom_conaffinity", "body_pos", "site_pos"):
        np.testing.assert_array_equal(getattr(first, attr), getattr(again, attr))


def test_one_spec_per_robot_and_process():
    from motionkit.retarget import batch

    assert batch.robot_spec("bhl") is batch.robot_spec("bhl")


@pytest.mark.parametrize("robot", ["g1", "bhl", "cassie", "digit"])
def test_lookups_read_the_ik_model_and_agree_with_the_robot_model(robot):
    """RobotSpec's joint lookups read the IK model (a retarget process loads no second model); the robot
    model gives the same answers."""
    from motionkit.robot import RobotSpec

    RobotSpec.load(robot).ik_model  # a cold model cache (a fresh clone) builds the IK model from the robot model
    spec = RobotSpec.load(robot)
    assert "model" not in spec.__dict__  # loading checks names on the parsed MJCF, compiles nothing
    looked_up = (spec.joint_names, spec.actuated_joints, spec.hinge_joints, spec.joint_limits(),
                 spec.nominal_qpos(), spec.qpos_indices(spec.hinge_joints), spec.dof_indices(spec.hinge_joints))
    assert "model" not in spec.__dict__ and "ik_model" in spec.__dict__
    m = spec.model
    kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    hinge = tuple(m.joint(i).name for i in range(m.njnt) if int(m.jnt_type[i]) in kinds)
    assert spec.hinge_joints == hinge
    free = int(mujoco.mjtJoint.mjJNT_FREE)
    assert spec.joint_names == tuple(m.joint(i).name for i in range(m.njnt) if int(m.jnt_type[i]) != free)
    assert spec.actuated_joints == tuple(m.joint(m.actuator_trnid[a, 0]).name for a in range(m.nu))
    np.testing.assert_array_equal(looked_up[3], [m.jnt_range[m.joint(j).id] if m.jnt_limited[m.joint(j).id]
                                                 else (-np.inf, np.inf) for j in hinge])
    np.testing.assert_array_equal(looked_up[4], spec.nominal_qpos(m))
    np.testing.assert_array_equal(looked_up[5], spec.qpos_indices(hinge, m))
    np.testing.assert_array_equal(looked_up[6], spec.dof_indices(hinge, m))

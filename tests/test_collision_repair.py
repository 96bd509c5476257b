"""Self-collision avoidance of the mink backend and the pipeline's collision repair.

mink's CollisionAvoidanceLimit (1.3) bounds a pair's approach in one QP step by gain * (d - margin) / dt while
the QP's variable is the step itself, so at 30 Hz a pair could close 25 times the gap it had left: on the
held-out runs the legs went 37-52 mm into each other in one step. ``StepCollisionLimit`` bounds the step.
"""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest

from motionkit.retarget.mink_solver import StepCollisionLimit

# Two balls of radius 5 cm on slide joints along x; ball b is pulled through ball a by a frame task.
_BALLS = """
<mujoco>
  <worldbody>
    <body name="a"><joint name="xa" type="slide" axis="1 0 0"/><geom name="ga" type="sphere" size="0.05"/></body>
    <body name="b"><joint name="xb" type="slide" axis="1 0 0"/><geom name="gb" type="sphere" size="0.05"/>
      <site name="sb"/></body>
  </worldbody>
</mujoco>
"""
MARGIN, GAIN, DT = 0.015, 0.85, 1.0 / 30.0


def _step(limit_cls, gap: float, target_x: float) -> float:
    """Ball b ``gap`` m from ball a, pulled to ``target_x``: the distance after one 30 Hz QP step."""
    m = mujoco.MjModel.from_xml_string(_BALLS)
    conf = mink.Configuration(m, np.array([0.0, 0.1 + gap]))
    task = mink.FrameTask("sb", "site", position_cost=1.0, orientation_cost=0.0)
    task.set_target(mink.SE3.from_translation(np.array([target_x, 0.0, 0.0])))
    hold = mink.PostureTask(m, cost=np.array([1.0, 0.0]))  # ball a stays where it is
    hold.set_target(conf.q.copy())
    limit = limit_cls(m, [(["ga"], ["gb"])], gain=GAIN, minimum_distance_from_collisions=MARGIN,
                      collision_detection_distance=0.1)
    v = mink.solve_ik(conf, [task, hold], DT, "daqp", damping=1e-6, limits=[limit])
    conf.integrate_inplace(v, DT)
    return float(conf.q[1] - conf.q[0] - 0.1)


def test_collision_limit_bounds_the_approach_of_one_step():
    """5 cm apart and pulled 20 cm through: the pair closes at most gain x (gap - margin) in the step.
    mink's own limit lets the ball through (it ends inside the other)."""
    gap = 0.05
    d = _step(StepCollisionLimit, gap, target_x=-0.05)
    assert d >= gap - GAIN * (gap - MARGIN) - 1e-6
    assert d > MARGIN
    assert _step(mink.CollisionAvoidanceLimit, gap, target_x=-0.05) < 0.0


def test_collision_limit_opens_a_pair_inside_the_margin():
    """A pair 5 mm apart (inside the 15 mm margin), its target where it is: the step opens it by
    gain x (margin - d); mink's own limit only keeps it from closing."""
    gap = 0.005
    d = _step(StepCollisionLimit, gap, target_x=0.1 + gap)
    assert d == pytest.approx(gap + GAIN * (MARGIN - gap), abs=1e-4)
    assert _step(mink.CollisionAvoidanceLimit, gap, target_x=0.1 + gap) == pytest.approx(gap, abs=1e-4)


@pytest.mark.parametrize("robot, bvh, listed", [
    ("bhl", "dataset-2_run_normal_001.bvh", True),     # hip housings 9.1 mm with mink's limit
    ("digit", "dataset-2_run_normal_002.bvh", False),  # left shin / right tarsus 13.9 mm, a pair robot.toml does not list
])
def test_collision_repair_on_held_out_runs(robot, bvh, listed):
    """The second half of two Bandai runs (held-out check ``half``): the legs crossed into each other in the
    collision repair (9.1 and 13.9 mm before); now no self-contact is deeper than the repair's 1 mm trigger and
    the clips pass. Digit's pair is not in its [ik] self_collision_pairs: the repair found it and avoided it."""
    from motionkit.paths import raw_mocap_dir
    from motionkit.quality import evaluate_clip
    from motionkit.retarget.pipeline import COLLISION_REPAIR_DEPTH, retarget_clip
    from motionkit.robot import RobotSpec
    from motionkit.skeleton import load_motion

    path = raw_mocap_dir() / "bandai" / bvh
    n = load_motion(path, "bandai")[0].num_frames
    spec = RobotSpec.load(robot)
    clip, _ = retarget_clip(path, spec, skeleton="bandai", frames=(n // 2, n), skill="run")
    rep = evaluate_clip(clip, spec)
    assert clip.solver_settings.get("collision_repair") is True
    assert rep.passed, rep.reasons
    assert rep.self_collision_max_depth <= COLLISION_REPAIR_DEPTH
    avoided = {tuple(p) for p in clip.solver_settings["self_collision_pairs"]}
    assert (("left_shin_link", "right_tarsus_link") in avoided) is not listed

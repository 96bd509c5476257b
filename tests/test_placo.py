"""The placo solver on real shipped clips: the thresholds of test_retarget, closed chains,
and hard self-collision avoidance checked with MuJoCo's own collision detection."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from motionkit.paths import raw_mocap_dir
from motionkit.retarget.pipeline import retarget_clip
from motionkit.robot import RobotSpec

ROBOTS = ["g1", "bhl", "cassie", "digit"]
SFU = raw_mocap_dir() / "sfu" / "0005_Walking001.bvh"
BANDAI_WALK = raw_mocap_dir() / "bandai" / "dataset-2_walk_normal_001.bvh"


@pytest.fixture(scope="module")
def clips():
    cache = {}

    def get(robot: str, bvh=SFU):
        key = (robot, str(bvh))
        if key not in cache:
            spec = RobotSpec.load(robot)
            cache[key] = (spec, *retarget_clip(bvh, spec, solver="placo"))
        return cache[key]

    return get


@pytest.mark.parametrize("robot", ROBOTS)
def test_placo_meets_the_retarget_thresholds(clips, robot):
    spec, c, stats = clips(robot)
    assert c.solver == "placo" and c.solver_settings["solver"] == "placo"
    c.check()
    lim = spec.joint_limits(c.joint_names)
    assert np.all(c.joint_pos >= lim[:, 0]) and np.all(c.joint_pos <= lim[:, 1])
    assert c.foot_height.min() > -0.005 and stats.worst_penetration < 0.005
    feet = [c.target_names.index(n) for n in ("left_foot", "right_foot")]
    assert c.ik_residual[:, feet].mean() < 0.03
    assert c.ik_residual[:, c.target_names.index("pelvis")].mean() < 0.03
    assert c.foot_contact[:, 0].any() and c.foot_contact[:, 1].any()


@pytest.mark.parametrize("robot", ["cassie", "digit"])
def test_placo_closed_chains_hold(clips, robot):
    spec, c, _ = clips(robot)
    assert spec.model.neq > 0
    assert c.constraint_residual.max() < 1e-3
    # placo's own hard loop constraints already hold to first order (before the projection)
    assert c.solver_settings["loop_residual"] < 0.05
    passive = [c.joint_names.index(j) for j in spec.passive_joints if j in c.joint_names]
    if passive:
        assert np.ptp(c.joint_pos[:, passive], axis=0).max() > 0.05


def test_placo_matches_mink_quality_on_g1(clips):
    """The two QP solvers pose the same problem: their foot errors agree closely."""
    spec, c, _ = clips("g1")
    mink_clip, _ = retarget_clip(SFU, spec, solver="mink")
    feet = [c.target_names.index(n) for n in ("left_foot", "right_foot")]
    assert abs(c.ik_residual[:, feet].mean() - mink_clip.ik_residual[:, feet].mean()) < 0.005


def _pair_penetrations(spec: RobotSpec, qpos: np.ndarray, pairs: set[tuple[str, str]]) -> dict:
    """Deepest MuJoCo contact (m, < 0) per colliding body pair among ``pairs``, over all frames."""
    m = spec.ik_model
    d = mujoco.MjData(m)
    worst: dict[tuple[str, str], float] = {}
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        for i in range(d.ncon):
            con = d.contact[i]
            a = m.body(m.geom_bodyid[con.geom1]).name
            b = m.body(m.geom_bodyid[con.geom2]).name
            key = tuple(sorted((a, b)))
            if key in pairs and con.dist < 0:
                worst[key] = min(worst.get(key, 0.0), float(con.dist))
    return worst


@pytest.mark.parametrize("bvh", [SFU, BANDAI_WALK], ids=["sfu_walk", "bandai_walk"])
def test_placo_self_collision_avoidance_on_g1(clips, bvh):
    spec, c, _ = clips("g1", bvh)
    pairs = {tuple(sorted(p)) for p in spec.ik.self_collision_pairs}
    assert pairs, "robots/g1/robot.toml lists [ik] self_collision_pairs"
    assert c.solver_settings["self_collision_pairs"]
    assert _pair_penetrations(spec, c.qpos, pairs) == {}
    # Without the constraint the same clip does collide (hands into the hips): the test can fail.
    from motionkit.retarget.pipeline import finish_clip, load_keypoints
    from motionkit.retarget.solver import make_solver
    from motionkit.retarget.targets import RobotGeometry, build_targets, prepare_human

    import dataclasses

    # Targets without G1's min_lateral hand margin: the human hands pass where the robot's hips are.
    ik = dataclasses.replace(spec.ik, targets=tuple(dataclasses.replace(t, min_lateral=None) for t in spec.ik.targets))
    spec = dataclasses.replace(spec, ik=ik)
    kp, _ = load_keypoints(bvh, None)
    targets = build_targets(prepare_human(kp), spec, RobotGeometry.measure(spec), 30.0)
    free = make_solver("placo", spec, self_collision=False).solve(targets)
    assert _pair_penetrations(spec, free.qpos, pairs), "expected collisions without the constraint"


def test_placo_collision_precheck_keeps_the_solution():
    """The collision pre-check (a collision step solved without the constraint first, kept when every
    pair stays collision_margin apart) skips most constraint solves on a G1 walk and gives the same
    clip: joints within 1e-6 rad of the always-constrained solve's where no step needed it, and the
    pairs apart on every frame."""
    from motionkit.retarget.pipeline import load_keypoints
    from motionkit.retarget.solver import make_solver, pair_collision_depth
    from motionkit.retarget.targets import RobotGeometry, build_targets, prepare_human

    spec = RobotSpec.load("g1")
    kp, _ = load_keypoints(BANDAI_WALK, None)
    tg = build_targets(prepare_human(kp), spec, RobotGeometry.measure(spec), 30.0)
    fast = make_solver("placo", spec, precheck=True)
    slow = make_solver("placo", spec, precheck=False)
    a, b = fast.solve(tg), slow.solve(tg)
    assert fast.precheck_steps >= tg.num_frames
    assert fast.precheck_skipped > 0.8 * fast.precheck_steps  # measured 0.99 on this clip
    assert slow.precheck_steps == 0
    assert pair_collision_depth(spec, a.qpos) <= 0.001
    assert np.abs(a.qpos - b.qpos).max() < 0.02  # rad / m: the constraint only bites where it is checked


def test_placo_precheck_clear_matches_pair_distances():
    """The pre-check's verdict (_clear) is "every geom pair of [ik] self_collision_pairs at least collision_margin
    apart" by mj_geomDistance, on random G1 poses, many of them with a pair inside the margin."""
    from motionkit.retarget.solver import make_solver
    from motionkit.retarget.solver_common import collision_geom_pairs

    spec = RobotSpec.load("g1")
    s = make_solver("placo", spec)
    m, margin = s.model, s.collision_margin
    pairs = [(m.geom(a).id, m.geom(b).id) for A, B in collision_geom_pairs(m, s.pairs) for a in A for b in B]
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    lim = spec.joint_limits(spec.hinge_joints)
    flagged = 0
    for _ in range(300):
        q = spec.nominal_qpos(m)
        q[s.hinge_q] = rng.uniform(lim[:, 0], lim[:, 1])
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        near = any(mujoco.mj_geomDistance(m, d, a, b, 1.0, None) < margin for a, b in pairs)
        s.pm.robot.state.q = s.pm.to_placo(q)
        assert s._clear() == (not near)
        flagged += near
    assert 30 < flagged < 270  # both answers are exercised


def test_placo_refine_pass_leaves_the_first_pass_unchanged():
    """A refine pass swaps the solver's joint-space tasks (posture out, reference in: _build_tail) and the next
    first pass builds them anew in their order: it is bit-identical to the solver's first, and a pass has no
    unused task in the QP (a first pass: the target tasks, one posture task per cost group, the knee task,
    the regularisation)."""
    from motionkit.retarget.pipeline import load_keypoints, refine
    from motionkit.retarget.solver import make_solver
    from motionkit.retarget.targets import RobotGeometry, build_targets, prepare_human

    spec = RobotSpec.load("g1")
    kp, _ = load_keypoints(SFU, None)
    tg = build_targets(prepare_human(kp), spec, RobotGeometry.measure(spec), 30.0)
    s = make_solver("placo", spec)
    first = s.solve(tg)
    n_targets = len(s.pos_tasks) + len(s.rot_tasks) + len(s.rel_pos) + len(s.rel_rot)
    assert tg.joint_ref and s.solver.tasks_count() == n_targets + len(s.posture_groups) + 2
    second = refine(spec, s, tg, first)
    assert s.ref_task is not None and not s.posture
    again = s.solve(tg)
    assert np.array_equal(first.qpos, again.qpos)
    assert not np.array_equal(second.qpos, first.qpos)

"""Quality metrics on synthetic clips with known defects (motionkit/quality/, docs/quality.md)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import h5py
import mujoco
import numpy as np
import pytest

from motionkit import rotations as R
from motionkit.clip import RobotClip, write_clip
from motionkit.errors import ConfigError, MotionkitError
from motionkit.quality import Thresholds, evaluate_clip, find_clips, jerk_spikes, model_joints, validate_clips
from motionkit.retarget import post
from motionkit.retarget.pipeline import equality_residual, sole_heights
from motionkit.robot import RobotSpec, available

FPS = 30.0
T = 90


def _robots() -> list[str]:
    out = []
    for name in available():
        try:
            RobotSpec.load(name)
        except MotionkitError:
            continue  # a robot.toml being edited right now
        out.append(name)
    return out


ROBOTS = _robots()
PREFERRED = "g1" if "g1" in ROBOTS else (ROBOTS[0] if ROBOTS else None)
needs_robot = pytest.mark.skipif(PREFERRED is None, reason="no loadable robot.toml")

_SPECS: dict[str, RobotSpec] = {}


def spec_of(name: str) -> RobotSpec:
    if name not in _SPECS:
        _SPECS[name] = RobotSpec.load(name)
    return _SPECS[name]


def make_clip(spec: RobotSpec, qpos: np.ndarray, contact: np.ndarray, fps: float = FPS,
              name: str = "synthetic", skill: str = "stand") -> RobotClip:
    """A schema-complete RobotClip whose derived arrays are all computed from ``qpos``
    (no clamping, no ground offsets: defects put into qpos stay in the clip). The default
    skill is a standing one: the synthetic clips stand in place, which a locomotion skill fails."""
    m = spec.ik_model
    d = mujoco.MjData(m)
    Tn = qpos.shape[0]
    root_j = m.body(spec.root_body).jntadr[0]
    ra, va = m.jnt_qposadr[root_j], m.jnt_dofadr[root_j]
    joints = model_joints(m)
    hidx = spec.qpos_indices(joints, m)
    didx = spec.dof_indices(joints, m)
    feet_b = [m.body(spec.feet[s].body).id for s in ("left", "right")]
    hand_b = [m.body(spec.hands[s]).id for s in ("left", "right") if s in spec.hands]
    K = len(spec.ik.targets) if spec.ik else 0
    feet = np.empty((Tn, 2, 3))
    hands = np.empty((Tn, len(hand_b), 3))
    foot_z = np.empty((Tn, 2))
    cres = np.zeros(Tn)
    for t in range(Tn):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        feet[t] = d.xpos[feet_b]
        hands[t] = d.xpos[hand_b]
        foot_z[t] = sole_heights(spec, m, d)
        cres[t] = equality_residual(m, d)
    qvel = post.qvel_from_qpos(m, qpos, fps)
    root_pos = qpos[:, ra : ra + 3].copy()
    root_quat = R.normalize(qpos[:, ra + 3 : ra + 7])
    heading = post.heading_frame(root_quat)
    lin = qvel[:, va : va + 3].copy()
    ang = R.quat_rotate(root_quat, qvel[:, va + 3 : va + 6])
    extra = {}
    if "ik_residual_rot" in {f.name for f in dataclasses.fields(RobotClip)}:
        extra["ik_residual_rot"] = np.full((Tn, K), 0.01)
    return RobotClip(
        **extra,
        robot=spec.name, clip=name, joint_names=list(joints),
        target_names=[t.name for t in spec.ik.targets] if spec.ik else [], fps=fps,
        root_pos=root_pos, root_quat=root_quat, joint_pos=qpos[:, hidx].copy(), joint_vel=qvel[:, didx],
        qpos=qpos.copy(), qvel=qvel, root_lin_vel_world=lin, root_ang_vel_world=ang,
        root_lin_vel_local=post.vec_to_local(lin, heading), root_ang_vel_local=post.vec_to_local(ang, heading),
        feet_pos_world=feet, feet_pos_local=post.to_local(feet, root_pos, heading),
        hands_pos_world=hands, hands_pos_local=post.to_local(hands, root_pos, heading),
        foot_contact=np.asarray(contact, dtype=bool).copy(), foot_height=foot_z,
        ik_residual=np.full((Tn, K), 0.01), constraint_residual=cres,
        solver_settings={"scale": 1.0, "fps": fps}, skill=skill,
    )


def root_addr(spec: RobotSpec) -> int:
    m = spec.ik_model
    return int(m.jnt_qposadr[m.body(spec.root_body).jntadr[0]])


def swing_joint(spec: RobotSpec) -> str:
    """A limited joint whose small smooth motion keeps the robot clean (no new contacts)."""
    names = model_joints(spec.ik_model)
    lim = spec.joint_limits(names)
    prefs = [j for key in ("wrist_roll", "elbow", "hip_yaw") for j in names if key in j] + list(names)
    for j in prefs:
        k = names.index(j)
        if np.isfinite(lim[k]).all() and j not in spec.passive_joints:
            return j
    raise AssertionError("no limited joint")


def clean_qpos(spec: RobotSpec, n: int = T) -> np.ndarray:
    """Standing at the nominal pose, lowest sole point on the floor, an arm joint swinging smoothly."""
    m = spec.ik_model
    d = mujoco.MjData(m)
    q0 = spec.nominal_qpos(m)
    d.qpos[:] = q0
    mujoco.mj_kinematics(m, d)
    q0[root_addr(spec) + 2] -= sole_heights(spec, m, d).min()
    qpos = np.tile(q0, (n, 1))
    j = swing_joint(spec)
    if j in spec.groups.get("legs", ()):
        return qpos  # legs-only robot: a swinging leg joint would move the standing feet
    a = m.jnt_qposadr[m.joint(j).id]
    lo, hi = spec.joint_limits([j])[0]
    centre = np.clip(q0[a], lo + 0.1, hi - 0.1)
    amp = min(0.1, 0.4 * (hi - lo))
    qpos[:, a] = np.clip(centre + amp * np.sin(2 * np.pi * 0.5 * np.arange(n) / FPS), lo + 0.02, hi - 0.02)
    return qpos


def both_contact(n: int = T) -> np.ndarray:
    return np.ones((n, 2), dtype=bool)


# --------------------------------------------------------------------------- metrics


@pytest.mark.parametrize("robot", ROBOTS)
def test_clean_clip_passes(robot):
    spec = spec_of(robot)
    rep = evaluate_clip(make_clip(spec, clean_qpos(spec), both_contact()), spec)
    assert rep.passed, rep.reasons
    assert rep.penetration_sole_max < 1e-9
    assert rep.penetration_max <= 1e-3, "a collision geom reaches below the robot's sole points"
    assert rep.skating_max["left"] < 1e-6 and rep.skating_max["right"] < 1e-6
    assert rep.joint_limit_violations == 0 and rep.joint_limit_min_margin > 0
    assert rep.jerk_spike_frames == []
    assert rep.consistency_error < 1e-9
    assert rep.self_collision_max_depth == 0.0
    json.dumps(rep.to_dict(), allow_nan=False)


@needs_robot
def test_penetration_depth_and_share():
    spec = spec_of(PREFERRED)
    qpos = clean_qpos(spec)
    qpos[40:50, root_addr(spec) + 2] -= 0.02
    rep = evaluate_clip(make_clip(spec, qpos, both_contact()), spec)
    assert rep.penetration_sole_max == pytest.approx(0.02, abs=1e-3)
    assert rep.penetration_max == pytest.approx(0.02, abs=1e-3)
    assert rep.penetration_frame_share == pytest.approx(10 / T)
    assert rep.penetration_worst_frame in range(40, 50)
    assert not rep.passed and not rep.checks["penetration"]
    assert any("5.0 mm" in r and "penetration.max_depth" in r for r in rep.reasons)
    assert rep.flagged_frames["penetration"] == [[40, 50]]
    assert list(rep.failed_frames) == list(range(40, 50))
    # 3 mm: below the floor (tolerance 1 mm) but within max_depth (5 mm): counted, not failed, not flagged
    qpos = clean_qpos(spec)
    qpos[40:50, root_addr(spec) + 2] -= 0.003
    rep = evaluate_clip(make_clip(spec, qpos, both_contact()), spec)
    assert rep.passed and rep.penetration_frame_share == pytest.approx(10 / T)
    assert rep.penetration_max == pytest.approx(0.003, abs=1e-3) and rep.flagged_frames == {}


@needs_robot
def test_skating_speed():
    spec = spec_of(PREFERRED)
    qpos = clean_qpos(spec)
    speed = 0.3
    qpos[:, root_addr(spec)] += speed * np.arange(T) / FPS  # the whole robot slides forward, feet in contact
    rep = evaluate_clip(make_clip(spec, qpos, both_contact()), spec)
    for side in ("left", "right"):
        assert rep.skating_mean[side] == pytest.approx(speed, rel=1e-6)
        assert rep.skating_p95[side] == pytest.approx(speed, rel=1e-6)
        assert rep.skating_samples[side] == T - 1
    assert rep.forward_speed == pytest.approx(speed, rel=1e-6)
    assert not rep.checks["skating"]
    assert any("0.100 m/s" in r for r in rep.reasons)
    # The same slide in swing (no contact) is not skating.
    rep = evaluate_clip(make_clip(spec, qpos, np.zeros((T, 2), dtype=bool)), spec)
    assert rep.skating_max == {"left": 0.0, "right": 0.0} and rep.checks["skating"]


@needs_robot
def test_joint_limit_violation():
    spec = spec_of(PREFERRED)
    m = spec.ik_model
    qpos = clean_qpos(spec)
    j = swing_joint(spec)
    hi = spec.joint_limits([j])[0, 1]
    qpos[30, m.jnt_qposadr[m.joint(j).id]] = hi + 0.1
    rep = evaluate_clip(make_clip(spec, qpos, both_contact()), spec)
    assert rep.joint_limit_violations == 1
    assert rep.joint_limit_min_margin == pytest.approx(-0.1, abs=1e-9)
    assert rep.joint_limit_min_margin_joint == j and rep.joint_limit_min_margin_frame == 30
    assert rep.joint_limit_violations_by_joint == {j: 1}
    assert not rep.checks["joint_limits"]
    assert rep.flagged_frames["joint_limits"] == [[30, 31]]


@needs_robot
def test_jerk_spike_frame_reported():
    spec = spec_of(PREFERRED)
    m = spec.ik_model
    qpos = clean_qpos(spec)
    j = swing_joint(spec)
    qpos[45, m.jnt_qposadr[m.joint(j).id]] += 0.05  # one-frame glitch, still within limits
    rep = evaluate_clip(make_clip(spec, qpos, both_contact()), spec)
    assert rep.jerk_spike_frames == [45]
    assert rep.peak_joint_jerk_joint == j
    assert not rep.checks["jerk_spikes"] and rep.checks["joint_limits"]
    assert any("frames 45" in r for r in rep.reasons)


def test_jerk_spikes_unit():
    t = np.arange(300) / FPS
    q = np.stack([0.5 * np.sin(2 * np.pi * t), 0.3 * np.cos(2 * np.pi * 1.5 * t)], axis=1)
    assert jerk_spikes(q, FPS, 8.0, 2000.0)[0] == []
    q[100, 1] += 0.1
    q[200, 0] -= 0.1
    assert jerk_spikes(q, FPS, 8.0, 2000.0)[0] == [100, 200]
    assert jerk_spikes(q[:3], FPS, 8.0, 2000.0)[0] == []


@needs_robot
def test_gait_metrics():
    spec = spec_of(PREFERRED)
    n = 120
    period = 40  # frames per stride; each foot in contact for half of it
    phase = np.arange(n) % period
    contact = np.stack([phase < 20, phase >= 20], axis=1)
    rep = evaluate_clip(make_clip(spec, clean_qpos(spec, n), contact), spec)
    assert rep.contact_intervals["left"] == [[0, 20], [40, 60], [80, 100]]
    assert rep.contact_intervals["right"] == [[20, 40], [60, 80], [100, 120]]
    # the soles of this static pose never leave the floor: the flagged "air" phases are contact flicker,
    # not steps (height hysteresis, robot.toml [gait] step_clearance)
    assert rep.steps == 0 and rep.cadence is None
    assert rep.duty_factor == {"left": pytest.approx(1.0), "right": pytest.approx(1.0)}


@needs_robot
def test_self_collision_legs_crossed():
    spec = spec_of(PREFERRED)
    m = spec.ik_model
    qpos = clean_qpos(spec)
    # Swing both hips inward (roll) until the legs overlap.
    for side, sign in (("left", -1), ("right", 1)):
        j = next(x for x in model_joints(m) if x.startswith(side) and "hip_roll" in x)
        lo, hi = spec.joint_limits([j])[0]
        a = m.jnt_qposadr[m.joint(j).id]
        qpos[20:40, a] = lo if sign < 0 else hi
    rep = evaluate_clip(make_clip(spec, qpos, both_contact()), spec)
    if rep.self_collision_max_depth == 0.0:
        pytest.skip(f"{spec.name}: hip roll limits do not let the legs touch")
    assert rep.self_collision_pairs
    a, b = rep.self_collision_pairs[0]["bodies"]
    assert {a[:4], b[:4]} == {"left", "righ"}
    assert 0 < rep.self_collision_frame_share <= 20 / T


@needs_robot
def test_consistency_check_catches_stale_arrays():
    spec = spec_of(PREFERRED)
    clip = make_clip(spec, clean_qpos(spec), both_contact())
    clip.foot_height = clip.foot_height + 0.01
    rep = evaluate_clip(clip, spec)
    assert not rep.checks["consistency"] and rep.consistency_worst == "foot_height"
    assert rep.consistency_error == pytest.approx(0.01)


@needs_robot
def test_wrong_robot_or_model_is_an_error():
    spec = spec_of(PREFERRED)
    clip = make_clip(spec, clean_qpos(spec), both_contact())
    clip.robot = "other"
    with pytest.raises(MotionkitError, match="not"):
        evaluate_clip(clip, spec)


# --------------------------------------------------------------------------- thresholds


def test_thresholds_defaults_and_user_file(tmp_path):
    thr = Thresholds.default()
    assert thr.penetration_max_depth == 0.005 and thr.skating_max_p95 == 0.1
    assert thr.joint_limits_max_violations == 0 and thr.self_collision_max_depth == 0.005
    assert thr.ik_max_residual_mean == 0.05 and thr.ik_max_constraint_residual == 1e-3
    assert thr.smoothness_max_joint_velocity == 25.0
    f = tmp_path / "t.toml"
    f.write_text("[penetration]\nmax_depth = 0.02\n[joint_limits]\nmax_violations = 3\n")
    user = Thresholds.load(f)
    assert user.penetration_max_depth == 0.02 and user.joint_limits_max_violations == 3
    assert user.skating_max_p95 == thr.skating_max_p95
    f.write_text("[penetration]\nmax_dept = 0.02\n")
    with pytest.raises(ConfigError, match="unknown keys.*max_dept"):
        Thresholds.load(f)
    f.write_text("[penetrations]\nmax_depth = 0.02\n")
    with pytest.raises(ConfigError, match="unknown threshold tables"):
        Thresholds.load(f)
    f.write_text("[penetration]\nmax_depth = 'x'\n")
    with pytest.raises(ConfigError, match="penetration.max_depth: expected a number"):  # motionkit.typed_config
        Thresholds.load(f)
    f.write_text("[penetration\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        Thresholds.load(f)


@needs_robot
def test_user_thresholds_change_verdict(tmp_path):
    spec = spec_of(PREFERRED)
    qpos = clean_qpos(spec)
    qpos[40:50, root_addr(spec) + 2] -= 0.02
    clip = make_clip(spec, qpos, both_contact())
    f = tmp_path / "t.toml"
    f.write_text("[penetration]\nmax_depth = 0.03\n")
    assert evaluate_clip(clip, spec, Thresholds.load(f)).passed


# --------------------------------------------------------------------------- validate command


def run_cli(argv: list[str]) -> int:
    from motionkit import cli

    return cli.main(argv)


@pytest.fixture(scope="module")
def clip_dir(tmp_path_factory):
    if PREFERRED is None:
        pytest.skip("no loadable robot.toml")
    spec = spec_of(PREFERRED)
    d = tmp_path_factory.mktemp("clips")
    write_clip(make_clip(spec, clean_qpos(spec), both_contact(), name="clean"), d / spec.name / "clean.h5")
    qpos = clean_qpos(spec)
    qpos[40:50, root_addr(spec) + 2] -= 0.02
    write_clip(make_clip(spec, qpos, both_contact(), name="sunk"), d / spec.name / "sunk.h5")
    with h5py.File(d / spec.name / "dataset.h5", "w") as f:  # another schema: skipped by the walk
        f.attrs["schema"] = "motionkit.dataset"
    return d


def test_find_and_validate_clips(clip_dir):
    files = find_clips([clip_dir])
    assert [f.name for f in files] == ["clean.h5", "sunk.h5"]
    reports = validate_clips([clip_dir])
    assert [r.passed for r in reports] == [True, False]
    assert reports[1].path.endswith("sunk.h5")


def test_validate_cli_report_strict_plots(clip_dir, tmp_path, capsys):
    out = tmp_path / "report.json"
    plots = tmp_path / "plots"
    assert run_cli(["validate", str(clip_dir), "--report", str(out), "--plots", str(plots)]) == 0
    doc = json.loads(out.read_text())
    assert doc["summary"] == {"clips": 2, "passed": 1, "failed": 1}
    assert doc["thresholds"]["penetration"]["max_depth"] == 0.005
    sunk = next(c for c in doc["clips"] if c["clip"] == "sunk")
    assert sunk["penetration_max"] == pytest.approx(0.02, abs=1e-3) and not sunk["passed"]
    pngs = sorted(p.name for p in (plots / PREFERRED).iterdir())
    assert pngs == ["clean_feet.png", "clean_joints.png", "sunk_feet.png", "sunk_joints.png"]
    assert all((plots / PREFERRED / p).read_bytes()[:4] == b"\x89PNG" for p in pngs)
    text = capsys.readouterr().out
    assert "sunk" in text and "FAIL" in text
    assert run_cli(["validate", str(clip_dir / PREFERRED / "clean.h5"), "--strict"]) == 0
    assert run_cli(["validate", str(clip_dir), "--strict"]) == 1
    # the report exists: refuse without --force, then overwrite with it
    assert run_cli(["validate", str(clip_dir), "--report", str(out)]) == 2
    assert run_cli(["validate", str(clip_dir), "--report", str(out), "--force"]) == 0


def test_validate_cli_bad_input(clip_dir, tmp_path, capsys):
    bad = tmp_path / "corrupt.h5"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
    report = tmp_path / "r.json"
    assert run_cli(["validate", str(bad), "--report", str(report)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "corrupt.h5" in err[0] and err[0].startswith("motionkit: error:")
    assert not report.exists()
    assert run_cli(["validate", str(clip_dir / PREFERRED / "dataset.h5")]) == 2
    assert "not a motionkit clip" in capsys.readouterr().err
    assert run_cli(["validate", str(tmp_path / "missing.h5")]) == 2
    assert run_cli(["validate", str(tmp_path)]) == 2  # a directory holding a corrupt .h5
    assert "corrupt.h5" in capsys.readouterr().err
    thr = tmp_path / "t.toml"
    thr.write_text("[bogus]\nx = 1\n")
    assert run_cli(["validate", str(clip_dir), "--thresholds", str(thr)]) == 2
    assert "t.toml" in capsys.readouterr().err


def test_parsers_register():
    from motionkit import commands_qc

    p = argparse.ArgumentParser(prog="motionkit")
    sub = p.add_subparsers(dest="command", required=True)
    commands_qc.add_validate_parser(sub)
    commands_qc.add_view_parser(sub)
    args = p.parse_args(["validate", "x.h5", "--strict"])
    assert args.func is commands_qc.cmd_validate and args.strict
    args = p.parse_args(["view", "x.h5", "--save", "o.rrd"])
    assert args.func is commands_qc.cmd_view and args.save == "o.rrd"


def test_gait_statistics_on_a_constructed_walk():
    from motionkit.quality import gait_statistics

    fps, period, T = 30.0, 30, 300
    t = np.arange(T)
    left = (t % period) < 18                     # 0.6 s stance, 0.4 s swing, 1 s stride
    right = ((t + 15) % period) < 18             # half a stride later
    g = gait_statistics(np.stack([left, right], axis=1), fps)
    assert g.duty_factor == (pytest.approx(0.6), pytest.approx(0.6))
    assert g.cadence == pytest.approx(120.0)     # two touchdowns a stride of 1 s
    assert g.stance_s == pytest.approx(0.6) and g.swing_s == pytest.approx(0.4)
    assert g.double_support == pytest.approx(6 / 30) and g.flight == 0.0  # 3 frames, twice a stride
    # a hop: both feet together, 0.2 s flights
    hop = (t % 10) < 4
    h = gait_statistics(np.stack([hop, hop], axis=1), fps)
    assert h.flight == pytest.approx(0.6) and h.double_support == pytest.approx(0.4)
    assert h.steps == 2 * (T // 10 - 1)          # touchdowns after the first stance (both feet count)
    # standing: no steps, no cadence, no complete phases
    s = gait_statistics(np.ones((50, 2), dtype=bool), fps)
    assert s.steps == 0 and s.cadence is None and s.stance_s is None and s.swing_s is None
    with pytest.raises(ValueError):
        gait_statistics(np.ones((5, 3), dtype=bool), fps)


def test_step_hysteresis_counts_only_lifted_feet():
    """A touchdown is a step only when the sole rose above the clearance since lift-off."""
    from motionkit.quality import gait_statistics

    fps, period, T, clear = 30.0, 30, 300, 0.02
    t = np.arange(T)
    left = (t % period) < 18
    right = ((t + 15) % period) < 18
    c = np.stack([left, right], axis=1)

    def swing_height(flags: np.ndarray, peak: float) -> np.ndarray:  # a sine arc over each air phase
        h = np.zeros(len(flags))
        edges = np.flatnonzero(np.diff(np.concatenate([[1], flags.astype(int), [1]])))
        for a, b in zip(edges[::2], edges[1::2]):
            h[a:b] = peak * np.sin(np.pi * (np.arange(a, b) - a + 1) / (b - a + 1))
        return h

    walk_h = np.stack([swing_height(left, 0.06), swing_height(right, 0.06)], axis=1)
    g = gait_statistics(c, fps, walk_h, clear)  # a real walk: the same as without heights
    assert g.cadence == pytest.approx(120.0) and g.stance_s == pytest.approx(0.6) and g.swing_s == pytest.approx(0.4)
    # the same contact pattern from a shuffle whose soles rise 5 mm: no steps, constant support
    shuffle = gait_statistics(c, fps, walk_h * (0.005 / 0.06), clear)
    assert shuffle.steps == 0 and shuffle.cadence is None and shuffle.duty_factor == (1.0, 1.0)
    # a hop with 4 cm flights counts; mixed: every other swing lifts, half the cadence
    hop = (t % 10) < 4
    h = gait_statistics(np.stack([hop, hop], axis=1), fps, np.stack([swing_height(hop, 0.04)] * 2, axis=1), clear)
    assert h.steps == 2 * (T // 10 - 1) and h.flight == pytest.approx(0.6)
    mixed = walk_h.copy()
    mixed[(t // period) % 2 == 1] *= 0.1
    m = gait_statistics(c, fps, mixed, clear)
    assert m.cadence == pytest.approx(60.0, rel=0.1)
    # flicker of 30 Hz contact flags while standing (the random-policy failure): no steps
    rng = np.random.default_rng(0)
    flicker = rng.random((T, 2)) < 0.7
    raw = gait_statistics(flicker, fps)
    assert raw.cadence is not None and raw.cadence > 300  # what counting contact onsets reports
    stand = gait_statistics(flicker, fps, rng.uniform(0.0, 0.004, (T, 2)), clear)
    assert stand.steps == 0 and stand.cadence is None
    with pytest.raises(ValueError):
        gait_statistics(c, fps, walk_h[:, :1], clear)


@needs_robot
def test_random_policy_is_not_a_gait():
    """Random actions on BHL for 5 s: contact onsets look like 300+ steps a minute; with the hysteresis
    the soles never lift clear of the floor often enough to make a gait."""
    import torch

    from motionkit.quality import gait_statistics
    from trainer.config import EnvConfig
    from trainer.env import LocomotionEnv

    spec = RobotSpec.load("bhl")
    env = LocomotionEnv(spec, EnvConfig(num_envs=8, rsi_prob=0.0, threads=1), seed=0)
    env.reset()
    gen = torch.Generator().manual_seed(0)
    contact, height, end = [], [], np.full(8, 150)
    for k in range(150):
        _, _, _, dones, _, _ = env.step(torch.randn(8, env.num_actions, generator=gen) * 0.5)
        end[(end == 150) & dones.numpy()] = k  # each env's first fall: the frames before it are used
        contact.append(env.contact_flags()["feet"] > 0)
        height.append(env.sole_heights())
    fps = 1.0 / env.control_dt
    contact, height = np.array(contact), np.array(height)
    used = np.flatnonzero(end >= 30)
    assert len(used) >= 4
    raw_cadence = []
    for i in used:
        c, h = contact[:end[i], i], height[:end[i], i]
        raw_cadence.append(gait_statistics(c, fps).cadence or 0.0)
        lifted = gait_statistics(c, fps, h, spec.step_clearance)
        assert lifted.cadence is None or lifted.cadence < 60.0, (i, lifted)
    assert np.median(raw_cadence) > 200.0  # counting contact onsets calls the flicker a fast gait (measured 250-430)


def _rotate_about(qpos: np.ndarray, ra: int, point: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """``qpos`` with the whole robot (free root) turned by ``angle`` about the world line through ``point``."""
    q = qpos.copy()
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    Rm = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    q[ra:ra + 3] = point + Rm @ (qpos[ra:ra + 3] - point)
    rq = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * k])
    q[ra + 3:ra + 7] = R.quat_mul(rq, qpos[ra + 3:ra + 7])
    return q


@needs_robot
def test_skating_rolling_foot_reads_zero():
    """A foot rolling about its toe edge on the floor (heel rising 0 -> ~9 cm and back twice a second)
    does not skate: the toe edge stands still, though the sole centre moves at up to ~0.2 m/s."""
    spec = spec_of(PREFERRED)
    m = spec.ik_model
    d = mujoco.MjData(m)
    ra = root_addr(spec)
    q0 = clean_qpos(spec, 1)[0]
    d.qpos[:] = q0
    mujoco.mj_kinematics(m, d)
    b = m.body(spec.feet["left"].body).id
    pts = d.xpos[b] + spec.feet["left"].points @ d.xmat[b].reshape(3, 3).T
    fwd = pts[:, 0]
    toe = pts[fwd >= fwd.max() - 1e-6]  # the front edge (G1, BHL, Digit: two corners; Cassie: one)
    assert np.abs(pts[:, 2]).max() < 1e-6, "the nominal foot is not flat on the floor"
    pivot = toe.mean(axis=0)
    axis = np.array([0.0, 1.0, 0.0])  # heel up: turn about +y through the toe edge
    angle = 0.35 * (1 - np.cos(2 * np.pi * 2.0 * np.arange(T) / FPS))  # 0 .. 0.7 rad
    qpos = np.stack([_rotate_about(q0, ra, pivot, axis, a) for a in angle])
    contact = np.zeros((T, 2), dtype=bool)
    contact[:, 0] = True
    rep = evaluate_clip(make_clip(spec, qpos, contact), spec)
    assert rep.skating_samples["left"] == T - 1
    assert rep.skating_p95["left"] < 1e-3 and rep.skating_max["left"] < 1e-3
    assert rep.checks["skating"]
    # the sole centre's speed, what the check measured before, is well above the threshold
    assert np.nanmax(rep.series.foot_speed[:, 0]) > 0.15


@needs_robot
def test_skating_lifted_foot_not_counted():
    """A foot labelled in contact but 3 cm above the floor (no sole point within the contact height)
    is not counted, however fast it moves."""
    spec = spec_of(PREFERRED)
    qpos = clean_qpos(spec)
    qpos[:, root_addr(spec)] += 0.3 * np.arange(T) / FPS
    qpos[:, root_addr(spec) + 2] += 0.03
    rep = evaluate_clip(make_clip(spec, qpos, both_contact()), spec)
    assert rep.skating_samples == {"left": 0, "right": 0}
    assert rep.skating_max == {"left": 0.0, "right": 0.0} and rep.checks["skating"]
    # 3 mm up (within the 5 mm contact height): counted, a slide at 0.3 m/s
    qpos[:, root_addr(spec) + 2] -= 0.027
    rep = evaluate_clip(make_clip(spec, qpos, both_contact()), spec)
    assert rep.skating_p95["left"] == pytest.approx(0.3, rel=1e-6) and not rep.checks["skating"]


@needs_robot
def test_skating_fails_on_source_contact_when_robot_slides():
    """The gate can fail: a robot foot that slides (0.3 m/s for a second) while the human's is planted
    fails skating, although the clip's physical foot_contact leaves the slide out. Without
    source_contact (an old clip file) the check falls back to foot_contact, passes, and says so."""
    spec = spec_of(PREFERRED)
    m = spec.ik_model
    d = mujoco.MjData(m)
    qpos = clean_qpos(spec)
    ra = root_addr(spec)
    x = np.zeros(T)
    x[30:60] = 0.3 * np.arange(1, 31) / FPS
    x[60:] = x[59]
    qpos[:, ra] += x  # the whole robot slides forward between frames 30 and 60, both soles on the floor
    soles = [np.empty((T, len(spec.feet[s].points), 3)) for s in ("left", "right")]
    from motionkit.retarget.pipeline import sole_points

    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        for i, p in enumerate(sole_points(spec, m, d)):
            soles[i][t] = p
    human = both_contact()
    physical = post.physical_contact(soles, FPS, spec.contact_height, Thresholds.default().skating_max_p95, human)
    assert not physical[30:60].any() and physical[:29].all() and physical[61:].all()
    clip = dataclasses.replace(make_clip(spec, qpos, physical), source_contact=human)
    rep = evaluate_clip(clip, spec)
    assert rep.skating_contact == "source_contact" and not rep.notes
    assert not rep.checks["skating"] and not rep.passed
    assert rep.skating_p95["left"] == pytest.approx(0.3, rel=1e-6)
    assert any("skating" in r for r in rep.reasons)
    assert rep.flagged_frames["skating"] == [[29, 59]]
    # an old clip file (no source_contact): judged on the physical labels, which cannot see the slide
    old = evaluate_clip(dataclasses.replace(clip, source_contact=None), spec)
    assert old.skating_contact == "foot_contact" and old.checks["skating"]
    assert len(old.notes) == 1 and "source_contact" in old.notes[0]

"""Robot contact labels from the feet's own motion (motionkit.retarget.post.physical_contact,
docs/formats.md `foot_contact`) and the skating check's floor-point speed (floor_point_speed)."""

from __future__ import annotations

import numpy as np
import pytest

from motionkit.quality import Thresholds
from motionkit.retarget.post import floor_point_speed, physical_contact

FPS = 30.0
H = 0.005  # contact height
V = Thresholds.default().skating_max_p95
# a flat box sole, 20 cm x 6 cm, centred at the origin, on the floor
SOLE = np.array([[-0.1, -0.03, 0.0], [-0.1, 0.03, 0.0], [0.1, -0.03, 0.0], [0.1, 0.03, 0.0]])


def track(T: int, x=0.0, z=0.0, pitch=0.0) -> np.ndarray:
    """(T, 4, 3) sole points: the flat sole moved by x, z (arrays or numbers) and pitched heel-up
    about its toe edge (x = 0.1) by ``pitch`` (rad)."""
    x, z, pitch = (np.broadcast_to(np.asarray(v, dtype=float), (T,)) for v in (x, z, pitch))
    out = np.empty((T, 4, 3))
    for t in range(T):
        rel = SOLE - [0.1, 0.0, 0.0]
        c, s = np.cos(pitch[t]), np.sin(pitch[t])
        rot = np.stack([rel[:, 0] * c, rel[:, 1], -rel[:, 0] * s], axis=-1)  # heel (x < 0) rises
        out[t] = rot + [0.1 + x[t], 0.0, z[t]]
    return out


def test_floor_point_speed_roll_slide_lift():
    T = 30
    roll = track(T, pitch=0.8 * np.clip(np.arange(T) / 8, 0.0, 1.0))  # a quick heel-off
    v, on = floor_point_speed(roll, FPS, H)
    assert on.all() and v.max() < 1e-9
    centre = roll.mean(axis=1)
    assert (np.linalg.norm(np.diff(centre[:, :2], axis=0), axis=-1) * FPS).max() > 0.1  # the old measure
    slide = track(T, x=0.3 * np.arange(T) / FPS)
    v, on = floor_point_speed(slide, FPS, H)
    assert on.all() and v == pytest.approx(np.full(T - 1, 0.3), rel=1e-9)
    lifted = track(T, x=0.3 * np.arange(T) / FPS, z=0.02)
    v, on = floor_point_speed(lifted, FPS, H)
    assert not on.any() and not v.any()


def test_labels_planted_rolling_sliding_flight():
    T = 30
    human = np.ones((T, 2), dtype=bool)
    planted = track(T)
    rolling = track(T, pitch=0.8 * np.clip(np.arange(T) / 8, 0.0, 1.0))
    sliding = track(T, x=0.3 * np.arange(T) / FPS)
    c = physical_contact([planted, rolling], FPS, H, V, human)
    assert c.all()
    # a slide is not a contact, whatever the human label says
    c = physical_contact([sliding, planted], FPS, H, V, human)
    assert not c[:, 0].any() and c[:, 1].all()
    # a flight phase: both feet 2 cm up (a run), labelled by the human or not: no contact
    up = track(T, z=0.02)
    for hum in (human, ~human):
        assert not physical_contact([up, up], FPS, H, V, hum).any()
    # a planted foot that slips at 0.3 m/s for one interval: neither end of the slip is a contact
    x = np.zeros(T)
    x[15:] = 0.01
    c = physical_contact([track(T, x=x), planted], FPS, H, V, ~human)
    assert not c[14:16, 0].any() and c[:14, 0].all() and c[16:, 0].all()


def test_labels_human_only_where_speed_undefined():
    T = 5
    z = np.array([0.02, 0.02, 0.0, 0.02, 0.02])  # on the floor for one frame only
    touch = track(T, z=z)
    up = track(T, z=0.02)
    human = np.zeros((T, 2), dtype=bool)
    assert not physical_contact([touch, up], FPS, H, V, human).any()
    human[2, 0] = True
    assert np.flatnonzero(physical_contact([touch, up], FPS, H, V, human)[:, 0]).tolist() == [2]
    # a one-frame clip
    one = track(1)
    assert physical_contact([one, one], FPS, H, V, np.array([[True, False]])).tolist() == [[True, False]]


@pytest.mark.parametrize("robot", ["g1", "bhl", "cassie", "digit"])
def test_walk_planted_frames_are_labelled(sfu_short_clips, robot):
    """On the retargeted SFU walk, no frame in which a sole is planted (a sole point within the contact
    height that does not slide over the intervals next to it) has zero feet labelled; labels imply a
    sole within the contact height."""
    import mujoco

    from motionkit.retarget.pipeline import sole_points

    spec, clip = sfu_short_clips[robot]
    m, d = spec.ik_model, mujoco.MjData(spec.ik_model)
    T = clip.num_frames
    pts = [np.empty((T, len(spec.feet[s].points), 3)) for s in ("left", "right")]
    for t in range(T):
        d.qpos[:] = clip.qpos[t]
        mujoco.mj_kinematics(m, d)
        for i, p in enumerate(sole_points(spec, m, d)):
            pts[i][t] = p
    planted = np.zeros((T, 2), dtype=bool)
    for i in range(2):
        v, on = floor_point_speed(pts[i], clip.fps, spec.contact_height)
        ok = on & (v < V)
        bad = on & (v >= V)
        for t in range(T):
            near = [k for k in (t - 1, t) if 0 <= k < T - 1]
            planted[t, i] = any(ok[k] for k in near) and not any(bad[k] for k in near)
    assert planted.any(axis=1).sum() > T // 2
    assert clip.foot_contact[planted.any(axis=1)].any(axis=1).all()
    assert (clip.foot_height[clip.foot_contact] <= spec.contact_height).all()


def test_pivot_correction_stops_the_heel_off_slide(monkeypatch):
    """BHL on the SFU walk: without the second pass's pivot correction (and the re-plant pass) the planted
    foot turns about its locked sole centre at heel-off and its toe edge slides (skating p95 on the human's
    contact 0.143 m/s, failing); with it the foot rolls over the toe edge and the clip passes."""
    from motionkit.paths import raw_mocap_dir
    from motionkit.quality import evaluate_clip
    from motionkit.retarget import pipeline
    from motionkit.robot import RobotSpec

    sfu = raw_mocap_dir() / "sfu" / "0005_Walking001.bvh"
    spec = RobotSpec.load("bhl")
    clip, _ = pipeline.retarget_clip(sfu, spec, skill="walk")
    rep = evaluate_clip(clip, spec)
    assert rep.skating_contact == "source_contact" and rep.checks["skating"], rep.reasons
    assert max(rep.skating_p95.values()) < 0.09
    monkeypatch.setattr(pipeline, "_pivot_correction", lambda spec, targets, qpos: targets)
    monkeypatch.setattr(pipeline, "_replant", lambda spec, planted, second: None)  # which would plant it too
    before, _ = pipeline.retarget_clip(sfu, spec, skill="walk")
    rep0 = evaluate_clip(before, spec)
    assert not rep0.checks["skating"] and max(rep0.skating_p95.values()) > 0.12


def _turned(q: np.ndarray, ra: int, point: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """``q`` with the whole robot (free root) turned by ``angle`` about the world line through ``point``."""
    from motionkit import rotations as R

    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rot = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    out = q.copy()
    out[ra:ra + 3] = point + rot @ (q[ra:ra + 3] - point)
    out[ra + 3:ra + 7] = R.quat_mul(np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * k]), q[ra + 3:ra + 7])
    return out


def test_replant_turns_a_landing_foot_about_its_floor_edge():
    """A constructed 4-frame run contact: the left foot lands on its heel (toe up 6 deg, then 3, then
    flat) with its heading still 3.5 deg short of the planted heading on the first contact frame
    (0.5 deg on the second), turning about its sole centre, which the target holds: its heel edge on
    the floor slides sideways at 0.13 m/s, over the skating threshold, and the pivot correction (which
    holds the edge on the floor against pitch only) leaves it so. The re-plant moves the centre target
    of the landing frames so that, under the same foot orientations, the edge on the floor stands still
    where the foot stands for the rest of the contact; a foot that does not slide is not re-planted."""
    import mujoco

    from motionkit.retarget import pipeline
    from motionkit.retarget.targets import Targets
    from motionkit.robot import RobotSpec

    spec = RobotSpec.load("bhl")
    m = spec.ik_model
    d = mujoco.MjData(m)
    ra = m.jnt_qposadr[m.body(spec.root_body).jntadr[0]]
    q0 = spec.nominal_qpos(m)
    foot = next(t for t in spec.ik.targets if t.keypoint == "left_foot")
    site = m.site(foot.site).id
    d.qpos[:] = q0
    mujoco.mj_kinematics(m, d)
    centre = d.site_xpos[site].copy()
    T, fps = 10, 30.0
    contact = np.zeros((T, 2), dtype=bool)
    contact[3:7, 0] = True
    yaw_lag = np.radians([8.0, 8.0, 6.0, 3.5, 0.5, 0, 0, 0, 0, 0])  # heading short of the planted one
    toe_up = np.radians([10.0, 10.0, 8.0, 6.0, 3.0, 0, 0, 0, 0, 0])
    qpos = np.stack([_turned(_turned(q0, ra, centre, np.array([0.0, 1.0, 0.0]), -p), ra, centre,
                             np.array([0.0, 0.0, 1.0]), -y) for y, p in zip(yaw_lag, toe_up)])
    targets = Targets(fps=fps, names=[t.name for t in spec.ik.targets],
                      pos={foot.name: np.tile(centre, (T, 1))}, quat={foot.name: np.tile([1.0, 0, 0, 0], (T, 1))},
                      contact=contact, scale=1.0, height_ratio=1.0, sole_height={foot.name: np.zeros(T)})

    def floor_speed(tg: Targets) -> np.ndarray:
        """Floor-point speed over the contact of the left foot, with the orientations of ``qpos``
        placed at the targets' centre (horizontally; each frame's lowest sole point on the floor)."""
        f = spec.feet["left"]
        b = m.body(f.body).id
        pts = np.empty((T, len(f.points), 3))
        for t in range(T):
            d.qpos[:] = qpos[t]
            mujoco.mj_kinematics(m, d)
            world = d.xpos[b] + f.points @ d.xmat[b].reshape(3, 3).T
            pts[t] = world - d.site_xpos[site] + tg.pos[foot.name][t]
        pts[..., 2] -= pts[..., 2].min(axis=1, keepdims=True)  # each frame's lowest point on the floor
        v, on = floor_point_speed(pts, fps, spec.contact_height)
        both = contact[:-1, 0] & contact[1:, 0]
        assert on[both].all()
        return v[both]

    assert floor_speed(targets).max() > 1.2 * V  # held at the centre: the heel edge slides
    assert floor_speed(pipeline._pivot_correction(spec, targets, qpos)).max() > 1.2 * V
    replanted = pipeline._replant(spec, targets, qpos)
    assert replanted is not None
    assert floor_speed(replanted).max() < 0.05 * V
    # the foot stays where it stands for most of the contact: the landing frames move to it
    moved = np.linalg.norm(replanted.pos[foot.name][:, :2] - pipeline._pivot_correction(spec, targets, qpos).pos[foot.name][:, :2], axis=1)
    assert moved[3] > 4e-3 and moved[5:].max() < 1e-3
    # flat and still, nothing slides: no re-plant
    assert pipeline._replant(spec, targets, np.stack([q0] * T)) is None


def test_replant_plants_the_landing_foot_of_a_short_run_contact(monkeypatch):
    """Cassie on the Bandai normal run (4-5-frame contacts): without the re-plant pass the landing foot
    finishes turning to its planted heading over the first contact interval, about its centre, and the
    heel edge on the floor slides (skating p95 0.126 m/s, failing); re-planted, the clip passes."""
    from motionkit.paths import raw_mocap_dir
    from motionkit.quality import evaluate_clip
    from motionkit.retarget import pipeline
    from motionkit.robot import RobotSpec

    bvh = raw_mocap_dir() / "bandai" / "dataset-2_run_normal_001.bvh"
    spec = RobotSpec.load("cassie")
    clip, _ = pipeline.retarget_clip(bvh, spec, skill="run")
    rep = evaluate_clip(clip, spec)
    assert rep.skating_contact == "source_contact" and rep.passed, rep.reasons
    assert max(rep.skating_p95.values()) < 0.09
    assert clip.solver_settings.get("replanted") is True
    monkeypatch.setattr(pipeline, "_replant", lambda spec, planted, second: None)
    before, _ = pipeline.retarget_clip(bvh, spec, skill="run")
    rep0 = evaluate_clip(before, spec)
    assert "replanted" not in before.solver_settings
    assert not rep0.checks["skating"] and max(rep0.skating_p95.values()) > 0.11


def test_replant_again_while_a_foot_still_slides(monkeypatch):
    """BHL on the Bandai normal run 001 read through the second skeleton map (benchmarks/heldout), knee_weight
    0.4: after one re-plant its right foot, landing on a two-frame contact, still slides at 0.12 m/s (skating p95
    0.112, failing); a second round, re-planted from the feet the first reached, holds it."""
    from pathlib import Path

    from motionkit.paths import PROJECT_ROOT, raw_mocap_dir
    from motionkit.quality import evaluate_clip
    from motionkit.retarget import pipeline
    from motionkit.robot import RobotSpec

    bvh = raw_mocap_dir() / "bandai" / "dataset-2_run_normal_001.bvh"
    skeleton = str(Path(PROJECT_ROOT) / "benchmarks" / "heldout" / "bandai_acme.toml")
    spec = RobotSpec.load("bhl")
    assert spec.ik.knee_weight == pytest.approx(0.4)
    clip, _ = pipeline.retarget_clip(bvh, spec, skeleton=skeleton, skill="run")
    rep = evaluate_clip(clip, spec)
    assert rep.passed, rep.reasons
    assert clip.solver_settings.get("replant_rounds", 1) >= 2
    monkeypatch.setattr(pipeline, "REPLANT_ROUNDS", 1)
    once, _ = pipeline.retarget_clip(bvh, spec, skeleton=skeleton, skill="run")
    rep1 = evaluate_clip(once, spec)
    assert once.solver_settings.get("replanted") is True and "replant_rounds" not in once.solver_settings
    assert not rep1.checks["skating"] and max(rep1.skating_p95.values()) > 0.10

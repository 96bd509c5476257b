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
    """BHL on the SFU walk: without the second pass's pivot correction the planted foot turns about its
    locked sole centre at heel-off and its toe edge slides (skating p95 on the human's contact 0.143 m/s,
    failing); with it the foot rolls over the toe edge and the clip passes."""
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
    before, _ = pipeline.retarget_clip(sfu, spec, skill="walk")
    rep0 = evaluate_clip(before, spec)
    assert not rep0.checks["skating"] and max(rep0.skating_p95.values()) > 0.12

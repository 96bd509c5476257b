"""Knee flexion: the per-frame knee reference ([ik] knee_weight) and the limit-clipped style figure."""

import dataclasses

import numpy as np
import pytest

from motionkit.paths import raw_mocap_dir
from motionkit.retarget.pipeline import load_keypoints
from motionkit.retarget.targets import RobotGeometry, build_targets, human_knee_flexion, prepare_human
from motionkit.robot import RobotSpec
from motionkit.style import style_summary


@pytest.fixture(scope="module")
def g1_walk():
    spec = RobotSpec.load("g1")
    kp, _ = load_keypoints(raw_mocap_dir() / "sfu/0005_Walking001.bvh", None)
    h = prepare_human(kp)
    return spec, h, build_targets(h, spec, RobotGeometry.measure(spec), 30.0)


def test_knee_reference_is_the_human_flexion_within_limits(g1_walk):
    spec, h, tg = g1_walk
    assert spec.ik.knee_weight > 0
    assert set(tg.joint_ref) == {"left_knee_joint", "right_knee_joint"}
    m = spec.ik_model
    lo, hi = m.jnt_range[m.joint("left_knee_joint").id]
    ref = tg.joint_ref["left_knee_joint"]
    assert ref.shape == (tg.num_frames,)
    assert ref.min() >= lo and ref.max() <= hi
    human = human_knee_flexion(h, "left")
    # a walk's knee bends 0-1.3 rad; the reference follows it (same range within resampling)
    assert abs(np.ptp(ref) - np.ptp(np.clip(human, lo, hi))) < 0.05
    assert 0.8 < ref.max() < 1.6


def test_knee_weight_zero_gives_no_reference(g1_walk):
    spec, h, _ = g1_walk
    off = dataclasses.replace(spec, ik=dataclasses.replace(spec.ik, knee_weight=0.0))
    assert build_targets(h, off, RobotGeometry.measure(off), 30.0).joint_ref == {}


def test_knee_range_compares_with_the_limit_clipped_human():
    # robot knee saturates at 2.09 rad; the human bends to 2.4: the reachable human range is 2.09
    style = {"swing_clearance": {}, "swing_lift": {}, "torso_pitch": {"robot": 0.0, "human": 0.0},
             "knee_flexion": {"left": {"robot": {"min": 0.0, "max": 2.09, "range": 2.09},
                                       "human": {"min": 0.0, "max": 2.4, "range": 2.4},
                                       "human_in_limits": {"min": 0.0, "max": 2.09, "range": 2.09,
                                                           "limits": [0.0, 2.09]}}}}
    assert style_summary(style)["knee_range_diff"] == pytest.approx(0.0)
    del style["knee_flexion"]["left"]["human_in_limits"]  # an old report: the unclipped range
    assert style_summary(style)["knee_range_diff"] == pytest.approx(-0.31)

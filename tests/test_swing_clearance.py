"""Swing-foot orientation weight within the leg's reach ([ik] swing_orientation_factor_in_reach).

With the swing orientation weight at 0.05 of the stance weight Digit's swing foot did not pitch with the
human's (toe down after lift-off), while its target's centre is lifted for that pitch: the flatter foot rode
the lift, clearance 1.28-1.42 of the scaled human's on the Bandai normal and elderly walks.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest


def test_swing_orientation_factor_falls_where_the_target_is_folded_to_reach():
    from motionkit.retarget.targets import REACH_BLEND, _weight_scales
    from motionkit.robot import RobotSpec

    spec = RobotSpec.load("digit")
    lo, hi = spec.ik.swing_orientation_factor, spec.ik.swing_orientation_factor_in_reach
    assert hi is not None and hi > lo
    contact = np.array([[True, True], [False, True], [False, True], [False, True]])
    fold = {"left_foot": np.array([0.0, 0.0, REACH_BLEND, 0.2])}
    o, _ = _weight_scales(spec, contact, fold)
    assert o["left_foot"][0] == 1.0 and np.all(o["right_foot"] == 1.0)
    assert o["left_foot"][1] == pytest.approx(hi)
    assert o["left_foot"][2] == pytest.approx(lo + (hi - lo) / np.e)
    assert o["left_foot"][3] == pytest.approx(lo, abs=1e-9)
    # without the key the factor is swing_orientation_factor throughout (G1, BHL, Cassie)
    plain = SimpleNamespace(ik=dataclasses.replace(spec.ik, swing_orientation_factor_in_reach=None))
    o, _ = _weight_scales(plain, contact, fold)
    assert np.allclose(o["left_foot"][1:], lo)


def test_digit_swing_clearance_on_a_walk():
    """Digit on the Bandai normal walk 001: swing clearance 1.28 of the scaled human's before, now within
    20 % (1.02), at no cost in foot target error (5.1 -> 5.0 mm)."""
    from motionkit.manifest import Manifest
    from motionkit.paths import raw_mocap_dir
    from motionkit.quality import evaluate_clip
    from motionkit.retarget.pipeline import retarget_clip
    from motionkit.robot import RobotSpec
    from motionkit.style import load_source, style_summary

    e = next(c for c in Manifest.load(None).clips if c.name == "bandai_walk_normal_001")
    spec = RobotSpec.load("digit")
    clip, _ = retarget_clip(raw_mocap_dir() / e.file, spec, skeleton=e.skeleton, clip_name=e.name, skill=e.skill)
    rep = evaluate_clip(clip, spec, source=load_source(clip))
    assert rep.passed, rep.reasons
    assert 0.8 <= style_summary(rep.style)["clearance_ratio"] <= 1.2
    feet = [v for k, v in rep.ik_residual_mean.items() if k.endswith("_foot")]
    assert np.mean(feet) < 0.006

"""The refine pass's pull to the smoothed first pass ([ik] refine_weight) on Digit.

At the default weight (5 a joint) Digit's second pass held its feet at the low-passed first pass, which lags a
run's fast swing: mean foot target error 19.9 mm on the Bandai normal run 004 (10.65 mm over the 15 shipped
clips). At 3 the feet meet their targets closer (16.9 mm; 9.88 over the 15 clips) with no jerk spike; 2.5
gave jerk spikes on two walks (docs/quality.md, "Digit's foot target error").
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest


@pytest.fixture(scope="module")
def run_clips():
    from motionkit.manifest import Manifest
    from motionkit.paths import raw_mocap_dir
    from motionkit.retarget.pipeline import retarget_clip
    from motionkit.robot import RobotSpec

    e = next(c for c in Manifest.load(None).clips if c.name == "bandai_run_normal_004")
    spec = RobotSpec.load("digit")
    old = dataclasses.replace(spec, ik=dataclasses.replace(spec.ik, refine_weight=5.0))
    out = {}
    for label, s in (("digit", spec), ("default", old)):
        clip, _ = retarget_clip(raw_mocap_dir() / e.file, s, skeleton=e.skeleton, clip_name=e.name, skill=e.skill)
        out[label] = clip
    return spec, out


def _foot_error(clip) -> float:
    k = [clip.target_names.index(n) for n in ("left_foot", "right_foot")]
    return float(clip.ik_residual[:, k].mean())


def test_digit_run_feet_closer_to_their_targets(run_clips):
    from motionkit.quality import evaluate_clip

    spec, clips = run_clips
    assert _foot_error(clips["default"]) > 0.0185  # 19.9 mm at refine_weight 5
    assert _foot_error(clips["digit"]) < 0.0180  # 16.9 mm at 3
    rep = evaluate_clip(clips["digit"], spec)
    assert rep.passed, rep.reasons
    assert not rep.jerk_spike_frames
    # the pelvis is not paid for it: it follows its target closer too (40.6 -> 39.2 mm)
    p = clips["digit"].target_names.index("pelvis")
    assert clips["digit"].ik_residual[:, p].mean() < clips["default"].ik_residual[:, p].mean()
    assert np.all(np.isfinite(clips["digit"].qpos))

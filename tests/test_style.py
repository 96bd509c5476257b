"""Style fidelity figures (motionkit.style) on shipped clips: the robot keeps the human's swing
clearance, trunk line and knee range (issue 13 item 4), and the figures can tell when it does not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from motionkit.paths import raw_mocap_dir
from motionkit.quality import evaluate_clip
from motionkit.retarget.pipeline import retarget_clip
from motionkit.robot import RobotSpec
from motionkit.style import load_source, style_figures, style_summary

SFU = raw_mocap_dir() / "sfu" / "0005_Walking001.bvh"
WALK = raw_mocap_dir() / "bandai" / "dataset-2_walk_normal_001.bvh"


@pytest.fixture(scope="module")
def clips():
    cache = {}

    def get(robot, bvh):
        if (robot, bvh) not in cache:
            spec = RobotSpec.load(robot)
            clip, _ = retarget_clip(bvh, spec)
            cache[(robot, bvh)] = (spec, clip, load_source(clip))
        return cache[(robot, bvh)]

    return get


@pytest.mark.parametrize("bvh", [SFU, WALK], ids=["sfu_walk", "bandai_walk"])
def test_g1_keeps_the_human_style(clips, bvh):
    spec, clip, src = clips("g1", bvh)
    sm = style_summary(style_figures(clip, spec, src))
    assert 0.8 <= sm["clearance_ratio"] <= 1.2, sm  # within 20 % of the scaled human's
    assert abs(math.degrees(sm["torso_pitch_diff"])) < 2.0, sm  # within 2 degrees of the trunk line
    assert abs(math.degrees(sm["knee_range_diff"])) < 10.0, sm


@pytest.mark.parametrize("robot", ["bhl", "cassie"])
@pytest.mark.parametrize("bvh", [SFU, WALK], ids=["sfu_walk", "bandai_walk"])
def test_swing_clearance_within_20_percent(clips, robot, bvh):
    spec, clip, src = clips(robot, bvh)
    sm = style_summary(style_figures(clip, spec, src))
    assert 0.8 <= sm["clearance_ratio"] <= 1.2, sm


@pytest.mark.parametrize("robot", ["bhl", "cassie", "digit"])
def test_rigid_trunk_robots_follow_the_trunk_line(clips, robot):
    spec, clip, src = clips(robot, SFU)
    sm = style_summary(style_figures(clip, spec, src))
    assert abs(math.degrees(sm["torso_pitch_diff"])) < 2.0, sm


def test_figures_see_a_lost_style(clips):
    """A robot clip whose swing feet are lowered and whose torso is tilted reads as such."""
    spec, clip, src = clips("g1", SFU)
    base = style_figures(clip, spec, src)
    flat = style_figures(clip, spec, src, sole_z=np.asarray(clip.foot_height) * 0.5)
    for side in ("left", "right"):
        assert flat["swing_clearance"][side]["robot"] == pytest.approx(0.5 * base["swing_clearance"][side]["robot"])
    assert style_summary(flat)["clearance_ratio"] < 0.6
    tilted = src.__class__(contact=src.contact, sole_height=src.sole_height, trunk_pitch=src.trunk_pitch + 0.1,
                           knee_flexion=src.knee_flexion)
    assert style_summary(style_figures(clip, spec, tilted))["torso_pitch_diff"] == pytest.approx(
        style_summary(base)["torso_pitch_diff"] - 0.1)


def test_validate_reports_the_figures(clips):
    spec, clip, src = clips("g1", SFU)
    rep = evaluate_clip(clip, spec, source=src)
    d = rep.to_dict()
    assert set(d["style"]) == {"swing_clearance", "swing_lift", "torso_pitch", "knee_flexion"}
    assert d["style"]["knee_flexion"]["left"]["human"]["range"] > 0.8  # a walking knee bends > 45 deg
    assert evaluate_clip(clip, spec).style == {}  # without a source: no figures


def test_a_users_skeleton_map_is_found_again_for_the_style_figures(tmp_path):
    """A clip retargeted with --skeleton FILE.toml (a map outside motionkit/skeletons) records the file's path,
    so validate's style figures (and view's source skeleton) read the source through the same map; a
    built-in map is recorded by name."""
    import shutil

    from motionkit.paths import PROJECT_ROOT

    user_map = tmp_path / "maps" / "bandai_acme.toml"
    user_map.parent.mkdir()
    shutil.copy(PROJECT_ROOT / "benchmarks" / "heldout" / "bandai_acme.toml", user_map)
    spec = RobotSpec.load("bhl")
    bvh = raw_mocap_dir() / "bandai" / "dataset-2_walk_normal_001.bvh"
    clip, _ = retarget_clip(bvh, spec, skeleton=str(user_map), frames=(0, 120))
    assert clip.skeleton == str(user_map.resolve())
    source = load_source(clip)
    assert source is not None and source.knee_flexion.shape == (clip.num_frames, 2)
    summary = style_summary(style_figures(clip, spec, source))
    assert summary["clearance_ratio"] is not None and summary["knee_range_diff"] is not None
    built_in, _ = retarget_clip(bvh, spec, skeleton="bandai", frames=(0, 120))
    assert built_in.skeleton == "bandai"

"""Degenerate clips fail `motionkit validate`: too short (1 or 2 source frames), or a locomotion
clip that does not move (a "statue": the first SFU frame held for the whole clip)."""

from __future__ import annotations

from pathlib import Path

import pytest

from motionkit.paths import raw_mocap_dir
from motionkit.quality import Thresholds, compared, evaluate_clip
from motionkit.retarget.pipeline import retarget_clip
from motionkit.robot import RobotSpec

SFU = raw_mocap_dir() / "sfu" / "0005_Walking001.bvh"


def _sfu_variant(tmp: Path, name: str, pick) -> Path:
    """The SFU walk with its MOTION frames replaced by ``pick(frames)``."""
    lines = SFU.read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if line.strip().startswith("Frame Time"))
    frames = [line for line in lines[i + 1:] if line.strip()]
    motion = pick(frames)
    path = tmp / f"{name}.bvh"
    path.write_text("\n".join(lines[: i - 1] + [f"Frames: {len(motion)}", lines[i]] + motion) + "\n")
    return path


@pytest.fixture(scope="module")
def g1():
    return RobotSpec.load("g1")


@pytest.mark.parametrize("n_frames", [1, 2])
def test_one_and_two_frame_clips_fail_on_duration(tmp_path, g1, n_frames):
    bvh = _sfu_variant(tmp_path, f"f{n_frames}", lambda f: f[:n_frames])
    clip, _ = retarget_clip(bvh, g1, skeleton="sfu", skill="walk")
    rep = evaluate_clip(clip, g1)
    assert not rep.passed
    assert rep.checks["duration"] is False
    assert any("clip.min_duration" in r for r in rep.reasons)


def test_statue_fails_as_locomotion_but_not_as_a_pose(tmp_path, g1):
    bvh = _sfu_variant(tmp_path, "statue", lambda f: [f[0]] * len(f))
    clip, _ = retarget_clip(bvh, g1, skeleton="sfu", skill="walk")
    rep = evaluate_clip(clip, g1)
    assert rep.checks["duration"] is True  # 2.25 s long: only the motion check catches it
    assert rep.checks["motion"] is False and not rep.passed
    assert rep.root_travel < 0.01
    # The same clip labelled as a non-locomotion skill is not held to travel anywhere.
    clip.skill = "stand"
    assert evaluate_clip(clip, g1).checks["motion"] is True


def test_real_walk_passes_both(g1):
    clip, _ = retarget_clip(SFU, g1, skill="walk")
    rep = evaluate_clip(clip, g1)
    thr = Thresholds.default()
    assert rep.checks["duration"] and rep.checks["motion"]
    assert rep.root_travel / clip.duration > 5 * thr.locomotion_min_speed  # the 2.25 s walk covers about 2.5 m
    assert clip.duration > 2 * thr.clip_min_duration


def test_unlabelled_clips_count_as_locomotion():
    assert "" in Thresholds.default().locomotion_skills


def test_comparisons_print_enough_digits():
    assert compared(0.10004, 0.1, 3) == ("0.10004", "0.10000")
    assert compared(0.1049, 0.1, 3) == ("0.105", "0.100")
    assert compared(20.04, 5.0, 1) == ("20.0", "5.0")


def test_self_collision_reason_names_the_pair():
    """The reason keeps the colliding bodies' names next to the compared numbers."""
    import numpy as np

    from motionkit.quality import Thresholds, evaluate_clip
    from test_quality import both_contact, clean_qpos, make_clip, spec_of

    spec = spec_of("bhl")
    q = clean_qpos(spec)
    m = spec.ik_model
    for j, v in (("LL_HR", -0.6), ("LR_HR", 0.5)):  # both hips rotated in: the housings collide
        q[:, m.jnt_qposadr[m.joint(j).id]] = v
    rep = evaluate_clip(make_clip(spec, q, both_contact()), spec, Thresholds.default())
    reason = next(r for r in rep.reasons if r.startswith("self-collision"))
    assert "worst pair ll_haa / lr_haa" in reason, reason
    assert np.isfinite(rep.self_collision_max_depth) and rep.self_collision_max_depth > 0.005

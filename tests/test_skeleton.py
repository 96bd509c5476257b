"""Skeleton maps: loading, validation, detection, keypoint extraction."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from motionkit import skeleton as sk
from motionkit.bvh import read_bvh, read_bvh_joint_names
from motionkit.errors import BVHError, ConfigError, MotionkitError
from motionkit.paths import raw_mocap_dir, skeletons_dir
from motionkit.rotations import euler_to_matrix
from motionkit.skeleton import (
    KEYPOINTS,
    REQUIRED_KEYPOINTS,
    Keypoints,
    SkeletonMap,
    extract_keypoints,
    load_motion,
)

SFU = raw_mocap_dir() / "sfu" / "0005_Walking001.bvh"
BANDAI = raw_mocap_dir() / "bandai" / "dataset-2_walk_normal_001.bvh"
BANDAI_RUN = raw_mocap_dir() / "bandai" / "dataset-2_run_normal_001.bvh"

# A tiny Y-up skeleton: root at the origin, joint "a" 1 unit up, End Site 2 units along a's x.
TINY = """HIERARCHY
ROOT root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
  JOINT a
  {
    OFFSET 0 1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 2 0 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
0 0 0 0 0 0 0 0 0
0 0 0 0 0 0 90 0 0
"""


def write_map(directory: Path, name: str, body: str) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    p = directory / f"{name}.toml"
    p.write_text(body)
    return p


def tiny_map(name: str = "tiny", extra: str = "", keypoints: dict[str, str] | None = None) -> str:
    kps = {k: "root" for k in REQUIRED_KEYPOINTS}
    kps.update(keypoints or {})
    lines = "\n".join(f'{k} = "{v}"' for k, v in kps.items())
    return f'name = "{name}"\nunit = "m"\nup = "y"\ndetect = ["root", "a"]\n{extra}\n[keypoints]\n{lines}\n'


# --------------------------------------------------------------------------- loading


def test_keypoint_constants():
    assert len(KEYPOINTS) == 19 and KEYPOINTS[0] == "pelvis"
    assert "neck" in KEYPOINTS and "neck" not in REQUIRED_KEYPOINTS
    assert len(REQUIRED_KEYPOINTS) == 18


def test_shipped_maps_load():
    assert {"sfu", "bandai"} <= set(SkeletonMap.available())
    assert sk.available() == SkeletonMap.available()
    sfu = SkeletonMap.load("sfu")
    assert sfu.name == "sfu" and sfu.unit == "inch" and sfu.scale == 0.0254 and sfu.up == "y"
    assert sfu.keypoints["left_shoulder"] == "LeftArm"  # the shoulder joint, not the clavicle
    assert sfu.path == skeletons_dir() / "sfu.toml"
    bandai = sk.load("bandai")
    assert bandai.scale == 0.01 and bandai.up == "y"
    assert bandai.keypoints["left_shoulder"] == "UpperArm_L"
    assert bandai.keypoints["left_knee"] == "LowerLeg_L"
    # by path
    assert SkeletonMap.load(skeletons_dir() / "sfu.toml").keypoints == sfu.keypoints
    assert SkeletonMap.load(str(skeletons_dir() / "bandai.toml")).name == "bandai"


def test_unknown_map_name():
    with pytest.raises(ConfigError, match=r"unknown skeleton 'nope' \(known: .*bandai.*sfu"):
        SkeletonMap.load("nope")
    with pytest.raises(ConfigError, match="not found"):
        SkeletonMap.load("/nonexistent/x.toml")


BAD_MAPS = {
    # id: (map text, substring of the message, line or None)
    "unknown_top_key": (tiny_map(extra='colour = "red"'), "unknown key colour (known: ", 5),
    "unknown_keypoint": (tiny_map(keypoints={"left_ear": "a"}), "unknown keypoint 'left_ear'", None),
    "missing_required": (tiny_map().replace('left_wrist = "root"\n', ""), "lacks required keypoints: left_wrist", None),
    "bad_unit": (tiny_map().replace('unit = "m"', 'unit = "furlong"'), "unknown unit 'furlong'", 2),
    "negative_unit": (tiny_map().replace('unit = "m"', "unit = -1.0"), "'unit' must be", 2),
    "missing_unit": (tiny_map().replace('unit = "m"\n', ""), "missing key unit", None),
    "bad_up": (tiny_map().replace('up = "y"', 'up = "x"'), "up: expected one of y, z, got 'x'", 3),
    "bad_detect": (tiny_map().replace('detect = ["root", "a"]', "detect = []"), "'detect' must be", 4),
    "name_mismatch": (tiny_map(name="other"), "does not match the file name", 1),
    "bad_offset": (tiny_map(extra="[offsets]\npelvis = [1, 2]"), "offsets.pelvis: expected 3 values, got [1, 2]", 6),
    "offset_not_keypoint": (tiny_map(extra="[offsets]\nneck = [1, 2, 3]"), "[offsets] names 'neck'", None),
    "bad_rest_rotation": (tiny_map(extra='[rest_rotation]\na = "x"'), "rest_rotation.a: expected a list, got 'x'", 6),
    "invalid_toml": ('name = "tiny"\nunit = \n', "invalid TOML", 2),
}


@pytest.mark.parametrize("case", sorted(BAD_MAPS))
def test_bad_maps(tmp_path, case):
    text, substring, line = BAD_MAPS[case]
    p = write_map(tmp_path, "tiny", text)
    with pytest.raises(ConfigError) as e:
        SkeletonMap.load(p)
    msg = str(e.value)
    assert str(p) in msg and substring in msg, msg
    if line is not None:
        assert e.value.line == line, msg


def test_numeric_unit_and_optional_neck(tmp_path):
    p = write_map(tmp_path, "tiny", tiny_map().replace('unit = "m"', "unit = 0.5"))
    m = SkeletonMap.load(p)
    assert m.scale == 0.5 and "neck" not in m.keypoints


# --------------------------------------------------------------------------- detection


def test_detect_shipped():
    assert SkeletonMap.detect(read_bvh_joint_names(SFU), SFU).name == "sfu"
    assert sk.detect(read_bvh_joint_names(BANDAI), BANDAI).name == "bandai"


def test_detect_unknown():
    with pytest.raises(MotionkitError) as e:
        SkeletonMap.detect(["pelvis", "thigh"], "x.bvh")
    assert str(e.value).startswith("x.bvh: unknown skeleton; pass --skeleton NAME (known: ")
    assert "bandai" in str(e.value) and "sfu" in str(e.value)


def test_detect_ambiguous_and_search_dir(tmp_path):
    d = tmp_path / "maps"
    d.mkdir()
    shutil.copy(skeletons_dir() / "sfu.toml", d / "sfu.toml")
    text = (skeletons_dir() / "sfu.toml").read_text().replace('name = "sfu"', 'name = "sfu2"')
    (d / "sfu2.toml").write_text(text)
    assert SkeletonMap.available(d) == ["sfu", "sfu2"]
    names = read_bvh_joint_names(SFU)
    with pytest.raises(MotionkitError, match=r"ambiguous skeleton: matches sfu, sfu2; pass --skeleton"):
        SkeletonMap.detect(names, SFU, search_dir=d)
    # Bandai is not in this directory.
    with pytest.raises(MotionkitError, match=r"unknown skeleton; pass --skeleton NAME \(known: sfu, sfu2\)"):
        sk.detect(read_bvh_joint_names(BANDAI), BANDAI, search_dir=d)
    assert SkeletonMap.load("sfu2", search_dir=d).name == "sfu2"
    motion, skel = load_motion(SFU, "sfu2", search_dir=d)
    assert skel.name == "sfu2" and motion.num_frames == 270
    assert SkeletonMap.available(tmp_path / "missing") == []


def test_missing_joint_is_config_error(tmp_path):
    text = (skeletons_dir() / "sfu.toml").read_text().replace('"LeftToeBase"', '"LeftToe"')
    p = write_map(tmp_path, "sfu", text)
    with pytest.raises(ConfigError) as e:
        load_motion(SFU, p)
    msg = str(e.value)
    assert str(p) in msg and "'LeftToe'" in msg and "left_toe" in msg and SFU.name in msg
    assert e.value.line is not None and "LeftToe" in text.splitlines()[e.value.line - 1]


def test_wrong_unit_in_map_names_the_map(tmp_path):
    text = (skeletons_dir() / "sfu.toml").read_text().replace('unit = "inch"', 'unit = "cm"')
    p = write_map(tmp_path, "sfu", text)
    with pytest.raises(BVHError) as e:
        load_motion(SFU, p)
    msg = str(e.value)
    assert "implausible body height 0.62 m with scale 0.01 m/unit" in msg and str(p) in msg


# --------------------------------------------------------------------------- keypoints


@pytest.fixture(scope="module")
def sfu_kp() -> Keypoints:
    motion, skel = load_motion(SFU)
    assert skel.name == "sfu"
    return extract_keypoints(motion, skel)


@pytest.fixture(scope="module")
def bandai_kp() -> Keypoints:
    motion, skel = load_motion(BANDAI)
    assert skel.name == "bandai"
    return extract_keypoints(motion, skel)


def _d(kp: Keypoints, a: str, b: str) -> np.ndarray:
    return np.linalg.norm(kp.get(a) - kp.get(b), axis=-1)


def test_keypoint_shapes(sfu_kp, bandai_kp):
    assert sfu_kp.names == list(KEYPOINTS)
    assert sfu_kp.pos.shape == (270, 19, 3) and sfu_kp.rot.shape == (270, 19, 3, 3)
    assert sfu_kp.fps == pytest.approx(120.0, abs=0.01) and sfu_kp.skeleton == "sfu" and sfu_kp.source == SFU
    assert bandai_kp.pos.shape == (273, 19, 3) and bandai_kp.skeleton == "bandai"
    assert sfu_kp.get("left_knee").shape == (270, 3)
    assert "neck" in sfu_kp
    with pytest.raises(KeyError):
        sfu_kp.get("tail")


def test_keypoints_match_joints():
    motion = read_bvh(SFU, scale=0.0254)
    kp = extract_keypoints(motion, SkeletonMap.load("sfu"))
    np.testing.assert_array_equal(kp.get("left_knee"), motion.positions[:, motion.index("LeftLeg")])
    np.testing.assert_array_equal(kp.get("left_shoulder"), motion.positions[:, motion.index("LeftArm")])


@pytest.mark.parametrize("which", ["sfu", "bandai"])
def test_plausible_distances(which, sfu_kp, bandai_kp):
    kp = sfu_kp if which == "sfu" else bandai_kp
    thigh = _d(kp, "left_hip", "left_knee")
    assert thigh.mean() == pytest.approx(0.40 if which == "sfu" else 0.39, abs=0.01)
    assert thigh.std() < 1e-3  # a rigid bone
    assert 0.35 < _d(kp, "right_knee", "right_ankle").mean() < 0.45
    assert 0.1 < _d(kp, "left_hip", "right_hip").mean() < 0.25
    assert 0.15 < _d(kp, "left_shoulder", "right_shoulder").mean() < 0.4
    assert 0.2 < _d(kp, "left_shoulder", "left_elbow").mean() < 0.32
    spine = _d(kp, "pelvis", "spine").mean()
    assert 0.12 < spine < 0.2  # SFU's via the map offset (its Spine joint sits on Hips)
    z = kp.pos[..., 2]
    assert (z[:, kp.index("head")] > z[:, kp.index("chest")]).all()
    assert (z[:, kp.index("chest")] > z[:, kp.index("spine")]).all()
    assert (z[:, kp.index("spine")] > z[:, kp.index("pelvis")]).all()
    feet = [kp.index(n) for n in ("left_toe", "right_toe", "left_ankle", "right_ankle")]
    lowest = z[:, feet].min()
    assert 0.0 < lowest < 0.06
    assert 0.78 < (z[:, kp.index("pelvis")] - lowest).mean() < 0.95


def test_left_is_left(sfu_kp, bandai_kp):
    """left_* lies on the body's left: (left - right) . (up x forward) > 0, forward from the toes."""
    for kp in (sfu_kp, bandai_kp):
        fwd = (kp.get("left_toe") - kp.get("left_ankle") + kp.get("right_toe") - kp.get("right_ankle"))[:, :2]
        lr = (kp.get("left_hip") - kp.get("right_hip"))[:, :2]
        left_dir = np.stack([-fwd[:, 1], fwd[:, 0]], axis=-1)  # z x forward
        assert (np.sum(lr * left_dir, axis=-1) > 0).mean() > 0.95


def test_offsets_and_rest_rotation_on_tiny_skeleton(tmp_path):
    bvh = tmp_path / "tiny.bvh"
    bvh.write_text(TINY)
    extra = "[offsets]\nleft_toe = [0, 0, 4]\n\n[rest_rotation]\na = [90, 0, 0]\n"
    p = write_map(tmp_path, "tiny", tiny_map(extra=extra, keypoints={"left_toe": "a", "head": "a_end"}))
    skel = SkeletonMap.load(p)
    assert skel.offsets == {"left_toe": (0.0, 0.0, 4.0)} and skel.rest_rotation == {"a": (90.0, 0.0, 0.0)}
    motion = read_bvh(bvh, scale=1.0, up="y", check_height=False)
    kp = extract_keypoints(motion, skel)
    # Frame 0 (file axes): a at (0,1,0), End Site at (2,1,0), toe point a + (0,0,4) = (0,1,4).
    # Frame 1: a has Zrotation 90, so its local +z stays +z: toe (0,1,4); End Site a + Rz90 (2,0,0) = (0,3,0).
    # World = (file z, file x, file y).
    np.testing.assert_allclose(kp.get("left_toe"), [[4, 0, 1], [4, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(kp.get("head"), [[0, 2, 1], [0, 0, 3]], atol=1e-12)
    np.testing.assert_allclose(kp.get("pelvis"), 0.0, atol=1e-12)
    # rest_rotation: the keypoint frame is the joint frame times Rx(90) in the joint's file axes.
    C = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    fix = C @ euler_to_matrix(np.deg2rad(np.array([90.0, 0, 0])), "XYZ") @ C.T
    i = kp.index("left_toe")
    np.testing.assert_allclose(kp.rot[:, i], motion.rotations[:, motion.index("a")] @ fix, atol=1e-12)
    np.testing.assert_allclose(kp.rot[:, kp.index("pelvis")], motion.rotations[:, 0], atol=1e-12)
    # unit scale applies to offsets too
    motion2 = read_bvh(bvh, scale=0.5, up="y", check_height=False)
    np.testing.assert_allclose(extract_keypoints(motion2, skel).get("left_toe"), [[2, 0, 0.5]] * 2, atol=1e-12)


def test_rest_rotation_joint_must_exist(tmp_path):
    bvh = tmp_path / "tiny.bvh"
    bvh.write_text(TINY)
    p = write_map(tmp_path, "tiny", tiny_map(extra="[rest_rotation]\nzz = [0, 0, 90]\n"))
    with pytest.raises(ConfigError, match=r"\[rest_rotation\] names joint 'zz'"):
        load_motion(bvh, p, check_height=False)


def test_load_motion_detects_and_reads_run():
    motion, skel = load_motion(BANDAI_RUN)
    assert skel.name == "bandai" and motion.num_frames == 68 and motion.scale == 0.01


@pytest.mark.parametrize("which", ["sfu", "bandai"])
def test_pelvis_frame_is_canonical(which, sfu_kp, bandai_kp):
    """Both shipped maps give a pelvis frame with x forward (walking direction), y left, z up."""
    kp = sfu_kp if which == "sfu" else bandai_kp
    R = kp.rot[:, kp.index("pelvis")]
    assert (R[:, 2, 2] > 0.95).all()  # local z is up
    n = int(kp.fps)  # walking direction: pelvis displacement over 1 s (the SFU walk curves)
    walk = kp.get("pelvis")[n:] - kp.get("pelvis")[:-n]
    walk[:, 2] = 0
    walk /= np.linalg.norm(walk, axis=-1, keepdims=True)
    cos = np.sum(R[: len(walk), :, 0] * walk, axis=-1)
    assert cos.mean() > 0.95 and cos.min() > 0.8  # local x is the walking direction
    left = kp.get("left_hip") - kp.get("right_hip")
    assert np.mean(np.sum(R[:, :, 1] * left, axis=-1) > 0) > 0.99  # local y points left


@pytest.mark.parametrize("which", ["sfu", "bandai"])
def test_keypoint_report(which, sfu_kp, bandai_kp):
    r = sk.keypoint_report(sfu_kp if which == "sfu" else bandai_kp)
    assert 0.35 < r["thigh"] < 0.45 and 0.35 < r["shin"] < 0.45
    assert 0.2 < r["upper_arm"] < 0.32 and 0.18 < r["forearm"] < 0.28
    assert 0.0 < r["lowest_foot_z"] < 0.06 and 0.78 < r["pelvis_above_floor"] < 0.95
    assert r["left_is_left"] > 0.95

"""BVH reader: hand-computed FK on a synthetic file, the shipped SFU/Bandai clips, malformed input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from motionkit.bvh import (
    Y_UP_TO_Z_UP,
    Motion,
    body_height,
    check_body_height,
    forward_kinematics,
    read_bvh,
    read_bvh_joint_names,
)
from motionkit.errors import BVHError
from motionkit.paths import raw_mocap_dir
from motionkit.rotations import quat_to_matrix

SFU = raw_mocap_dir() / "sfu" / "0005_Walking001.bvh"
BANDAI_DIR = raw_mocap_dir() / "bandai"
# Frame counts as stated in (and checked against) the shipped files.
BANDAI_FRAMES = {
    "dataset-2_run_feminine_001.bvh": 99,
    "dataset-2_run_normal_001.bvh": 68,
    "dataset-2_run_normal_002.bvh": 70,
    "dataset-2_run_normal_003.bvh": 75,
    "dataset-2_run_normal_004.bvh": 75,
    "dataset-2_walk_active_001.bvh": 207,
    "dataset-2_walk_elderly_001.bvh": 414,
    "dataset-2_walk_exhausted_001.bvh": 289,
    "dataset-2_walk_feminine_001.bvh": 250,
    "dataset-2_walk_feminine_002.bvh": 255,
    "dataset-2_walk_feminine_003.bvh": 265,
    "dataset-2_walk_normal_001.bvh": 273,
    "dataset-2_walk_normal_002.bvh": 265,
    "dataset-2_walk_normal_003.bvh": 280,
}

# --------------------------------------------------------------------------- synthetic file
#
# Line numbers matter for the error tests: SYNTH[i] is line i + 1.
#   root: 6 channels, rotation order ZXY (as Bandai)
#   a:    child of root, offset (0,1,0), rotations XYZ (as SFU)
#   b:    child of a, offset (2,0,0), rotations YXZ (mixed order), End Site (0,0,3)
#   c:    child of root, offset (1,0,0), position channels only (they replace the offset)
SYNTH = [
    "HIERARCHY",  # 1
    "ROOT root",  # 2
    "{",  # 3
    "  OFFSET 0 0 0",  # 4
    "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",  # 5
    "  JOINT a",  # 6
    "  {",  # 7
    "    OFFSET 0 1 0",  # 8
    "    CHANNELS 3 Xrotation Yrotation Zrotation",  # 9
    "    JOINT b",  # 10
    "    {",  # 11
    "      OFFSET 2 0 0",  # 12
    "      CHANNELS 3 Yrotation Xrotation Zrotation",  # 13
    "      End Site",  # 14
    "      {",  # 15
    "        OFFSET 0 0 3",  # 16
    "      }",  # 17
    "    }",  # 18
    "  }",  # 19
    "  JOINT c",  # 20
    "  {",  # 21
    "    OFFSET 1 0 0",  # 22
    "    CHANNELS 3 Xposition Yposition Zposition",  # 23
    "  }",  # 24
    "}",  # 25
    "MOTION",  # 26
    "Frames: 4",  # 27
    "Frame Time: 0.04",  # 28
    #   root: px py pz  Z  X  Y | a: X Y Z | b: Y  X  Z | c: px py pz
    "10 20 30 0 0 0  0 0 0  0 0 0  0 0 5",  # 29 frame 0: translation only
    "0 0 0 90 0 0  90 0 0  90 0 0  1 0 0",  # 30 frame 1: root Rz90, a Rx90, b Ry90
    "0 0 0 0 0 0  0 0 0  90 90 0  1 0 0",  # 31 frame 2: b = Ry90 @ Rx90 (order matters)
    "0 0 0 90 90 0  0 0 0  0 0 0  0 0 0",  # 32 frame 3: root = Rz90 @ Rx90 (order matters)
]
NAMES = ["root", "a", "b", "b_end", "c"]

# Global positions in FILE axes and units, worked out by hand:
#   f0: root (10,20,30); a = root+(0,1,0); b = a+(2,0,0); end = b+(0,0,3); c = root+(0,0,5)
#   f1: Rz90 maps x->y, y->-x.  a = Rz90 (0,1,0) = (-1,0,0)
#       R_a = Rz90 Rx90: b = a + Rz90 Rx90 (2,0,0) = a + (0,2,0) = (-1,2,0)
#       R_b = Rz90 Rx90 Ry90: Ry90 (0,0,3) = (3,0,0) -> Rx90 -> (3,0,0) -> Rz90 -> (0,3,0); end = (-1,5,0)
#       c = Rz90 (1,0,0) = (0,1,0)
#   f2: b local = Ry90 Rx90: Rx90 (0,0,3) = (0,-3,0), Ry90 keeps it; end = (2,1,0)+(0,-3,0)
#       (the other order would give (2,1,0)+(3,0,0))
#   f3: root = Rz90 Rx90: a = Rz90 Rx90 (0,1,0) = Rz90 (0,0,1) = (0,0,1)
#       b = a + Rz90 Rx90 (2,0,0) = (0,0,1)+(0,2,0); end = b + Rz90 Rx90 (0,0,3) = b + Rz90 (0,-3,0) = b + (3,0,0)
#       c: position channels (0,0,0) replace the offset -> at the root
EXPECTED_FILE = np.array(
    [
        [[10, 20, 30], [10, 21, 30], [12, 21, 30], [12, 21, 33], [10, 20, 35]],
        [[0, 0, 0], [-1, 0, 0], [-1, 2, 0], [-1, 5, 0], [0, 1, 0]],
        [[0, 0, 0], [0, 1, 0], [2, 1, 0], [2, -2, 0], [1, 0, 0]],
        [[0, 0, 0], [0, 0, 1], [0, 2, 1], [3, 2, 1], [0, 0, 0]],
    ],
    dtype=float,
)
RZ90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
RX90 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
RY90 = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])


def write(tmp_path: Path, lines: list[str] | str, name: str = "synth.bvh", newline: str = "\n") -> Path:
    p = tmp_path / name
    text = lines if isinstance(lines, str) else newline.join(lines) + newline
    p.write_bytes(text.encode())
    return p


def read_synth(path: Path, **kw) -> Motion:
    kw.setdefault("check_height", False)
    kw.setdefault("check_motion", False)  # hand-made frames jump far between frames (FK checks, not a motion)
    return read_bvh(path, **kw)


# --------------------------------------------------------------------------- FK by hand


def test_forward_kinematics_hand_made_channels():
    # Two joints: root rotated 90 deg about Z, child 1 unit along x ends up along y.
    pos, rot = forward_kinematics([-1, 0], np.array([[0.0, 0, 0], [1, 0, 0]]), [["Zrotation"], []], np.array([[90.0]]))
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(rot[0, 1], RZ90, atol=1e-12)
    # A single position channel replaces only that component of the offset.
    pos, _ = forward_kinematics([-1], np.array([[1.0, 2, 3]]), [["Yposition"]], np.array([[7.0], [8.0]]))
    np.testing.assert_allclose(pos[:, 0], [[1, 7, 3], [1, 8, 3]])
    # Two-channel subset, order as listed: R = Rx(90) @ Rz(90).
    _, rot = forward_kinematics([-1], np.zeros((1, 3)), [["Xrotation", "Zrotation"]], np.array([[90.0, 90.0]]))
    np.testing.assert_allclose(rot[0, 0], RX90 @ RZ90, atol=1e-12)


def test_synthetic_fk_in_file_axes(tmp_path):
    m = read_synth(write(tmp_path, SYNTH), scale=1.0, up="z")
    assert m.names == NAMES
    assert m.is_end.tolist() == [False, False, False, True, False]
    assert m.parents.tolist() == [-1, 0, 1, 2, 0]
    assert m.num_frames == 4 and m.frame_time == 0.04 and m.fps == pytest.approx(25.0)
    np.testing.assert_allclose(m.positions, EXPECTED_FILE, atol=1e-12)
    np.testing.assert_allclose(m.offsets, [[0, 0, 0], [0, 1, 0], [2, 0, 0], [0, 0, 3], [1, 0, 0]])
    R = m.rotations
    np.testing.assert_allclose(R[1, 0], RZ90, atol=1e-12)
    np.testing.assert_allclose(R[1, 1], RZ90 @ RX90, atol=1e-12)
    np.testing.assert_allclose(R[1, 2], RZ90 @ RX90 @ RY90, atol=1e-12)
    np.testing.assert_allclose(R[1, 3], R[1, 2], atol=1e-12)  # End Site takes its parent's rotation
    np.testing.assert_allclose(R[2, 2], RY90 @ RX90, atol=1e-12)
    np.testing.assert_allclose(R[3, 0], RZ90 @ RX90, atol=1e-12)
    np.testing.assert_allclose(R[0], np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-12)
    assert m.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    assert m.channels[3] == ()
    assert m.index("b_end") == 3
    with pytest.raises(KeyError):
        m.index("nope")


def test_synthetic_y_up_to_z_up_and_scale(tmp_path):
    m = read_synth(write(tmp_path, SYNTH), scale=0.5, up="y")
    # world (x, y, z) = file (z, x, y)
    expected = 0.5 * EXPECTED_FILE[..., [2, 0, 1]]
    np.testing.assert_allclose(m.positions, expected, atol=1e-12)
    np.testing.assert_allclose(m.positions[0, 0], [15.0, 5.0, 10.0])
    np.testing.assert_allclose(m.offsets[1], [0, 0, 0.5])  # file +y (up) is world +z
    C = Y_UP_TO_Z_UP
    assert np.linalg.det(C) == pytest.approx(1.0)  # a rotation, not a mirror
    np.testing.assert_allclose(m.rotations[1, 0], C @ RZ90 @ C.T, atol=1e-12)
    # File Rz is a rotation about world x (file z is world x).
    np.testing.assert_allclose(m.rotations[1, 0] @ [1, 0, 0], [1, 0, 0], atol=1e-12)
    q = m.quats
    assert q.shape == (4, 5, 4)
    np.testing.assert_allclose(quat_to_matrix(q), m.rotations, atol=1e-9)


def test_crlf_tabs_and_blank_lines(tmp_path):
    messy = ["", "  "] + [ln.replace("  ", "\t") for ln in SYNTH]
    messy = [ln.replace(" ", "   ") if ln[:1].isdigit() else ln for ln in messy]
    messy[messy.index("Frames: 4")] = "Frames:\t4"
    messy[messy.index("Frame Time: 0.04")] = "Frame Time:\t0.04  "
    messy.insert(messy.index("MOTION") - 1, "   \t ")
    messy.append("      ")  # trailing line of blanks, as in the SFU file
    p = write(tmp_path, messy, newline="\r\n")
    a = read_synth(p, scale=1.0, up="z")
    np.testing.assert_allclose(a.positions, EXPECTED_FILE, atol=1e-12)
    assert a.names == NAMES and a.fps == pytest.approx(25.0)


def test_joint_names_only(tmp_path):
    assert read_bvh_joint_names(write(tmp_path, SYNTH)) == NAMES


def test_parse_10k_frames(tmp_path):
    """A long file parses whole (its speed is measured in benchmarks/bench_bvh.py, not here)."""
    header = SFU.read_text().split("MOTION")[0]
    frames = SFU.read_text().splitlines()[149:419]
    body = "\n".join((frames * 38)[:10_000])
    p = write(tmp_path, f"{header}MOTION\nFrames: 10000\nFrame Time: 0.008333\n{body}\n", "big.bvh")
    m = read_bvh(p, scale=0.0254, check_motion=False)  # the repeats jump back to the start: a glitch by design
    assert m.num_frames == 10_000
    assert np.isfinite(m.positions).all()
    np.testing.assert_allclose(m.positions[270], m.positions[0], atol=1e-9)  # the 38 repeats are the same frames


# --------------------------------------------------------------------------- shipped data


@pytest.fixture(scope="module")
def sfu() -> Motion:
    return read_bvh(SFU, scale=0.0254, up="y")


def _dist(m: Motion, a: str, b: str) -> np.ndarray:
    return np.linalg.norm(m.positions[:, m.index(a)] - m.positions[:, m.index(b)], axis=-1)


def test_sfu_clip(sfu):
    assert sfu.num_frames == 270
    assert sfu.fps == pytest.approx(120.0, abs=0.01)
    assert sfu.positions.shape == (270, 30, 3) and sfu.rotations.shape == (270, 30, 3, 3)
    assert sfu.names[:5] == ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"]
    assert sfu.is_end.sum() == 5 and sfu.is_end[sfu.index("Head_end")]
    assert _dist(sfu, "LeftUpLeg", "LeftLeg") == pytest.approx(0.3989, abs=1e-3)  # 15.7058 in
    assert _dist(sfu, "LeftLeg", "LeftFoot") == pytest.approx(0.3916, abs=1e-3)
    assert 1.5 < body_height(sfu) < 1.9
    z = sfu.positions[..., 2]
    feet = [sfu.index(n) for n in ("LeftToeBase_end", "RightToeBase_end", "LeftToeBase", "RightToeBase")]
    assert -0.02 < z[:, feet].min() < 0.03  # feet touch the floor
    assert 0.75 < z[:, 0].mean() < 0.9  # hips
    assert z[:, sfu.index("Head")].min() > 1.3
    R = sfu.rotations
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)


def test_sfu_rest_pose_axes(sfu):
    """The T-pose faces world +x with the left side at +y (file +z forward, +x left)."""
    rest = sfu.rest_positions()
    assert rest[sfu.index("LeftUpLeg"), 1] > 0.05 and rest[sfu.index("RightUpLeg"), 1] < -0.05
    assert rest[sfu.index("LeftToeBase_end"), 0] > rest[sfu.index("LeftFoot"), 0] + 0.1
    assert rest[sfu.index("Head_end"), 2] - rest[sfu.index("LeftToeBase_end"), 2] == pytest.approx(1.58, abs=0.01)


def test_sfu_wrong_unit_is_rejected():
    with pytest.raises(BVHError) as e:
        read_bvh(SFU, scale=0.01)
    msg = str(e.value)
    assert SFU.name in msg and "implausible body height 0.62 m with scale 0.01 m/unit" in msg
    assert "inch=0.0254" in msg
    m = read_bvh(SFU, scale=0.01, check_height=False)  # opt-out
    with pytest.raises(BVHError):
        check_body_height(m)


@pytest.mark.parametrize("name", sorted(BANDAI_FRAMES))
def test_bandai_clips(name):
    m = read_bvh(BANDAI_DIR / name, scale=0.01, up="y")
    assert m.num_frames == BANDAI_FRAMES[name]
    assert m.fps == pytest.approx(30.0, abs=0.01)
    assert m.names[:2] == ["joint_Root", "Hips"]
    assert all(len(c) == 6 for c, e in zip(m.channels, m.is_end, strict=True) if not e)
    assert _dist(m, "UpperLeg_L", "LowerLeg_L").mean() == pytest.approx(0.391, abs=0.005)
    assert _dist(m, "LowerLeg_L", "Foot_L").mean() == pytest.approx(0.410, abs=0.005)
    z = m.positions[..., 2]
    toes = [m.index("Toes_L"), m.index("Toes_R")]
    assert 0.0 < z[:, toes].min() < 0.06  # toe joints a few cm above the floor
    assert 0.8 < (z[:, m.index("Hips")] - z[:, toes].min()).mean() < 0.95
    assert 1.2 < body_height(m) < 1.9
    # Walks ~10 m (walk) or ~8 m (run) along world +-x.
    d = m.positions[-1, m.index("Hips")] - m.positions[0, m.index("Hips")]
    assert abs(d[0]) > 5 and abs(d[1]) < 0.5


# --------------------------------------------------------------------------- malformed input


def edit(lines: list[str], line: int, new: str | None) -> list[str]:
    """Replace (or with None delete) 1-based ``line``."""
    out = list(lines)
    if new is None:
        del out[line - 1]
    else:
        out[line - 1] = new
    return out


MALFORMED = {
    # id: (lines, expected line, substring of the message)
    "missing_hierarchy": (SYNTH[1:], 1, "expected HIERARCHY"),
    "missing_hierarchy_after_blanks": (["", "   ", *SYNTH[1:]], 3, "expected HIERARCHY"),
    "no_root": (["HIERARCHY", "JOINT a"], 2, "expected ROOT"),
    "missing_close_brace": (edit(SYNTH, 18, None), 25, "unbalanced braces"),
    "extra_close_brace": (SYNTH[:25] + ["}"] + SYNTH[25:], 26, "unbalanced braces"),
    "eof_inside_joint": (SYNTH[:18], 18, "unbalanced braces"),
    "eof_inside_end_site": (SYNTH[:15], 15, "expected OFFSET, found end of file"),
    "missing_offset": (edit(SYNTH, 12, None), 12, "expected OFFSET"),
    "offset_not_numeric": (edit(SYNTH, 8, "    OFFSET 0 x 0"), 8, "non-numeric"),
    "offset_too_short": (edit(SYNTH, 8, "    OFFSET 0 1"), 8, "expected 3 numbers"),
    "missing_channels": (edit(SYNTH, 9, None), 9, "expected CHANNELS"),
    "unknown_channel": (edit(SYNTH, 9, "    CHANNELS 3 Xrotation Yrotation Wrotation"), 9, "unknown channel 'Wrotation'"),
    "channel_count_mismatch": (edit(SYNTH, 9, "    CHANNELS 4 Xrotation Yrotation Zrotation"), 9, "says 4"),
    "end_site_missing_offset": (edit(SYNTH, 16, None), 16, "expected OFFSET"),
    "missing_motion": (SYNTH[:25], 25, "missing MOTION"),
    "motion_without_frames": (SYNTH[:26], 26, "missing 'Frames:'"),
    "frames_line_wrong": (edit(SYNTH, 27, "Frame: 4"), 27, "expected 'Frames: N'"),
    "frames_not_a_number": (edit(SYNTH, 27, "Frames: four"), 27, "invalid frame count"),
    "frames_zero": (edit(SYNTH, 27, "Frames: 0"), 27, "must be positive"),
    "frames_negative": (edit(SYNTH, 27, "Frames: -3"), 27, "must be positive"),
    "frame_time_missing": (edit(SYNTH, 28, None), 28, "expected 'Frame Time"),
    "frame_time_not_a_number": (edit(SYNTH, 28, "Frame Time: abc"), 28, "invalid frame time"),
    "frame_time_zero": (edit(SYNTH, 28, "Frame Time: 0"), 28, "must be positive"),
    "frame_time_negative": (edit(SYNTH, 28, "Frame Time: -0.04"), 28, "must be positive"),
    "frame_time_nan": (edit(SYNTH, 28, "Frame Time: nan"), 28, "must be positive"),
    "truncated": (SYNTH[:30], 27, "says 4 frames but only 2 frame lines"),
    "too_few_values": (edit(SYNTH, 31, "0 0 0 0 0 0  0 0 0  90 90 0  1 0"), 31, "expected 15 values, found 14"),
    "too_many_values": (edit(SYNTH, 29, SYNTH[28] + " 1"), 29, "expected 15 values, found 16"),
    "all_frames_wrong_width": ([*SYNTH[:28], *(ln + " 0" for ln in SYNTH[28:])], 29, "expected 15 values, found 16"),
    "non_numeric_value": (edit(SYNTH, 30, "0 0 0 90 0 0  90 0 0  90 0 abc  1 0 0"), 30, "non-numeric value 'abc'"),
    "nan_value": (edit(SYNTH, 31, "0 0 0 0 0 0  0 0 0  90 nan 0  1 0 0"), 31, "non-finite value nan in frame 3 (b Xrotation)"),
    "inf_value": (edit(SYNTH, 32, "0 0 0 90 90 0  0 0 0  0 0 0  0 0 inf"), 32, "non-finite value inf"),
    "extra_frame_lines": ([*SYNTH, SYNTH[-1]], 33, "more frame lines"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_input(tmp_path, case):
    lines, line, text = MALFORMED[case]
    p = write(tmp_path, lines, name=f"{case}.bvh")
    with pytest.raises(BVHError) as e:
        read_bvh(p, scale=1.0, check_height=False)
    msg = str(e.value)
    assert msg.startswith(f"{p}:{line}: "), msg
    assert text in msg, msg
    assert e.value.line == line


def test_malformed_crlf_line_numbers(tmp_path):
    p = write(tmp_path, edit(SYNTH, 30, "0 0 0 90 0 0  90 0 0  90 0 abc  1 0 0"), newline="\r\n")
    with pytest.raises(BVHError, match=r":30: "):
        read_bvh(p, check_height=False)


@pytest.mark.parametrize("text", ["", "   \n\t\n", "\r\n"])
def test_empty_file(tmp_path, text):
    p = write(tmp_path, text, name="empty.bvh")
    with pytest.raises(BVHError) as e:
        read_bvh(p)
    assert str(e.value) == f"{p}:1: empty file"


def test_file_not_found(tmp_path):
    p = tmp_path / "missing.bvh"
    with pytest.raises(BVHError) as e:
        read_bvh(p)
    assert "missing.bvh" in str(e.value) and "not found" in str(e.value)
    with pytest.raises(BVHError):
        read_bvh_joint_names(p)


def test_duplicate_joint_name(tmp_path):
    p = write(tmp_path, edit(SYNTH, 20, "  JOINT a"))
    with pytest.raises(BVHError, match=r":20: duplicate joint name 'a'"):
        read_bvh(p, check_height=False)


def test_bad_arguments(tmp_path):
    p = write(tmp_path, SYNTH)
    with pytest.raises(ValueError):
        read_bvh(p, up="x")
    with pytest.raises(ValueError):
        read_bvh(p, scale=0)


def test_slice(sfu):
    part = sfu.slice(10, 30)
    assert part.num_frames == 20 and part.names == sfu.names and part.fps == sfu.fps
    np.testing.assert_array_equal(part.positions, sfu.positions[10:30])
    np.testing.assert_array_equal(part.rotations[-1], sfu.rotations[29])
    for bad in ((5, 5), (-1, 3), (0, 271)):
        with pytest.raises(ValueError):
            sfu.slice(*bad)

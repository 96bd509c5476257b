"""Clip HDF5 schema: round trip and refusal of bad files; retarget CLI bad-input behaviour."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from motionkit.fileio import reseal_h5
from motionkit.clip import read_clip, write_clip
from motionkit.errors import MotionkitError, SchemaError
from motionkit.paths import raw_mocap_dir
from motionkit.retarget.pipeline import retarget_clip
from motionkit.robot import RobotSpec

SFU = raw_mocap_dir() / "sfu" / "0005_Walking001.bvh"


@pytest.fixture(scope="module")
def g1_clip():
    return retarget_clip(SFU, RobotSpec.load("g1"))[0]


def test_round_trip(tmp_path, g1_clip):
    path = write_clip(g1_clip, tmp_path / "c.h5")
    back = read_clip(path)
    assert back.joint_names == g1_clip.joint_names
    assert back.robot == "g1" and back.fps == 30.0 and back.skeleton == "sfu"
    for name in ("root_pos", "root_quat", "joint_pos", "qpos", "feet_pos_local", "foot_contact", "ik_residual"):
        assert np.array_equal(getattr(back, name), getattr(g1_clip, name)), name
    assert back.source_sha256 and len(back.source_sha256) == 64
    assert back.solver_settings["solver"] == "mink"
    assert back.source_contact is not None and back.source_contact.dtype == bool
    assert np.array_equal(back.source_contact, g1_clip.source_contact)
    assert back.source_contact.shape == (g1_clip.num_frames, 2) and back.source_contact.any()


def test_source_contact_optional_and_checked(tmp_path, g1_clip):
    """A clip file written before source_contact existed reads (None); one with a bad one is refused."""
    import dataclasses

    old = write_clip(dataclasses.replace(g1_clip, source_contact=None), tmp_path / "old.h5")
    with h5py.File(old, "r") as f:
        assert "source_contact" not in f
    assert read_clip(old).source_contact is None
    bad = tmp_path / "bad.h5"
    shutil.copy(write_clip(g1_clip, tmp_path / "good.h5"), bad)
    with h5py.File(bad, "a") as f:
        data = f["source_contact"][()]
        del f["source_contact"]
        f["source_contact"] = data[:-1]
    reseal_h5(bad)  # a deliberate edit: record its checksum
    with pytest.raises(SchemaError, match="source_contact"):
        read_clip(bad)
    with pytest.raises(SchemaError, match="source_contact"):
        write_clip(dataclasses.replace(g1_clip, source_contact=g1_clip.source_contact.astype(float)),
                   tmp_path / "float.h5")


def test_refuses_to_overwrite(tmp_path, g1_clip):
    path = write_clip(g1_clip, tmp_path / "c.h5")
    before = path.read_bytes()
    with pytest.raises(MotionkitError, match="exists"):
        write_clip(g1_clip, path)
    assert path.read_bytes() == before
    write_clip(g1_clip, path, force=True)


def test_bad_files_are_refused(tmp_path, g1_clip):
    good = write_clip(g1_clip, tmp_path / "good.h5")
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(good.read_bytes()[: good.stat().st_size // 3])
    with pytest.raises(SchemaError, match="trunc.h5"):
        read_clip(trunc)
    text = tmp_path / "text.h5"
    text.write_text("not hdf5")
    with pytest.raises(SchemaError, match="not a readable HDF5"):
        read_clip(text)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(SchemaError, match="not a motionkit clip"):
        read_clip(foreign)
    missing = tmp_path / "missing.h5"
    shutil.copy(good, missing)
    with h5py.File(missing, "a") as f:
        del f["joint_vel"]
    reseal_h5(missing)  # a deliberate edit: record its checksum
    with pytest.raises(SchemaError, match="joint_vel"):
        read_clip(missing)
    nan = tmp_path / "nan.h5"
    shutil.copy(good, nan)
    with h5py.File(nan, "a") as f:
        f["joint_pos"][3, 2] = np.nan
    reseal_h5(nan)  # a deliberate edit: record its checksum
    with pytest.raises(SchemaError, match="NaN"):
        read_clip(nan)
    shape = tmp_path / "shape.h5"
    shutil.copy(good, shape)
    with h5py.File(shape, "a") as f:
        data = f["joint_vel"][()]
        del f["joint_vel"]
        f["joint_vel"] = data[:-1]
    reseal_h5(shape)  # a deliberate edit: record its checksum
    with pytest.raises(SchemaError, match="joint_vel"):
        read_clip(shape)


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "motionkit.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def test_cli_bad_bvh_names_file_and_writes_nothing(tmp_path):
    bad = tmp_path / "broken.bvh"
    text = SFU.read_text().splitlines()
    bad.write_text("\n".join(text[:-40]) + "\n")  # truncated MOTION section
    out = tmp_path / "out"
    r = _cli("retarget", str(bad), "--robot", "g1", "--out", str(out), "--skeleton", "sfu", cwd=tmp_path)
    assert r.returncode != 0
    errors = [line for line in r.stderr.splitlines() if line.startswith("motionkit: error:")]
    assert len(errors) == 1 and "broken.bvh" in errors[0]
    assert not list(out.rglob("*.h5")) and not list(out.rglob("*.tmp"))


def test_cli_unknown_robot_and_skeleton(tmp_path):
    r = _cli("retarget", str(SFU), "--robot", "nosuchbot", "--out", str(tmp_path), cwd=tmp_path)
    assert r.returncode == 2 and "unknown robot 'nosuchbot'" in r.stderr
    odd = tmp_path / "odd.bvh"
    odd.write_text(SFU.read_text().replace("LeftUpLeg", "LThigh").replace("RightUpLeg", "RThigh"))
    r = _cli("retarget", str(odd), "--robot", "g1", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode != 0 and "odd.bvh" in r.stderr and "skeleton" in r.stderr
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").rglob("*.h5"))


def test_cli_writes_skips_and_forces(tmp_path):
    out = tmp_path / "out"
    r = _cli("retarget", str(SFU), "--robot", "g1", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    clip = out / "g1" / "sfu_0005_walking001.h5"  # the manifest's name for this file
    assert clip.is_file()
    mtime = clip.stat().st_mtime_ns
    r = _cli("retarget", str(SFU), "--robot", "g1", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0 and "skipped" in r.stdout
    assert clip.stat().st_mtime_ns == mtime
    r = _cli("retarget", str(SFU), "--robot", "g1", "--out", str(out), "--force", cwd=tmp_path)
    assert r.returncode == 0 and clip.stat().st_mtime_ns != mtime
    assert read_clip(clip).skill == "walk"

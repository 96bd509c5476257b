"""Every TOML file motionkit and the trainer read goes through motionkit.typed_config (issue 14, item 4): an
unknown key and a value of the wrong type are each one ConfigError line naming the file and the dotted key."""

from __future__ import annotations

from pathlib import Path

import pytest

from motionkit import paths
from motionkit.errors import ConfigError
from motionkit.robot import RobotSpec


def _one_line(err: pytest.ExceptionInfo, path: Path, key: str, what: str) -> None:
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: "), msg
    assert key in msg and what in msg, msg


def _edited(tmp_path: Path, src: Path, old: str, new: str, name: str | None = None) -> Path:
    text = src.read_text()
    assert old in text, old
    out = tmp_path / (name or src.name)
    out.write_text(text.replace(old, new, 1))
    return out


ROBOT = paths.robots_dir() / "bhl" / "robot.toml"


@pytest.mark.parametrize("old, new, key, what", [
    ("substeps = 6", "substeps = 6\nsubstep = 6", "unknown key sim.substep", "known: integrator, substeps"),
    ("substeps = 6", 'substeps = "six"', "sim.substeps", "expected an integer, got 'six'"),
    ('integrator = "implicitfast"', 'integrator = "verlet"', "sim.integrator", "expected one of euler"),
    ('keypoint = "left_knee"', 'keypoint = "left_knee"\nweight = 3.0', "unknown key ik.targets[3].weight", "known:"),
    ("position_weight = 3.0", 'position_weight = "high"', "ik.targets[3].position_weight", "expected a number"),
    ('body = "ll_faa"\n#', 'body = 7\n#', "feet.left.body", "expected a string, got 7"),
    ("min_root_height = 0.28", "min_root_height = 0.28\nmax_tilt = 5", "unknown key termination.max_tilt", ""),
    ("root_height = 0.54140", "", "missing key nominal.root_height", ""),
])
def test_robot_toml_errors_name_the_file_and_key(tmp_path, old, new, key, what):
    path = _edited(tmp_path, ROBOT, old, new, "robot.toml")
    with pytest.raises(ConfigError) as err:
        RobotSpec.load(path)
    _one_line(err, path, key, what)


def test_robot_toml_checks_between_keys_stay(tmp_path):
    path = _edited(tmp_path, ROBOT, 'limb = ["pelvis", "left_foot"', 'limb = ["pelvis", "left_fot"', "robot.toml")
    with pytest.raises(ConfigError, match="limb must be"):
        RobotSpec.load(path)
    path = _edited(tmp_path, ROBOT, "[gait]" if "[gait]" in ROBOT.read_text() else "[limits]",
                   "[gait]\nstep_clearance = 0.9\n\n[limits]" if "[gait]" not in ROBOT.read_text() else "[gait]",
                   "robot.toml")
    with pytest.raises(ConfigError, match=r"gait.step_clearance must be a height in \(0, 0.5\) m"):
        RobotSpec.load(path)


SKELETON = paths.skeletons_dir() / "sfu.toml"


@pytest.mark.parametrize("old, new, key, what, line", [
    ('up = "y"', 'up = "y"\nfront = "z"', "unknown key front", "known: description, detect", 9),
    ("spine = [0.0, 6.0, 0.0]", 'spine = [0.0, "six", 0.0]', "offsets.spine", "expected a list of numbers", None),
])
def test_skeleton_map_errors_name_the_file_and_key(tmp_path, old, new, key, what, line):
    from motionkit.skeleton import SkeletonMap

    path = _edited(tmp_path, SKELETON, old, new)
    with pytest.raises(ConfigError) as err:
        SkeletonMap.load(path)
    assert str(err.value).startswith(f"{path}:")  # with the key's line where it is known
    assert key in str(err.value) and what in str(err.value) and "\n" not in str(err.value), str(err.value)
    if line is not None:
        assert err.value.line == line


MANIFEST = paths.raw_mocap_dir() / "clips.toml"


@pytest.mark.parametrize("old, new, key, what", [
    ('skill = "cat-walk"\noptional = true', 'skill = "cat-walk"\noptional = true\nfps = 120',
     "unknown key clip[0].fps", "known: file, frames"),
    ('skill = "cat-walk"\noptional = true', 'skill = "cat-walk"\noptional = "yes"', "clip[0].optional",
     "expected true/false, got 'yes'"),
    ('jog = "run-normal"', "jog = 3", "standins.jog", "expected a string, got 3"),
    ("\n[standins]\n", "\n[standin]\n", "unknown key standin", "known: clip, standins"),
])
def test_manifest_errors_name_the_file_and_key(tmp_path, old, new, key, what):
    from motionkit.manifest import Manifest

    path = _edited(tmp_path, MANIFEST, old, new)
    with pytest.raises(ConfigError) as err:
        Manifest.load(path)
    _one_line(err, path, key, what)


SCHEDULE = Path(__file__).resolve().parents[1] / "schedules" / "cw_w_j.toml"


@pytest.mark.parametrize("old, new, key, what", [
    ("vx = 1.4", "vx = 1.4\nvz = 0.0", "unknown key segment[2].vz", "known: skill, time, vx, vy"),
    ("vx = 1.4", 'vx = "fast"', "segment[2].vx", "expected a number, got 'fast'"),
    ("duration_s = 21.0", "duration_s = true", "duration_s", "expected a number, got True"),
    ("duration_s = 21.0", "duration = 21.0", "unknown key duration", "known: duration_s, segment"),
])
def test_schedule_errors_name_the_file_and_key(tmp_path, old, new, key, what):
    from trainer.evaluation.schedule import load_schedule

    path = _edited(tmp_path, SCHEDULE, old, new)
    with pytest.raises(ConfigError) as err:
        load_schedule(path, ["cat-walk", "walk", "jog"])
    _one_line(err, path, key, what)


SPEC = Path(__file__).resolve().parents[1] / "datasets" / "bhl_paper.toml"


@pytest.mark.parametrize("old, new, key, what", [
    ("history = 3", "history = 3\nhistroy = 3", "unknown key histroy", "known: clips_dir, condition_on_skill"),
    ("history = 3", 'history = "3"', "history", "expected an integer, got '3'"),
    ('clips = ["sfu_0005_jogging001"]', 'clips = ["sfu_0005_jogging001"]\nlabels = ["x"]', "unknown key skill[2].labels",
     "known: clips, label, name, standin"),
    ('clips = ["sfu_0005_jogging001"]', "clips = 5", "skill[2].clips", "expected a list, got 5"),
    ("exclude_failed = true", 'exclude_failed = true\n[noise]\ngroups = ["legs"]\nsigma = "big"', "noise.sigma",
     "expected a number, got 'big'"),
    ("exclude_failed = true", "exclude_failed = true\n[cycles]\nmin = 1.0", "unknown key cycles.min", "known: max_s"),
])
def test_dataset_spec_errors_name_the_file_and_key(tmp_path, old, new, key, what):
    from motionkit.pack import DatasetSpec

    path = _edited(tmp_path, SPEC, old, new)
    with pytest.raises(ConfigError) as err:
        DatasetSpec.load(path)
    _one_line(err, path, key, what)

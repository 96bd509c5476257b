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

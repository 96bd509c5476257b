"""Reading a packed AMP dataset for training or evaluation, checked against the robot it is used with."""

from __future__ import annotations

from pathlib import Path

from motionkit.dataset import AmpDataset, read_dataset
from motionkit.errors import ConfigError, SchemaError
from motionkit.features import FeatureSpec
from motionkit.robot import RobotSpec


def load_dataset(path: str | Path, robot: RobotSpec) -> AmpDataset:
    """Read a packed AMP dataset and check that it belongs to ``robot``; one-line SchemaError otherwise."""
    ds = read_dataset(path)
    p = Path(path)
    if ds.robot != robot.name:
        raise SchemaError(f"dataset is for robot '{ds.robot}', not '{robot.name}'", p)
    if list(ds.joints) != list(robot.actuated_joints):
        raise SchemaError(f"dataset joints do not match robot {robot.name}'s actuated joints "
                          "(stale dataset? pack it again)", p)
    try:
        fs = FeatureSpec.build(robot, ds.layout.names)
    except (ConfigError, KeyError) as e:
        raise SchemaError(f"dataset features {list(ds.layout.names)} are not valid for robot {robot.name}: {e}", p) from None
    if fs.layout != ds.layout:
        raise SchemaError("dataset feature columns do not line up with this motionkit's features (pack it again)", p)
    control_hz = robot.control_rate
    if abs(ds.fps - control_hz) > 1e-6 * control_hz:
        raise SchemaError(f"dataset is at {ds.fps:g} Hz, robot {robot.name} is controlled at {control_hz:g} Hz", p)
    if ds.qpos.shape[1] != robot.model.nq or ds.qvel.shape[1] != robot.model.nv:
        raise SchemaError(f"dataset qpos/qvel widths {ds.qpos.shape[1]}/{ds.qvel.shape[1]} do not match robot "
                          f"{robot.name}'s model ({robot.model.nq}/{robot.model.nv})", p)
    return ds


def amp_window(ds: AmpDataset, history: int) -> AmpDataset:
    """``ds`` with discriminator windows of ``history`` control steps (``amp.history``): ``ds`` itself for 0 or
    its own packed history, else the windows rebuilt from its feature rows (:meth:`AmpDataset.with_history`;
    one-line SchemaError when a clip is shorter than the window)."""
    if history in (0, ds.history):
        return ds
    try:
        return ds.with_history(int(history))
    except SchemaError as e:
        raise SchemaError(f"amp.history = {history}: {e.message}", e.path) from None

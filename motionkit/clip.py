"""RobotClip: one retargeted clip of one robot, and its HDF5 schema (version 2).

The schema is documented in ``docs/formats.md``; :func:`read_clip` checks it
and says what is wrong with a bad file. Frames: world Z up, X forward at the
clip's first heading, origin under the first pelvis position. "local" means
the robot's heading frame: translated to the root, rotated by the root's yaw.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from motionkit import __version__
from motionkit.errors import SchemaError
from motionkit.fileio import corrupt_file_errors, h5_output, open_checked_h5

SCHEMA = "motionkit.clip"
SCHEMA_VERSION = 2

# name -> (shape pattern, unit); T frames, J joints, K targets, F feet (2), H hands, Q nq, V nv
DATASETS: dict[str, tuple[tuple[str, ...], str]] = {
    "root_pos": (("T", "3"), "m, world"),
    "root_quat": (("T", "4"), "wxyz, world"),
    "joint_pos": (("T", "J"), "rad (m for slide joints)"),
    "joint_vel": (("T", "J"), "rad/s"),
    "qpos": (("T", "Q"), "MuJoCo qpos"),
    "qvel": (("T", "V"), "MuJoCo qvel"),
    "root_lin_vel_world": (("T", "3"), "m/s"),
    "root_ang_vel_world": (("T", "3"), "rad/s"),
    "root_lin_vel_local": (("T", "3"), "m/s, heading frame"),
    "root_ang_vel_local": (("T", "3"), "rad/s, heading frame"),
    "feet_pos_world": (("T", "F", "3"), "m"),
    "feet_pos_local": (("T", "F", "3"), "m, heading frame"),
    "hands_pos_world": (("T", "H", "3"), "m"),
    "hands_pos_local": (("T", "H", "3"), "m, heading frame"),
    "foot_contact": (("T", "F"), "bool"),
    "foot_height": (("T", "F"), "m, lowest sole point above the floor"),
    "ik_residual": (("T", "K"), "m, position error per target (0 without a position objective)"),
    "ik_residual_rot": (("T", "K"), "rad, orientation error per target (0 without an orientation objective)"),
    "constraint_residual": (("T",), "max |equality residual| per frame"),
}
# Optional datasets: written when the clip has them, read when the file has them (files written
# before they existed lack them), checked like the required ones when present.
OPTIONAL_DATASETS: dict[str, tuple[tuple[str, ...], str]] = {
    "source_contact": (("T", "F"), "bool, the source motion's foot contact resampled to the clip rate"),
}
ATTRS = (
    "schema", "schema_version", "robot", "clip", "joint_names", "target_names", "fps",
    "source_path", "source_sha256", "source_frames", "model_sha256", "skeleton", "solver", "solver_settings", "skill",
    "motionkit_version",
)


@dataclass
class RobotClip:
    """A retargeted clip. Arrays are time-first; see :data:`DATASETS` for shapes and units."""

    robot: str
    clip: str
    joint_names: list[str]
    target_names: list[str]
    fps: float
    root_pos: np.ndarray
    root_quat: np.ndarray
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    root_lin_vel_world: np.ndarray
    root_ang_vel_world: np.ndarray
    root_lin_vel_local: np.ndarray
    root_ang_vel_local: np.ndarray
    feet_pos_world: np.ndarray
    feet_pos_local: np.ndarray
    hands_pos_world: np.ndarray
    hands_pos_local: np.ndarray
    foot_contact: np.ndarray
    foot_height: np.ndarray
    ik_residual: np.ndarray
    ik_residual_rot: np.ndarray
    constraint_residual: np.ndarray
    source_path: str = ""
    source_sha256: str = ""
    source_frames: list[int] = field(default_factory=list)  # [start, end) source frames used; [] = all
    model_sha256: str = ""  # sha256 of the robot MJCF the clip was solved on
    skeleton: str = ""
    solver: str = ""
    solver_settings: dict[str, Any] = field(default_factory=dict)
    skill: str = ""
    motionkit_version: str = __version__
    # (T, 2) bool, the source (human) motion's foot contact at the clip rate: the contact the retargeting
    # intended, which validate's skating check judges; None in clip files written before it existed and
    # in clips of simulated motion (clip_from_qpos)
    source_contact: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def duration(self) -> float:
        return self.num_frames / self.fps

    def check(self, path: str | Path | None = None) -> None:
        """Raise :class:`SchemaError` if shapes, dtypes or values are inconsistent."""
        dims = {
            "T": self.num_frames, "J": len(self.joint_names), "K": len(self.target_names), "F": 2,
            "H": self.hands_pos_world.shape[1] if self.hands_pos_world.ndim == 3 else -1,
            "Q": self.qpos.shape[-1], "V": self.qvel.shape[-1], "3": 3, "4": 4,
        }
        if dims["T"] < 1:
            raise SchemaError("clip has no frames", path)
        for name, (pattern, _) in DATASETS.items():
            arr = np.asarray(getattr(self, name))
            want = tuple(dims[p] for p in pattern)
            if arr.shape != want:
                raise SchemaError(f"dataset '{name}' has shape {arr.shape}, expected {want} {pattern}", path)
            if arr.dtype != bool and not np.all(np.isfinite(arr)):
                raise SchemaError(f"dataset '{name}' contains NaN or inf", path)
        for name, (pattern, _) in OPTIONAL_DATASETS.items():
            if getattr(self, name) is None:
                continue
            arr = np.asarray(getattr(self, name))
            want = tuple(dims[p] for p in pattern)
            if arr.shape != want:
                raise SchemaError(f"dataset '{name}' has shape {arr.shape}, expected {want} {pattern}", path)
            if arr.dtype != bool:
                raise SchemaError(f"dataset '{name}' has dtype {arr.dtype}, expected bool", path)
        norms = np.linalg.norm(self.root_quat, axis=-1)
        if np.any(np.abs(norms - 1) > 1e-4):
            raise SchemaError("root_quat is not unit-norm (expected wxyz unit quaternions)", path)
        if not self.fps > 0:
            raise SchemaError(f"fps must be positive, got {self.fps}", path)


def write_clip(clip: RobotClip, path: str | Path, force: bool = False) -> Path:
    """Write ``clip`` atomically to ``path`` (HDF5). Refuses to overwrite without ``force``."""
    path = Path(path)
    clip.check(path)
    with h5_output(path, force=force) as f:
        f.attrs["schema"] = SCHEMA
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["robot"] = clip.robot
        f.attrs["clip"] = clip.clip
        f.attrs["joint_names"] = json.dumps(list(clip.joint_names))
        f.attrs["target_names"] = json.dumps(list(clip.target_names))
        f.attrs["fps"] = float(clip.fps)
        f.attrs["source_path"] = clip.source_path
        f.attrs["source_sha256"] = clip.source_sha256
        f.attrs["source_frames"] = json.dumps(list(clip.source_frames))
        f.attrs["model_sha256"] = clip.model_sha256
        f.attrs["skeleton"] = clip.skeleton
        f.attrs["solver"] = clip.solver
        f.attrs["solver_settings"] = json.dumps(clip.solver_settings, sort_keys=True)
        f.attrs["skill"] = clip.skill
        f.attrs["motionkit_version"] = clip.motionkit_version
        for name, (_, unit) in DATASETS.items():
            arr = np.asarray(getattr(clip, name))
            # fletcher32: HDF5 verifies every chunk's checksum on read, so flipped bits are an error
            ds = f.create_dataset(name, data=arr if arr.dtype == bool else arr.astype(np.float64),
                                  fletcher32=True)
            ds.attrs["unit"] = unit
        for name, (_, unit) in OPTIONAL_DATASETS.items():
            if getattr(clip, name) is not None:
                ds = f.create_dataset(name, data=np.asarray(getattr(clip, name), dtype=bool), fletcher32=True)
                ds.attrs["unit"] = unit
    return path


def read_clip(path: str | Path) -> RobotClip:
    """Read and check a clip file. Errors name the file and what is wrong."""
    path = Path(path)
    with open_checked_h5(path, SCHEMA, SCHEMA_VERSION, ATTRS, DATASETS, "clip") as f, \
            corrupt_file_errors(path, "clip"):
        arrays = {name: f[name][()] for name in DATASETS}
        arrays.update({name: f[name][()] for name in OPTIONAL_DATASETS if name in f})
        clip = RobotClip(
            robot=str(f.attrs["robot"]),
            clip=str(f.attrs["clip"]),
            joint_names=json.loads(f.attrs["joint_names"]),
            target_names=json.loads(f.attrs["target_names"]),
            fps=float(f.attrs["fps"]),
            source_path=str(f.attrs["source_path"]),
            source_sha256=str(f.attrs["source_sha256"]),
            source_frames=json.loads(f.attrs["source_frames"]),
            model_sha256=str(f.attrs["model_sha256"]),
            skeleton=str(f.attrs["skeleton"]),
            solver=str(f.attrs["solver"]),
            solver_settings=json.loads(f.attrs["solver_settings"]),
            skill=str(f.attrs["skill"]),
            motionkit_version=str(f.attrs["motionkit_version"]),
            **arrays,
        )
    clip.check(path)
    return clip

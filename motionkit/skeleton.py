"""Skeleton maps: which BVH joint is which canonical keypoint, and in which unit/up axis.

A map is a TOML file in ``motionkit/skeletons/<name>.toml`` (format: docs/skeletons.md).
Code never branches on a skeleton's name; everything source-specific lives in the map.

    motion, skel = load_motion("clip.bvh")           # detect the map from the joint names
    kp = extract_keypoints(motion, skel)              # (T, K, 3) metres, Z up
    kp.get("left_ankle")                              # (T, 3)
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from motionkit.bvh import Y_UP_TO_Z_UP, Motion, check_body_height, read_bvh, read_bvh_joint_names
from motionkit.errors import BVHError, ConfigError, MotionkitError
from motionkit.paths import skeletons_dir
from motionkit.rotations import euler_to_matrix
from motionkit.typed_config import build

#: Canonical keypoints, in the order :class:`Keypoints` stores them.
KEYPOINTS: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_toe",
    "right_toe",
    "spine",
    "chest",
    "neck",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
)
OPTIONAL_KEYPOINTS: tuple[str, ...] = ("neck",)
REQUIRED_KEYPOINTS: tuple[str, ...] = tuple(k for k in KEYPOINTS if k not in OPTIONAL_KEYPOINTS)

#: Metres per file unit for the named units a map may give.
UNITS: dict[str, float] = {"inch": 0.0254, "cm": 0.01, "mm": 0.001, "m": 1.0}

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class _MapFile:
    """A skeleton map as written (docs/skeletons.md), read by motionkit.typed_config."""

    name: str
    unit: str | float  # a name of UNITS or metres per file unit
    up: Literal["y", "z"]
    keypoints: dict[str, str]  # keypoint -> BVH joint
    detect: tuple[str, ...]  # joint names that identify the source
    description: str = ""
    offsets: dict[str, Vec3] = field(default_factory=dict)  # keypoint -> file units
    rest_rotation: dict[str, Vec3] = field(default_factory=dict)  # joint -> deg


def _key_line(text: str, key: str) -> int | None:
    """Best-effort 1-based line where ``key`` is assigned or opens a table."""
    pat = re.compile(rf"^\s*(\[\s*{re.escape(key)}\s*\]|\"?{re.escape(key)}\"?\s*=)")
    for i, line in enumerate(text.splitlines()):
        if pat.match(line):
            return i + 1
    return None


def _leaf(key: str) -> str:
    """The last name of a dotted key (``offsets.pelvis`` -> ``pelvis``) for :func:`_key_line`."""
    return key.rsplit(".", 1)[-1].split("[", 1)[0]


@dataclass
class SkeletonMap:
    """A parsed skeleton map. ``scale`` is metres per BVH unit (from ``unit``)."""

    name: str
    description: str
    unit: str | float
    scale: float
    up: str
    keypoints: dict[str, str]  # keypoint -> BVH joint (or "<parent>_end" End Site)
    offsets: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # keypoint -> file units
    rest_rotation: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # joint -> deg
    detect_joints: list[str] = field(default_factory=list)  # the TOML key ``detect``
    path: Path | None = None

    # ------------------------------------------------------------------ loading

    @staticmethod
    def available(search_dir: str | Path | None = None) -> list[str]:
        """Names of the maps in ``search_dir`` (default: motionkit/skeletons), sorted."""
        d = Path(search_dir) if search_dir is not None else skeletons_dir()
        if not d.is_dir():
            return []
        return sorted(p.stem for p in d.glob("*.toml") if p.is_file())

    @classmethod
    def load(cls, name_or_path: str | Path, search_dir: str | Path | None = None) -> SkeletonMap:
        """A map by name (``<search_dir>/<name>.toml``) or by path to a ``.toml`` file."""
        s = str(name_or_path)
        is_path = isinstance(name_or_path, Path) or s.endswith(".toml") or "/" in s or "\\" in s
        if is_path:
            path = Path(name_or_path)
            if not path.is_file():
                raise ConfigError("skeleton map not found", path)
        else:
            d = Path(search_dir) if search_dir is not None else skeletons_dir()
            path = d / f"{s}.toml"
            if not path.is_file():
                known = ", ".join(cls.available(d)) or "none"
                raise ConfigError(f"unknown skeleton {s!r} (known: {known})")
        return cls._from_file(path)

    @classmethod
    def _from_file(cls, path: Path) -> SkeletonMap:
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as e:
            raise ConfigError(f"cannot read skeleton map: {e.strerror or e}", path) from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            m = re.search(r"at line (\d+)", str(e))
            raise ConfigError(f"invalid TOML: {e}", path, int(m.group(1)) if m else None) from None

        def err(message: str, key: str | None = None) -> ConfigError:
            return ConfigError(message, path, _key_line(text, key) if key else None)

        try:
            f: _MapFile = build(_MapFile, data, path)
        except ConfigError as e:  # the typed reader's error, with the line of the key it names
            key = getattr(e, "key", "")
            raise err(e.message, _leaf(key) if key else None) from None

        name, description, up, kps = f.name, f.description, f.up, f.keypoints
        if not name:
            raise err("'name' must be a non-empty string", "name")
        if name != path.stem:
            raise err(f"name {name!r} does not match the file name {path.name!r}", "name")

        unit = f.unit
        if isinstance(unit, str):
            if unit not in UNITS:
                raise err(f"unknown unit {unit!r} (use {', '.join(UNITS)} or metres per unit)", "unit")
            scale = UNITS[unit]
        elif math.isfinite(unit) and unit > 0:
            scale = unit
        else:
            raise err(f"'unit' must be one of {', '.join(UNITS)} or a positive number of metres", "unit")

        for k, v in kps.items():
            if k not in KEYPOINTS:
                raise err(f"unknown keypoint {k!r} in [keypoints] (known: {', '.join(KEYPOINTS)})", k)
            if not v:
                raise err(f"keypoint {k!r} must name a BVH joint (a string)", k)
        missing = [k for k in REQUIRED_KEYPOINTS if k not in kps]
        if missing:
            raise err(f"[keypoints] lacks required keypoints: {', '.join(missing)}", "keypoints")

        for k, vec in f.offsets.items():
            if k not in kps:
                raise err(f"[offsets] names {k!r}, which is not a keypoint in [keypoints]", k)
            if not all(map(math.isfinite, vec)):
                raise err(f"offsets.{k} must be finite numbers (file units), got {list(vec)}", k)
        for j, vec in f.rest_rotation.items():
            if not all(map(math.isfinite, vec)):
                raise err(f"rest_rotation.{j} must be finite degrees, got {list(vec)}", j)

        det = list(f.detect)
        if not det or not all(det):
            raise err("'detect' must be a non-empty list of BVH joint names", "detect")

        return cls(
            name=name,
            description=description,
            unit=unit,
            scale=scale,
            up=up,
            keypoints=dict(kps),
            offsets=dict(f.offsets),
            rest_rotation=dict(f.rest_rotation),
            detect_joints=det,
            path=path,
        )

    @classmethod
    def detect(
        cls,
        joint_names: Iterable[str],
        path_for_errors: str | Path | None = None,
        search_dir: str | Path | None = None,
    ) -> SkeletonMap:
        """The one map whose ``detect`` joints all appear in ``joint_names``."""
        names = set(joint_names)
        known = cls.available(search_dir)
        d = Path(search_dir) if search_dir is not None else skeletons_dir()
        matches = []
        for n in known:
            skel = cls._from_file(d / f"{n}.toml")
            if all(j in names for j in skel.detect_joints):
                matches.append(skel)
        if not matches:
            raise MotionkitError(
                f"unknown skeleton; pass --skeleton NAME (known: {', '.join(known) or 'none'})", path_for_errors
            )
        if len(matches) > 1:
            raise MotionkitError(
                f"ambiguous skeleton: matches {', '.join(m.name for m in matches)}; pass --skeleton",
                path_for_errors,
            )
        return matches[0]

    # ------------------------------------------------------------------ use

    def joints_used(self) -> list[str]:
        """Every BVH joint the map refers to (keypoints and rest_rotation)."""
        out = list(dict.fromkeys([*self.keypoints.values(), *self.rest_rotation]))
        return out

    def check_joints(self, joint_names: Iterable[str], bvh_path: str | Path | None = None) -> None:
        """:class:`ConfigError` (naming the map file) if a joint the map uses is not in the BVH."""
        names = set(joint_names)
        where = f" {bvh_path}" if bvh_path is not None else " the BVH"
        for k, j in self.keypoints.items():
            if j not in names:
                raise ConfigError(
                    f"keypoint {k!r} maps to joint {j!r}, which is not in{where}", self.path, _map_line(self, k)
                )
        for j in self.rest_rotation:
            if j not in names:
                raise ConfigError(
                    f"[rest_rotation] names joint {j!r}, which is not in{where}", self.path, _map_line(self, j)
                )


def _map_line(skel: SkeletonMap, key: str) -> int | None:
    if skel.path is None:
        return None
    try:
        return _key_line(skel.path.read_text(encoding="utf-8"), key)
    except OSError:
        return None


def available(search_dir: str | Path | None = None) -> list[str]:
    return SkeletonMap.available(search_dir)


def load(name_or_path: str | Path, search_dir: str | Path | None = None) -> SkeletonMap:
    return SkeletonMap.load(name_or_path, search_dir)


def detect(
    joint_names: Iterable[str], path_for_errors: str | Path | None = None, search_dir: str | Path | None = None
) -> SkeletonMap:
    return SkeletonMap.detect(joint_names, path_for_errors, search_dir)


# ---------------------------------------------------------------------- keypoints


@dataclass
class Keypoints:
    """Canonical keypoint trajectories, metres, world Z up.

    ``names`` follows :data:`KEYPOINTS` order (optional ones may be absent).
    ``rot`` holds the orientation of each keypoint's BVH joint frame (world axes),
    corrected by the map's ``rest_rotation``. The shipped maps align only the
    pelvis frame (x forward, y left, z up); other keypoint frames are the
    skeleton's own, so build body frames from positions where possible.
    """

    names: list[str]
    pos: np.ndarray  # (T, K, 3)
    fps: float
    source: Path
    skeleton: str
    rot: np.ndarray | None = None  # (T, K, 3, 3)

    @property
    def num_frames(self) -> int:
        return int(self.pos.shape[0])

    def __contains__(self, name: object) -> bool:
        return name in self.names

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no keypoint {name!r} (skeleton {self.skeleton}, {self.source})") from None

    def get(self, name: str) -> np.ndarray:
        """Trajectory ``(T, 3)`` of one keypoint."""
        return self.pos[:, self.index(name)]


def extract_keypoints(motion: Motion, skel: SkeletonMap) -> Keypoints:
    """Keypoint positions (and joint frames) from a motion read with ``skel``'s unit and up axis."""
    skel.check_joints(motion.names, motion.path)
    C = Y_UP_TO_Z_UP if motion.up == "y" else np.eye(3)
    names = [k for k in KEYPOINTS if k in skel.keypoints]
    T = motion.num_frames
    pos = np.empty((T, len(names), 3))
    rot = np.empty((T, len(names), 3, 3))
    for i, k in enumerate(names):
        j = motion.index(skel.keypoints[k])
        R = motion.rotations[:, j]
        p = motion.positions[:, j]
        if k in skel.offsets:
            off = C @ (np.asarray(skel.offsets[k]) * motion.scale)
            p = p + R @ off
        fix = skel.rest_rotation.get(skel.keypoints[k])
        if fix is not None:
            R = R @ (C @ euler_to_matrix(np.deg2rad(np.asarray(fix)), "XYZ") @ C.T)
        pos[:, i] = p
        rot[:, i] = R
    return Keypoints(names=names, pos=pos, fps=motion.fps, source=motion.path, skeleton=skel.name, rot=rot)


def recorded_name(skel: SkeletonMap) -> str:
    """What a clip records as its ``skeleton``: a built-in map's name, else the map file's path (relative to the
    project root when inside it, else absolute), so that ``validate`` and ``view`` find a user's map again."""
    from motionkit.paths import PROJECT_ROOT

    if skel.path is None:
        return skel.name
    p = Path(skel.path).resolve()
    if p.parent == Path(skeletons_dir()).resolve():
        return skel.name
    try:
        return str(p.relative_to(PROJECT_ROOT))
    except ValueError:
        return str(p)


def recorded_map(recorded: str) -> str | Path | None:
    """A clip's recorded ``skeleton`` as :func:`load_motion` takes it: None for none recorded (detect from the
    joint names), a built-in name as is, a map file's path as written or else relative to the project root."""
    from motionkit.paths import PROJECT_ROOT

    if not recorded:
        return None
    if not (recorded.endswith(".toml") or "/" in recorded or "\\" in recorded):
        return recorded
    p = Path(recorded)
    if not p.is_file() and not p.is_absolute() and (PROJECT_ROOT / p).is_file():
        return PROJECT_ROOT / p
    return p


def load_motion(
    path: str | Path,
    skeleton: str | Path | None = None,
    search_dir: str | Path | None = None,
    check_height: bool = True,
) -> tuple[Motion, SkeletonMap]:
    """Read a BVH with its skeleton map: detected from the joint names unless ``skeleton`` is given."""
    path = Path(path)
    names = read_bvh_joint_names(path)
    if skeleton is None:
        skel = SkeletonMap.detect(names, path, search_dir)
    else:
        skel = SkeletonMap.load(skeleton, search_dir)
    skel.check_joints(names, path)
    motion = read_bvh(path, scale=skel.scale, up=skel.up, check_height=False)
    if check_height:
        try:
            check_body_height(motion)
        except BVHError as e:
            raise BVHError(f"{e.message} (unit {skel.unit!r} from skeleton map {skel.path})", e.path, e.line) from None
    return motion, skel


def keypoint_report(kp: Keypoints) -> dict[str, float]:
    """Numbers to eyeball when writing a skeleton map (docs/skeletons.md, "Check it").

    Means over the clip, metres: ``thigh``/``shin``/``upper_arm``/``forearm`` (left
    side), ``hip_width``, ``shoulder_width``, ``pelvis_to_head``; ``lowest_foot_z``
    (toes and ankles, whole clip); ``pelvis_above_floor`` (pelvis z minus that);
    ``left_is_left`` (fraction of frames where the left hip is on the left of the
    feet's forward direction, ankle to toe summed over both feet; ~1, a mirrored
    map gives ~0).
    """

    def d(a: str, b: str) -> float:
        return float(np.linalg.norm(kp.get(a) - kp.get(b), axis=-1).mean())

    z = kp.pos[..., 2]
    feet = [kp.index(n) for n in ("left_toe", "right_toe", "left_ankle", "right_ankle")]
    lowest = float(z[:, feet].min())
    fwd = kp.get("left_toe") - kp.get("left_ankle") + kp.get("right_toe") - kp.get("right_ankle")
    left = kp.get("left_hip") - kp.get("right_hip")
    return {
        "thigh": d("left_hip", "left_knee"),
        "shin": d("left_knee", "left_ankle"),
        "upper_arm": d("left_shoulder", "left_elbow"),
        "forearm": d("left_elbow", "left_wrist"),
        "hip_width": d("left_hip", "right_hip"),
        "shoulder_width": d("left_shoulder", "right_shoulder"),
        "pelvis_to_head": d("pelvis", "head"),
        "lowest_foot_z": lowest,
        "pelvis_above_floor": float((z[:, kp.index("pelvis")] - lowest).mean()),
        "left_is_left": float(np.mean(np.cross(fwd, left)[:, 2] > 0)),
    }

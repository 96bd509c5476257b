"""The quality report of one clip (:class:`QualityReport`, JSON-able) and the document of many."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from motionkit.quality.thresholds import Thresholds

@dataclass
class QualitySeries:
    """Per-frame arrays behind a report (for plots and the viewer; not serialised)."""

    sole_z: np.ndarray  # (T, 2) m, lowest sole point of each foot
    sole_centre: np.ndarray  # (T, 2, 3) m, mean of each foot's sole points, world
    foot_speed: np.ndarray  # (T, 2) m/s, horizontal speed of the sole centre (central differences)
    # (T, 2) m/s, the skating check's speed of the sole points on the floor over t -> t + 1 (NaN where the
    # foot has no sole point within the contact height at both ends, and at the last frame)
    floor_speed: np.ndarray
    contact: np.ndarray  # (T, 2) bool, clip.foot_contact
    intended: np.ndarray  # (T, 2) bool, the skating check's labels: clip.source_contact (foot_contact without it)
    penetration: np.ndarray  # (T,) m, deepest sole point or collision geom below the floor (>= 0)
    self_collision: np.ndarray  # (T,) m, deepest counted self-contact (>= 0)
    jerk_spikes: list[int]  # frames of jerk spike events


@dataclass
class QualityReport:
    """Every metric of one clip, the verdict and why. ``to_dict()`` is JSON-able.

    Units: metres, radians, seconds. Frame indices are 0-based. ``*_frame`` of a
    velocity refers to the interval frame -> frame + 1. Intervals are half-open
    ``[start, end)`` frame ranges.
    """

    clip: str
    robot: str
    path: str | None
    frames: int
    fps: float
    duration: float
    passed: bool
    reasons: list[str]
    checks: dict[str, bool]  # check -> passed
    # foot skating: horizontal speed of the sole points on the floor while in contact (m/s), per foot
    skating_mean: dict[str, float]
    skating_p95: dict[str, float]
    skating_max: dict[str, float]
    skating_samples: dict[str, int]
    # which labels the skating check used: "source_contact" (the source motion's, the intended contact)
    # or "foot_contact" (a clip file without source_contact; see notes)
    skating_contact: str
    # ground penetration (m, >= 0)
    penetration_max: float
    penetration_sole_max: float
    penetration_geom_max: float
    penetration_frame_share: float
    penetration_worst_frame: int | None
    penetration_worst_body: str | None
    # self-collision
    self_collision_max_depth: float
    self_collision_frame_share: float
    self_collision_pairs: list[dict[str, Any]]  # {"bodies": [a, b], "frames": n, "max_depth": m}
    self_collision_ignored_pairs: list[list[str]]
    # joint limits
    joint_limit_violations: int
    joint_limit_min_margin: float | None
    joint_limit_min_margin_joint: str | None
    joint_limit_min_margin_frame: int | None
    joint_limit_violations_by_joint: dict[str, int]
    joint_limit_saturated_frames: dict[str, int]  # joint -> frames exactly on a limit (|margin| <= tolerance)
    # smoothness (finite differences at the clip's fps)
    peak_joint_velocity: float
    peak_joint_velocity_joint: str | None
    peak_joint_velocity_frame: int | None
    peak_joint_acceleration: float
    peak_joint_acceleration_joint: str | None
    peak_joint_acceleration_frame: int | None
    peak_joint_jerk: float
    peak_joint_jerk_joint: str | None
    peak_joint_jerk_frame: int | None
    jerk_spike_frames: list[int]
    # IK and closed chains
    ik_residual_mean: dict[str, float]
    ik_residual_max: dict[str, float]
    ik_residual_rot_mean: dict[str, float]  # rad, when the clip stores ik_residual_rot
    ik_residual_rot_max: dict[str, float]
    constraint_residual_max: float
    # stored arrays vs qpos
    consistency_error: float
    consistency_worst: str | None
    # gait
    contact_intervals: dict[str, list[list[int]]]
    duty_factor: dict[str, float]
    steps: int
    cadence: float | None  # steps/min
    forward_speed: float  # m/s, mean root velocity along the heading
    root_travel: float  # m, horizontal distance between the root's first and last position
    # frames beyond the threshold of each *failing* check: {check: [[start, end), ...]}
    flagged_frames: dict[str, list[list[int]]]
    # style fidelity against the scaled source motion (motionkit.style; {} without a source)
    style: dict[str, Any] = field(default_factory=dict)
    # remarks that are not failures (e.g. which labels a check fell back to)
    notes: list[str] = field(default_factory=list)
    series: QualitySeries | None = field(default=None, repr=False, compare=False)

    @property
    def failed_frames(self) -> np.ndarray:
        """Sorted frames flagged by any check."""
        out: set[int] = set()
        for runs in self.flagged_frames.values():
            for s, e in runs:
                out.update(range(s, e))
        return np.array(sorted(out), dtype=int)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _jsonable(getattr(self, f.name)) for f in fields(self) if f.name != "series"}


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


def report_document(reports: list[QualityReport], thresholds: Thresholds) -> dict[str, Any]:
    """The JSON document `motionkit validate --report` writes."""
    from motionkit import __version__

    return {
        "schema": "motionkit.quality_report",
        "schema_version": 1,
        "motionkit_version": __version__,
        "thresholds": thresholds.to_dict(),
        "summary": {
            "clips": len(reports),
            "passed": sum(r.passed for r in reports),
            "failed": sum(not r.passed for r in reports),
        },
        "clips": [r.to_dict() for r in reports],
    }

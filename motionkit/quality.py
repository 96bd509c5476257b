"""Quality metrics of retargeted clips: what `motionkit validate` reports.

:func:`evaluate_clip` poses the robot's MuJoCo model (``spec.ik_model`` plus a
floor plane at z = 0) at every frame of a :class:`~motionkit.clip.RobotClip`
and measures foot skating, ground penetration (sole points and every collision
geom), self-collision, joint-limit violations, smoothness (velocity,
acceleration, jerk and jerk spikes), IK and closed-chain residuals, the gait
(contact pattern, duty factor, cadence, forward speed) and the consistency of
the stored arrays with ``qpos``. Each check compares against a
:class:`Thresholds` value (defaults in ``motionkit/config/quality.toml``) and a
failing check adds a reason that states its threshold. Definitions, units and
defaults: ``docs/quality.md``.
"""

from __future__ import annotations

import fnmatch
import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import h5py
import mujoco
import numpy as np

from motionkit import rotations as R
from motionkit.clip import SCHEMA, RobotClip, read_clip
from motionkit.errors import ConfigError, MotionkitError, SchemaError
from motionkit.retarget.pipeline import equality_residual, sole_heights
from motionkit.retarget.post import floor_point_speed
from motionkit.robot import RobotSpec

SIDES = ("left", "right")
FLOOR_GEOM = "mk_quality_floor"
MAD_TO_SIGMA = 1.4826  # MAD of a normal distribution times this is its standard deviation

# --------------------------------------------------------------------------- thresholds

# [table] -> key -> type; the Thresholds field is "<table>_<key>".
_THRESHOLD_KEYS: dict[str, dict[str, type]] = {
    "penetration": {"max_depth": float, "tolerance": float},
    "skating": {"max_p95": float},
    "self_collision": {"max_depth": float, "tolerance": float, "ignore_nominal_contacts": bool},
    "joint_limits": {"max_violations": int, "tolerance": float},
    "smoothness": {"max_joint_velocity": float, "spike_k": float, "spike_floor": float, "max_spikes": int},
    "ik": {"max_residual_mean": float, "max_constraint_residual": float},
    "consistency": {"max_error": float},
    "clip": {"min_duration": float},
    "locomotion": {"skills": list, "min_speed": float},
}


@dataclass(frozen=True)
class Thresholds:
    """Pass/fail limits of every check. Build with :meth:`default` or :meth:`load`."""

    penetration_max_depth: float
    penetration_tolerance: float
    skating_max_p95: float
    self_collision_max_depth: float
    self_collision_tolerance: float
    self_collision_ignore_nominal_contacts: bool
    joint_limits_max_violations: int
    joint_limits_tolerance: float
    smoothness_max_joint_velocity: float
    smoothness_spike_k: float
    smoothness_spike_floor: float
    smoothness_max_spikes: int
    ik_max_residual_mean: float
    ik_max_constraint_residual: float
    consistency_max_error: float
    clip_min_duration: float
    locomotion_skills: tuple[str, ...]
    locomotion_min_speed: float

    @classmethod
    def default(cls) -> "Thresholds":
        """The packaged defaults (``motionkit/config/quality.toml``)."""
        ref = resources.files("motionkit").joinpath("config/quality.toml")
        return cls._from_tables({}, _parse_toml(ref.read_text(), Path(str(ref))), Path(str(ref)), complete=True)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Thresholds":
        """Defaults, overridden by the tables of a user file (unknown keys are an error)."""
        base = cls.default()
        if path is None:
            return base
        path = Path(path)
        if not path.is_file():
            raise ConfigError("thresholds file not found", path)
        tables = _parse_toml(path.read_text(), path)
        return cls._from_tables(base.to_dict(), tables, path, complete=False)

    @classmethod
    def _from_tables(cls, base: dict, tables: dict, path: Path, complete: bool) -> "Thresholds":
        values = {f"{t}_{k}": v for t, kv in base.items() for k, v in kv.items()}
        unknown = sorted(set(tables) - set(_THRESHOLD_KEYS))
        if unknown:
            raise ConfigError(f"unknown threshold tables {unknown} (known: {', '.join(_THRESHOLD_KEYS)})", path)
        for table, kv in tables.items():
            if not isinstance(kv, dict):
                raise ConfigError(f"'{table}' must be a table ([{table}])", path)
            known = _THRESHOLD_KEYS[table]
            bad = sorted(set(kv) - set(known))
            if bad:
                raise ConfigError(f"[{table}]: unknown keys {bad} (known: {', '.join(known)})", path)
            for key, value in kv.items():
                values[f"{table}_{key}"] = _coerce(value, known[key], f"[{table}] {key}", path)
        missing = [f.name for f in fields(cls) if f.name not in values]
        if missing and complete:
            raise ConfigError(f"missing threshold keys {missing}", path)
        return cls(**values)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Nested like the TOML file: {table: {key: value}}."""
        return {t: {k: getattr(self, f"{t}_{k}") for k in keys} for t, keys in _THRESHOLD_KEYS.items()}


def _parse_toml(text: str, path: Path) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"invalid TOML: {e}", path) from None


def _coerce(value: Any, kind: type, what: str, path: Path) -> Any:
    if kind is list:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{what} must be a list of strings, got {value!r}", path)
        return tuple(value)
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{what} must be true or false, got {value!r}", path)
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{what} must be a number, got {value!r}", path)
    if kind is int and (not float(value).is_integer()):
        raise ConfigError(f"{what} must be a whole number, got {value!r}", path)
    if not math.isfinite(value) or value < 0:
        raise ConfigError(f"{what} must be finite and >= 0, got {value!r}", path)
    return int(value) if kind is int else float(value)


# --------------------------------------------------------------------------- report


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


# --------------------------------------------------------------------------- model context


@dataclass
class _Context:
    model: mujoco.MjModel
    floor: int  # geom id
    feet: list[int]  # body ids, left/right
    points: list[np.ndarray]  # sole points per foot, body frame
    excluded: set[tuple[int, int]]  # body pairs never counted as self-collision (parent-child, same weld)
    nominal: set[tuple[int, int]]  # body pairs in contact at the nominal pose


_CONTEXTS: dict[int, tuple[RobotSpec, _Context]] = {}


def _context(spec: RobotSpec) -> _Context:
    hit = _CONTEXTS.get(id(spec))
    if hit is not None and hit[0] is spec:
        return hit[1]
    ms = spec.build_spec(with_targets=True)
    allbits = 0x7FFFFFFF
    ms.worldbody.add_geom(
        name=FLOOR_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 1.0],
        contype=allbits, conaffinity=allbits, group=5,
    )
    m = ms.compile()
    floor = m.geom(FLOOR_GEOM).id
    excluded = set()
    for b in range(1, m.nbody):
        p = int(m.body_parentid[b])
        if p > 0:
            excluded.add((min(b, p), max(b, p)))
    ctx = _Context(
        model=m, floor=floor,
        feet=[m.body(spec.feet[s].body).id for s in SIDES],
        points=[np.asarray(spec.feet[s].points, dtype=float) for s in SIDES],
        excluded=excluded, nominal=set(),
    )
    d = mujoco.MjData(m)
    d.qpos[:] = spec.nominal_qpos(m)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_collision(m, d)
    for (b1, b2), dist in _self_contacts(ctx, d):
        if dist < 0:
            ctx.nominal.add((b1, b2))
    _CONTEXTS[id(spec)] = (spec, ctx)
    return ctx


def _self_contacts(ctx: _Context, d: mujoco.MjData) -> list[tuple[tuple[int, int], float]]:
    """(body pair, dist) of every contact between two robot bodies, excluded pairs dropped."""
    m = ctx.model
    n = d.ncon
    if n == 0:
        return []
    geom = d.contact.geom[:n]
    dist = d.contact.dist[:n]
    out = []
    weld = m.body_weldid
    for (g1, g2), dd in zip(geom, dist):
        if g1 == ctx.floor or g2 == ctx.floor:
            continue
        b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
        pair = (min(b1, b2), max(b1, b2))
        if b1 == b2 or weld[b1] == weld[b2] or pair in ctx.excluded:
            continue
        out.append((pair, float(dd)))
    return out


def check_compatible(clip: RobotClip, spec: RobotSpec, path: str | Path | None = None) -> None:
    """Raise :class:`SchemaError` unless ``clip`` was made for this robot model."""
    m = spec.ik_model
    if clip.robot != spec.name:
        raise SchemaError(f"clip is for robot '{clip.robot}', not '{spec.name}'", path)
    if clip.qpos.shape[1] != m.nq:
        raise SchemaError(f"qpos has {clip.qpos.shape[1]} columns but robot {spec.name} has nq = {m.nq}", path)
    want = model_joints(m)
    if tuple(clip.joint_names) != want:
        raise SchemaError(
            f"joint_names ({len(clip.joint_names)}) do not match the {len(want)} hinge/slide joints of robot "
            f"{spec.name} in qpos order", path,
        )


def model_joints(m: mujoco.MjModel) -> tuple[str, ...]:
    """Hinge and slide joints of ``m`` in qpos order (the clip's joint_pos columns)."""
    kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    return tuple(m.joint(i).name for i in range(m.njnt) if int(m.jnt_type[i]) in kinds)


# --------------------------------------------------------------------------- helpers


def runs(flags: np.ndarray) -> list[list[int]]:
    """Half-open [start, end) intervals where ``flags`` is true."""
    f = np.asarray(flags, dtype=bool).astype(np.int8)
    if f.size == 0:
        return []
    edges = np.diff(np.concatenate([[0], f, [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    return [[int(s), int(e)] for s, e in zip(starts, ends)]


@dataclass(frozen=True)
class GaitStats:
    """Contact-pattern statistics of a two-foot trajectory (:func:`gait_statistics`).

    ``duty_factor``: share of frames each foot is in contact; ``steps``: touchdowns
    (either foot); ``cadence``: touchdowns a minute between the first and the last
    (None with fewer than 2); ``stance_s``/``swing_s``: mean duration (s) of
    complete contact / air phases (not touching the ends), None when there is none;
    ``double_support``, ``flight``: share of frames with both / no feet down.
    """

    duty_factor: tuple[float, float]
    steps: int
    cadence: float | None
    stance_s: float | None
    swing_s: float | None
    double_support: float
    flight: float

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _jsonable(getattr(self, f.name)) for f in fields(self)}


def lifted_contact(contact: np.ndarray, sole_height: np.ndarray, clearance: float) -> np.ndarray:
    """Contact with a height hysteresis: an air phase of a foot counts only if its sole rose above
    ``clearance`` (m) in it; shorter lifts (contact flicker of a foot that slides or vibrates on the
    floor) are filled in as contact. ``contact``, ``sole_height``: ``(T, 2)``."""
    c = np.array(contact, dtype=bool)
    h = np.asarray(sole_height, dtype=float)
    if h.shape != c.shape:
        raise ValueError(f"sole_height must have the contact's shape {c.shape}, got {h.shape}")
    for i in range(c.shape[1]):
        for s, e in runs(~c[:, i]):
            if not np.any(h[s:e, i] > clearance):
                c[s:e, i] = True
    return c


def gait_statistics(contact: np.ndarray, fps: float, sole_height: np.ndarray | None = None,
                    clearance: float | None = None) -> GaitStats:
    """:class:`GaitStats` of ``contact`` ``(T, 2)`` booleans (left, right) sampled at ``fps``.

    With ``sole_height`` ``(T, 2)`` (m, lowest sole point above the floor) and ``clearance`` (robot.toml
    ``[gait] step_clearance``) a step counts only after the sole has lifted clear of the floor
    (:func:`lifted_contact`); without them every contact onset is a touchdown.
    """
    c = np.asarray(contact, dtype=bool)
    if c.ndim != 2 or c.shape[1] != 2 or len(c) == 0:
        raise ValueError(f"contact must be (T, 2) booleans, got shape {c.shape}")
    if sole_height is not None:
        if clearance is None:
            raise ValueError("gait_statistics: sole_height needs a clearance")
        c = lifted_contact(c, sole_height, clearance)
    onsets = np.sort(np.concatenate([np.flatnonzero(~c[:-1, i] & c[1:, i]) + 1 for i in range(2)]))
    cadence = float((onsets.size - 1) / ((onsets[-1] - onsets[0]) / fps) * 60.0) \
        if onsets.size >= 2 and onsets[-1] > onsets[0] else None

    def inner(flags: np.ndarray) -> list[int]:  # lengths of the runs that start and end inside the trajectory
        return [e - s for s, e in runs(flags) if s > 0 and e < len(flags)]

    stance = sum((inner(c[:, i]) for i in range(2)), [])
    swing = sum((inner(~c[:, i]) for i in range(2)), [])
    return GaitStats(
        duty_factor=(float(c[:, 0].mean()), float(c[:, 1].mean())), steps=int(onsets.size), cadence=cadence,
        stance_s=float(np.mean(stance)) / fps if stance else None,
        swing_s=float(np.mean(swing)) / fps if swing else None,
        double_support=float((c[:, 0] & c[:, 1]).mean()), flight=float((~c[:, 0] & ~c[:, 1]).mean()))


def compared(value: float, limit: float, decimals: int) -> tuple[str, str]:
    """``value`` and ``limit`` printed with at least ``decimals`` decimals and as many more (up to
    9) as it takes for the two to differ, so that "x > limit" never reads "0.100 > 0.100"."""
    for d in range(decimals, 10):
        a, b = f"{value:.{d}f}", f"{limit:.{d}f}"
        if a != b:
            return a, b
    return f"{value:.{decimals}f}", f"{limit:.{decimals}f}"


def _argmax2(a: np.ndarray) -> tuple[float, int | None, int | None]:
    """(max, row, column) of |a|; (0, None, None) when empty."""
    if a.size == 0:
        return 0.0, None, None
    t, j = np.unravel_index(int(np.argmax(np.abs(a))), a.shape)
    return float(abs(a[t, j])), int(t), int(j)


def jerk_spikes(q: np.ndarray, fps: float, k: float, floor: float) -> tuple[list[int], np.ndarray]:
    """Frames of jerk spike events in a (T, J) trajectory, and the (T-3, J) jerk.

    Jerk sample i is the third difference of frames i..i+3 times fps^3 (centred
    between frames i+1 and i+2). It spikes when |jerk - median| exceeds both
    ``k`` robust standard deviations (1.4826 * MAD) of its joint over the clip
    and the absolute ``floor``, and the acceleration flips sign on consecutive
    frames there (+, -, +: the signature of jitter rather than fast but smooth
    motion). Frames i+1 and i+2 of each spiking sample are
    marked; each run of marked frames is one event, reported at the frame where
    the acceleration (second difference) of the most-spiking joint peaks, so a
    one-frame glitch is reported at that frame.
    """
    T = q.shape[0]
    if T < 4 or q.shape[1] == 0:
        return [], np.zeros((max(T - 3, 0), q.shape[1]))
    jerk = np.diff(q, n=3, axis=0) * fps**3
    acc = np.diff(q, n=2, axis=0) * fps**2  # acc[i] is centred at frame i + 1
    med = np.median(jerk, axis=0)
    sigma = MAD_TO_SIGMA * np.median(np.abs(jerk - med), axis=0)
    limit = np.maximum(k * sigma, floor)
    ratio = np.abs(jerk - med) / np.maximum(limit, 1e-12)  # (T-3, J)
    # Jitter, not motion: a glitch makes the acceleration flip sign on consecutive
    # frames (+, -, +); natural gait, however fast, does not at the frame rate.
    alt = np.zeros((T, q.shape[1]), dtype=bool)
    if T >= 5:
        a = acc  # acc[i] centred at frame i + 1
        alt[2:-2] = (a[1:-1] * a[:-2] < 0) & (a[1:-1] * a[2:] < 0)
    spiking = (ratio > 1.0) & (alt[1:-2] | alt[2:-1])
    marked = np.zeros(T, dtype=bool)
    any_spike = spiking.any(axis=1)
    marked[1:-2] |= any_spike
    marked[2:-1] |= any_spike
    events = []
    for s, e in runs(marked):
        lo, hi = max(s - 2, 0), min(e - 1, len(ratio))  # jerk samples touching frames s..e-1
        j = int(np.unravel_index(int(np.argmax(ratio[lo:hi])), ratio[lo:hi].shape)[1])
        frames = np.arange(max(s, 1), min(e, T - 1))
        if len(frames) == 0:
            events.append(int(s))
            continue
        events.append(int(frames[np.argmax(np.abs(acc[frames - 1, j]))]))
    return events, jerk


# --------------------------------------------------------------------------- evaluation


def evaluate_clip(
    clip: RobotClip,
    spec: RobotSpec,
    thresholds: Thresholds | None = None,
    *,
    path: str | Path | None = None,
    source: Any = None,
) -> QualityReport:
    """All metrics of ``clip`` on ``spec``'s model, checked against ``thresholds``.

    ``path`` only names the file in the report and in errors. ``source``, a
    :class:`motionkit.style.SourceStyle` (:func:`motionkit.style.load_source`),
    adds the style figures against the source motion.
    """
    thr = thresholds or Thresholds.default()
    check_compatible(clip, spec, path)
    ctx = _context(spec)
    m = ctx.model
    d = mujoco.MjData(m)
    T = clip.num_frames
    fps = float(clip.fps)
    body_name = lambda b: m.body(int(b)).name  # noqa: E731

    # ---- per-frame kinematics and collisions
    sole_z = np.empty((T, 2))
    centre = np.empty((T, 2, 3))
    soles = [np.empty((T, len(ctx.points[i]), 3)) for i in range(2)]
    feet_pos = np.empty((T, 2, 3))
    geom_pen = np.zeros(T)
    geom_pen_body = np.full(T, -1)
    self_depth = np.zeros(T)
    cres = np.zeros(T)
    pair_frames: dict[tuple[int, int], int] = {}
    pair_depth: dict[tuple[int, int], float] = {}
    ignored = ctx.nominal if thr.self_collision_ignore_nominal_contacts else set()
    for t in range(T):
        d.qpos[:] = clip.qpos[t]
        mujoco.mj_kinematics(m, d)
        sole_z[t] = sole_heights(spec, m, d)
        for i, b in enumerate(ctx.feet):
            Rb = d.xmat[b].reshape(3, 3)
            soles[i][t] = d.xpos[b] + ctx.points[i] @ Rb.T
            centre[t, i] = soles[i][t].mean(axis=0)
            feet_pos[t, i] = d.xpos[b]
        mujoco.mj_collision(m, d)
        n = d.ncon
        if n:
            geom = d.contact.geom[:n]
            dist = d.contact.dist[:n]
            on_floor = (geom[:, 0] == ctx.floor) | (geom[:, 1] == ctx.floor)
            if on_floor.any():
                k = int(np.argmin(np.where(on_floor, dist, np.inf)))
                if dist[k] < 0:
                    geom_pen[t] = -dist[k]
                    other = geom[k, 1] if geom[k, 0] == ctx.floor else geom[k, 0]
                    geom_pen_body[t] = m.geom_bodyid[other]
            seen: dict[tuple[int, int], float] = {}
            for pair, dd in _self_contacts(ctx, d):
                if pair in ignored or dd >= 0:
                    continue
                seen[pair] = max(seen.get(pair, 0.0), -dd)
            for pair, depth in seen.items():
                self_depth[t] = max(self_depth[t], depth)
                pair_depth[pair] = max(pair_depth.get(pair, 0.0), depth)
                if depth > thr.self_collision_tolerance:
                    pair_frames[pair] = pair_frames.get(pair, 0) + 1
        if m.neq:
            cres[t] = equality_residual(m, d)

    checks: dict[str, bool] = {}
    reasons: list[str] = []
    notes: list[str] = []
    flagged: dict[str, list[list[int]]] = {}

    def fail(check: str, reason: str) -> None:
        checks[check] = False
        reasons.append(reason)

    # ---- ground penetration
    sole_pen = np.maximum(-sole_z.min(axis=1), 0.0)
    pen = np.maximum(sole_pen, geom_pen)
    worst_t = int(np.argmax(pen))
    pen_max = float(pen[worst_t])
    if pen_max > 1e-9:
        if sole_pen[worst_t] >= geom_pen[worst_t]:
            side = int(np.argmin(sole_z[worst_t]))
            worst_body = spec.feet[SIDES[side]].body
        else:
            worst_body = body_name(geom_pen_body[worst_t])
    else:
        worst_body = None
    pen_share = float(np.mean(pen > thr.penetration_tolerance))
    checks["penetration"] = True
    flagged["penetration"] = runs(pen > thr.penetration_max_depth)
    if pen_max > thr.penetration_max_depth:
        a, b = compared(pen_max * 1e3, thr.penetration_max_depth * 1e3, 1)
        fail("penetration", f"ground penetration {a} mm > {b} mm "
             f"(penetration.max_depth) at frame {worst_t} ({worst_body}); {pen_share:.0%} of frames below the floor")

    # ---- foot skating
    # the speed of the sole points on the floor (a foot rolling over heel or toe reads ~0), over the
    # intervals the source (human) has the foot in contact and the robot foot has a sole point within
    # [gait] contact_height at both ends: the intended contact. Not the robot's physical foot_contact
    # labels, which leave a sliding foot out by construction (a check that could never fail).
    contact = np.asarray(clip.foot_contact, dtype=bool)
    if clip.source_contact is not None:
        intended = np.asarray(clip.source_contact, dtype=bool)
        skating_contact = "source_contact"
    else:
        intended = contact
        skating_contact = "foot_contact"
        notes.append("skating judged on foot_contact: the clip file has no source_contact (written before "
                     "2026-12-18, or simulated motion); on physical labels a sliding foot is not counted")
    step = np.zeros((max(T - 1, 0), 2))
    floor = np.zeros((max(T - 1, 0), 2), dtype=bool)
    for i in range(2):
        step[:, i], floor[:, i] = floor_point_speed(soles[i], fps, spec.contact_height)
    sk_mean, sk_p95, sk_max, sk_n = {}, {}, {}, {}
    skate_flags = np.zeros(T, dtype=bool)
    for i, side in enumerate(SIDES):
        both = intended[:-1, i] & intended[1:, i] & floor[:, i]
        v = step[both, i]
        sk_n[side] = int(v.size)
        sk_mean[side] = float(v.mean()) if v.size else 0.0
        sk_p95[side] = float(np.percentile(v, 95)) if v.size else 0.0
        sk_max[side] = float(v.max()) if v.size else 0.0
        skate_flags[:-1] |= both & (step[:, i] > thr.skating_max_p95)
    checks["skating"] = True
    flagged["skating"] = runs(skate_flags)
    worst_side = max(SIDES, key=lambda s: sk_p95[s])
    if sk_p95[worst_side] > thr.skating_max_p95:
        a, b = compared(sk_p95[worst_side], thr.skating_max_p95, 3)
        fail("skating", f"foot skating: {worst_side} foot p95 {a} m/s > {b} m/s (skating.max_p95)")

    # ---- self-collision
    sc_share = float(np.mean(self_depth > thr.self_collision_tolerance))
    sc_max = float(self_depth.max()) if T else 0.0
    pairs = sorted(pair_depth, key=lambda p: -pair_depth[p])
    sc_pairs = [
        {"bodies": [body_name(a), body_name(b)], "frames": pair_frames.get((a, b), 0),
         "max_depth": pair_depth[(a, b)]}
        for a, b in pairs
    ]
    checks["self_collision"] = True
    flagged["self_collision"] = runs(self_depth > thr.self_collision_max_depth)
    if sc_max > thr.self_collision_max_depth:
        a, b = sc_pairs[0]["bodies"]
        va, vb = compared(sc_max * 1e3, thr.self_collision_max_depth * 1e3, 1)
        fail("self_collision", f"self-collision {va} mm > {vb} mm "
             f"(self_collision.max_depth), worst pair {a} / {b}")

    # ---- joint limits
    names = list(clip.joint_names)
    q = np.asarray(clip.joint_pos, dtype=float)
    lim = spec.joint_limits(names)
    limited = np.isfinite(lim).all(axis=1)
    margin = np.minimum(q - lim[:, 0], lim[:, 1] - q)[:, limited]
    lim_names = [n for n, ok in zip(names, limited) if ok]
    viol = margin < -thr.joint_limits_tolerance
    n_viol = int(viol.sum())
    by_joint = {lim_names[j]: int(c) for j, c in enumerate(viol.sum(axis=0)) if c}
    riding = np.abs(margin) <= thr.joint_limits_tolerance
    saturated = {lim_names[j]: int(c) for j, c in enumerate(riding.sum(axis=0)) if c}
    if margin.size:
        t_m, j_m = np.unravel_index(int(np.argmin(margin)), margin.shape)
        min_margin, min_joint, min_frame = float(margin[t_m, j_m]), lim_names[j_m], int(t_m)
    else:
        min_margin, min_joint, min_frame = None, None, None
    checks["joint_limits"] = True
    flagged["joint_limits"] = runs(viol.any(axis=1)) if viol.size else []
    if n_viol > thr.joint_limits_max_violations:
        fail("joint_limits", f"{n_viol} joint-limit violations > {thr.joint_limits_max_violations} "
             f"(joint_limits.max_violations); worst {min_joint} {min_margin:+.3f} rad at frame {min_frame}")

    # ---- smoothness
    vel = np.diff(q, axis=0) * fps
    acc = np.diff(q, n=2, axis=0) * fps**2
    pv, pv_t, pv_j = _argmax2(vel)
    pa, pa_t, pa_j = _argmax2(acc)
    spikes, jerk = jerk_spikes(q, fps, thr.smoothness_spike_k, thr.smoothness_spike_floor)
    pj, pj_t, pj_j = _argmax2(jerk)
    checks["joint_velocity"] = True
    flagged["joint_velocity"] = runs(np.concatenate([(np.abs(vel) > thr.smoothness_max_joint_velocity).any(axis=1),
                                                    [False]])) if vel.size else []
    if pv > thr.smoothness_max_joint_velocity:
        a, b = compared(pv, thr.smoothness_max_joint_velocity, 1)
        fail("joint_velocity", f"peak joint velocity {a} rad/s > {b} rad/s "
             f"(smoothness.max_joint_velocity): {names[pv_j]} at frame {pv_t}")
    checks["jerk_spikes"] = True
    flagged["jerk_spikes"] = [[f, f + 1] for f in spikes]
    if len(spikes) > thr.smoothness_max_spikes:
        shown = ", ".join(map(str, spikes[:8])) + (", ..." if len(spikes) > 8 else "")
        fail("jerk_spikes", f"{len(spikes)} jerk spikes > {thr.smoothness_max_spikes} (smoothness.max_spikes) "
             f"at frames {shown}")

    # ---- IK and closed-chain residuals
    res = np.asarray(clip.ik_residual, dtype=float)
    ik_mean = {n: float(res[:, k].mean()) for k, n in enumerate(clip.target_names)}
    ik_max = {n: float(res[:, k].max()) for k, n in enumerate(clip.target_names)}
    checks["ik_residual"] = True
    flagged["ik_residual"] = runs((res > thr.ik_max_residual_mean).any(axis=1)) if res.size else []
    bad_targets = [n for n, v in ik_mean.items() if v > thr.ik_max_residual_mean]
    if bad_targets:
        worst = max(bad_targets, key=lambda n: ik_mean[n])
        a, b = compared(ik_mean[worst], thr.ik_max_residual_mean, 3)
        fail("ik_residual", f"IK residual mean {a} m > {b} m "
             f"(ik.max_residual_mean) for target(s) {', '.join(bad_targets)}")
    rot = getattr(clip, "ik_residual_rot", None)
    rot = np.zeros((T, 0)) if rot is None else np.asarray(rot, dtype=float)
    names_rot = list(clip.target_names) if rot.shape[1] == len(clip.target_names) else []
    rot_mean = {n: float(rot[:, k].mean()) for k, n in enumerate(names_rot)}
    rot_max = {n: float(rot[:, k].max()) for k, n in enumerate(names_rot)}
    cr = np.asarray(clip.constraint_residual, dtype=float)
    cr_max = float(cr.max()) if cr.size else 0.0
    checks["constraint_residual"] = True
    flagged["constraint_residual"] = runs(cr > thr.ik_max_constraint_residual)
    if cr_max > thr.ik_max_constraint_residual:
        fail("constraint_residual", f"closed-chain residual {cr_max:.2e} > {thr.ik_max_constraint_residual:.2e} "
             f"(ik.max_constraint_residual)")

    # ---- consistency of the stored arrays with qpos
    hidx = spec.qpos_indices(names, m)
    errs = {
        "joint_pos": float(np.abs(clip.qpos[:, hidx] - q).max()) if names else 0.0,
        "foot_height": float(np.abs(clip.foot_height - sole_z).max()),
        "feet_pos_world": float(np.abs(clip.feet_pos_world - feet_pos).max()),
    }
    if m.neq:
        errs["constraint_residual"] = float(np.abs(cr - cres).max())
    cons_worst = max(errs, key=errs.get)
    cons_err = errs[cons_worst]
    checks["consistency"] = True
    if cons_err > thr.consistency_max_error:
        fail("consistency", f"stored {cons_worst} differs from the value recomputed from qpos by {cons_err:.2e} > "
             f"{thr.consistency_max_error:.0e} (consistency.max_error)")

    # ---- gait
    intervals = {s: runs(contact[:, i]) for i, s in enumerate(SIDES)}
    # gait figures from physical contact (sole within [gait] contact_height of the floor), as a policy's
    # contact sensors measure it, with the step hysteresis
    gait = gait_statistics(sole_z <= spec.contact_height, fps, sole_z, spec.step_clearance)
    duty = {s: gait.duty_factor[i] for i, s in enumerate(SIDES)}
    steps, cadence = gait.steps, gait.cadence
    if T > 1:
        v_xy = np.gradient(np.asarray(clip.root_pos)[:, :2], 1.0 / fps, axis=0)
        yaw = R.yaw_of_quat(np.asarray(clip.root_quat))
        fwd = float(np.mean(v_xy[:, 0] * np.cos(yaw) + v_xy[:, 1] * np.sin(yaw)))
    else:
        fwd = 0.0

    # ---- degenerate clips: too short to train on, or a locomotion clip that goes nowhere
    root_xy = np.asarray(clip.root_pos, dtype=float)[:, :2]
    travel = float(np.linalg.norm(root_xy - root_xy[:1], axis=-1).max()) if T else 0.0
    travel_speed = travel / clip.duration if T else 0.0
    checks["duration"] = True
    if T == 0 or clip.duration < thr.clip_min_duration:
        a, b = compared(clip.duration if T else 0.0, thr.clip_min_duration, 3)
        fail("duration", f"clip lasts {a} s ({T} frames) < {b} s (clip.min_duration)")
    checks["motion"] = True
    if any(fnmatch.fnmatchcase(clip.skill or "", pattern) for pattern in thr.locomotion_skills) \
            and travel_speed < thr.locomotion_min_speed:
        va, vb = compared(travel_speed, thr.locomotion_min_speed, 3)
        fail("motion", f"locomotion clip (skill '{clip.skill}') gets its root {travel:.3f} m from the start in "
             f"{clip.duration:.2f} s: {va} m/s < {vb} m/s (locomotion.min_speed)")
    style = {}
    if source is not None:
        from motionkit.style import style_figures

        style = style_figures(clip, spec, source, sole_z)

    speed_c = np.linalg.norm(np.gradient(centre[:, :, :2], 1.0 / fps, axis=0), axis=-1) if T > 1 else np.zeros((T, 2))
    floor_speed = np.full((T, 2), np.nan)
    floor_speed[:-1] = np.where(floor, step, np.nan)
    series = QualitySeries(
        sole_z=sole_z, sole_centre=centre, foot_speed=speed_c, floor_speed=floor_speed, contact=contact,
        intended=intended,
        penetration=pen, self_collision=self_depth, jerk_spikes=spikes,
    )
    return QualityReport(
        clip=clip.clip, robot=clip.robot, path=None if path is None else str(path),
        frames=T, fps=fps, duration=clip.duration, passed=not reasons, reasons=reasons, checks=checks,
        skating_mean=sk_mean, skating_p95=sk_p95, skating_max=sk_max, skating_samples=sk_n,
        skating_contact=skating_contact,
        penetration_max=pen_max, penetration_sole_max=float(sole_pen.max()),
        penetration_geom_max=float(geom_pen.max()), penetration_frame_share=pen_share,
        penetration_worst_frame=worst_t if pen_max > 1e-9 else None, penetration_worst_body=worst_body,
        self_collision_max_depth=sc_max, self_collision_frame_share=sc_share, self_collision_pairs=sc_pairs,
        self_collision_ignored_pairs=sorted([body_name(a), body_name(b)] for a, b in ignored),
        joint_limit_violations=n_viol, joint_limit_min_margin=min_margin,
        joint_limit_min_margin_joint=min_joint, joint_limit_min_margin_frame=min_frame,
        joint_limit_violations_by_joint=by_joint, joint_limit_saturated_frames=saturated,
        peak_joint_velocity=pv, peak_joint_velocity_joint=None if pv_j is None else names[pv_j],
        peak_joint_velocity_frame=pv_t,
        peak_joint_acceleration=pa, peak_joint_acceleration_joint=None if pa_j is None else names[pa_j],
        peak_joint_acceleration_frame=None if pa_t is None else pa_t + 1,
        peak_joint_jerk=pj, peak_joint_jerk_joint=None if pj_j is None else names[pj_j],
        peak_joint_jerk_frame=None if pj_t is None else pj_t + 1,
        jerk_spike_frames=spikes,
        ik_residual_mean=ik_mean, ik_residual_max=ik_max, ik_residual_rot_mean=rot_mean, ik_residual_rot_max=rot_max,
        constraint_residual_max=cr_max,
        consistency_error=cons_err, consistency_worst=cons_worst,
        contact_intervals=intervals, duty_factor=duty, steps=steps, cadence=cadence, forward_speed=fwd,
        root_travel=travel, style=style, notes=notes,
        flagged_frames={k: v for k, v in flagged.items() if v and not checks.get(k, True)},
        series=series,
    )


# --------------------------------------------------------------------------- files


def is_clip_file(path: str | Path) -> bool:
    """True if ``path`` is an HDF5 file whose ``schema`` attribute is ``motionkit.clip``.

    Raises :class:`SchemaError` naming the file when it is not readable HDF5.
    """
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            schema = f.attrs.get("schema")
    except OSError as e:
        raise SchemaError(f"not a readable HDF5 file ({e.__class__.__name__}: {str(e).splitlines()[0]})", path) \
            from None
    if isinstance(schema, bytes):
        schema = schema.decode(errors="replace")
    return schema == SCHEMA


def find_clips(paths: list[str | Path] | tuple[str | Path, ...]) -> list[Path]:
    """Clip files: files as given (must be clips), directories walked for ``*.h5``
    clips (sorted; other HDF5 files are skipped). Missing paths are an error."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            for f in sorted(x for x in p.rglob("*.h5") if x.is_file()):
                if is_clip_file(f):
                    out.append(f)
        elif p.is_file():
            if not is_clip_file(p):
                raise SchemaError("not a motionkit clip (schema attribute is not 'motionkit.clip')", p)
            out.append(p)
        else:
            raise MotionkitError("no such file or directory", p)
    return out


def validate_clips(
    paths: list[str | Path] | tuple[str | Path, ...],
    thresholds: Thresholds | None = None,
    specs: dict[str, RobotSpec] | None = None,
) -> list[QualityReport]:
    """Read and evaluate every clip under ``paths`` (see :func:`find_clips`).

    ``specs`` caches robot specs by name between calls. Bad input raises a
    :class:`MotionkitError` that names the file.
    """
    thr = thresholds or Thresholds.default()
    specs = {} if specs is None else specs
    reports = []
    for f in find_clips(list(paths)):
        clip = read_clip(f)
        if clip.robot not in specs:
            specs[clip.robot] = RobotSpec.load(clip.robot)
        reports.append(evaluate_clip(clip, specs[clip.robot], thr, path=f))
    return reports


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


# --------------------------------------------------------------------------- plots


def plot_report(
    report: QualityReport,
    clip: RobotClip,
    spec: RobotSpec,
    out_dir: str | Path,
    thresholds: Thresholds | None = None,
    force: bool = False,
) -> list[Path]:
    """Write ``OUT/<robot>/<clip>_feet.png`` and ``OUT/<robot>/<clip>_joints.png`` (matplotlib Agg).

    Feet: contact pattern, lowest sole height, horizontal speed of the sole points on the floor (and, faint, of the sole centre),
    penetration and self-collision depth, with flagged frames shaded red.
    Joints: one panel per joint group, each joint's position normalised to its
    range (0 = lower limit, 1 = upper limit), so violations leave the band.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from motionkit.fileio import atomic_output

    if report.series is None:
        raise MotionkitError("report has no per-frame series (evaluate it with evaluate_clip)")
    thr = thresholds or Thresholds.default()
    s = report.series
    out_dir = Path(out_dir) / report.robot
    T = report.frames
    t = np.arange(T) / report.fps
    written = []

    def shade_failed(ax: Any) -> None:
        for a, b in runs(np.isin(np.arange(T), report.failed_frames)):
            ax.axvspan(a / report.fps, b / report.fps, color="tab:red", alpha=0.15, lw=0)

    def save(fig: Any, name: str) -> None:
        path = out_dir / name
        FigureCanvasAgg(fig)
        with atomic_output(path, force=force) as tmp:
            fig.savefig(tmp, format="png", dpi=100)
        written.append(path)

    verdict = "PASS" if report.passed else "FAIL"
    # ---- feet
    fig = Figure(figsize=(11, 10), layout="constrained")
    axs = fig.subplots(5, 1, sharex=True, height_ratios=[0.6, 1, 1, 1, 0.8])
    fig.suptitle(f"{report.robot} / {report.clip}: {verdict} (red: flagged frames)")
    colors = {"left": "tab:blue", "right": "tab:orange"}
    for i, side in enumerate(SIDES):
        segs = [(a / report.fps, (b - a) / report.fps) for a, b in runs(s.contact[:, i])]
        axs[0].broken_barh(segs, (1 - i - 0.4, 0.8), color=colors[side])
    axs[0].set_yticks([1, 0], ["left", "right"])
    axs[0].set_title(f"contact (duty {report.duty_factor['left']:.2f} / {report.duty_factor['right']:.2f}, "
                     f"cadence {report.cadence or 0:.0f} steps/min)", fontsize=9)
    for i, side in enumerate(SIDES):
        axs[1].plot(t, s.sole_z[:, i] * 1e3, color=colors[side], label=side)
        speed = np.where(s.intended[:, i], s.floor_speed[:, i], np.nan)
        axs[2].plot(t, s.foot_speed[:, i], color=colors[side], alpha=0.3, lw=0.8)
        axs[2].plot(t, speed, color=colors[side], label=f"{side} floor points (source contact)")
    axs[1].axhline(0, color="k", lw=0.8)
    axs[1].axhline(-thr.penetration_max_depth * 1e3, color="tab:red", ls="--", lw=0.8)
    axs[1].set_ylabel("lowest sole [mm]")
    axs[1].legend(fontsize=8, loc="upper right")
    axs[2].axhline(thr.skating_max_p95, color="tab:red", ls="--", lw=0.8)
    axs[2].set_ylabel("sole speed [m/s]")
    axs[2].legend(fontsize=8, loc="upper right")
    axs[3].plot(t, s.penetration * 1e3, color="tab:brown", label="floor penetration")
    axs[3].plot(t, s.self_collision * 1e3, color="tab:purple", label="self-collision")
    axs[3].set_ylabel("depth [mm]")
    axs[3].legend(fontsize=8, loc="upper right")
    res = np.asarray(clip.ik_residual)
    for k, n in enumerate(clip.target_names):
        axs[4].plot(t, res[:, k] * 1e2, lw=0.8, label=n)
    axs[4].set_ylabel("IK residual [cm]")
    if clip.target_names:
        axs[4].legend(fontsize=6, ncol=4, loc="upper right")
    axs[4].set_xlabel("time [s]")
    for ax in axs:
        shade_failed(ax)
    save(fig, f"{report.clip}_feet.png")

    # ---- joints, one panel per group
    names = list(clip.joint_names)
    groups = {g: [j for j in js if j in names] for g, js in spec.groups.items()}
    groups = {g: js for g, js in groups.items() if js}
    rest = [j for j in names if not any(j in js for js in groups.values())]
    if rest:
        groups["other"] = rest
    lim = spec.joint_limits(names)
    q = np.asarray(clip.joint_pos)
    fig = Figure(figsize=(13, 2.4 * len(groups) + 0.8), layout="constrained")
    axs = np.atleast_1d(fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0])
    fig.suptitle(f"{report.robot} / {report.clip}: joint positions within their limits (0 = lower, 1 = upper)")
    for ax, (g, js) in zip(axs, groups.items()):
        for j in js:
            k = names.index(j)
            lo, hi = lim[k]
            if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
                ax.plot(t, (q[:, k] - lo) / (hi - lo), lw=0.9, label=j)
            else:
                ax.plot(t, q[:, k], lw=0.9, ls=":", label=f"{j} (unlimited, rad)")
        ax.axhline(0, color="k", lw=0.8)
        ax.axhline(1, color="k", lw=0.8)
        ax.set_ylabel(g)
        ax.set_ylim(min(-0.05, ax.get_ylim()[0]), max(1.05, ax.get_ylim()[1]))
        ax.legend(fontsize=6, ncol=1 + len(js) // 12, loc="center left", bbox_to_anchor=(1.0, 0.5))
        shade_failed(ax)
    axs[-1].set_xlabel("time [s]")
    save(fig, f"{report.clip}_joints.png")
    return written

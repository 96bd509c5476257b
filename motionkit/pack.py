"""Dataset specs (``datasets/*.toml``) and packing: robot clips -> AMP discriminator dataset.

:func:`pack` reads a :class:`DatasetSpec`, resolves its skills to manifest
clips (the paper's skills fall back to the manifest's ``[standins]`` while the
paper's SFU files are absent), reads the clips of ``processed/<robot>/``,
drops clips that fail the quality checks (:mod:`motionkit.quality`), computes
the discriminator features of every frame with :mod:`motionkit.features`,
replaces the named joint groups by Gaussian noise, cuts the AMP windows and
writes a :class:`~motionkit.dataset.AmpDataset` atomically. Everything that
can be wrong with a spec is checked before anything is written.

With ``[cycles]`` in the spec (the MT baseline's datasets) every clip is first
cut to its most periodic segment ``[a, b)`` (:func:`find_cycle`): the one whose
end state (frame ``b``, the frame after the segment) best matches its start
state (frame ``a``), so that looping ``a .. b-1`` is seamless.

Spec format and dataset schema: ``docs/dataset.md``.
"""

from __future__ import annotations

import math
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from motionkit import __version__, paths
from motionkit.errors import ConfigError, MotionkitError, SchemaError
from motionkit.typed_config import build
from motionkit.features import (
    FEATURES, PAPER_FEATURES, PAPER_HISTORY, VELOCITY_OPERATOR, FeatureSpec, amp_observation, sequence_features,
    state_from_qpos,
)



# --------------------------------------------------------------------------- spec


@dataclass(frozen=True)
class SkillSpec:
    """One skill of a dataset: clips by manifest name, or a manifest skill label (default: the name)."""

    name: str
    clips: tuple[str, ...] | None = None
    label: str | None = None
    standin: str | bool | None = None  # None: the manifest's [standins]; False: never; str: this label


@dataclass(frozen=True)
class NoiseSpec:
    """Noise substitution: the joints of ``groups`` get N(0, sigma) positions and matching velocities."""

    groups: tuple[str, ...]
    sigma: float  # rad (m for slide joints)
    seed: int = 0
    correlation_s: float = 0.0  # 0: independent draws per frame; > 0: AR(1) noise with this time constant


@dataclass(frozen=True)
class CycleSpec:
    """Cut every clip to its most periodic segment (MT baseline; criterion in :func:`find_cycle`)."""

    min_s: float = 0.6  # shortest segment (s): about one gait cycle (two steps) of a human run
    max_s: float = 0.0  # longest segment (s); 0: up to the whole clip
    tolerance: float = 0.02  # segments scoring within this of the best count as equally periodic; the longest wins


@dataclass(frozen=True)
class _SpecFile:
    """A dataset spec as written (docs/dataset.md), read by motionkit.typed_config; ``cycles`` (true, false or
    a table) is read apart."""

    robot: str
    skill: tuple[SkillSpec, ...] = ()
    name: str | None = None  # default: the file's stem
    description: str = ""
    features: tuple[str, ...] = PAPER_FEATURES
    extra_features: tuple[str, ...] = ()
    history: int = PAPER_HISTORY
    fps: float | None = None  # must be the robot's control rate; None: that rate
    clips_dir: str | None = None
    manifest: str | None = None
    exclude_failed: bool = True
    quality_thresholds: str | None = None
    condition_on_skill: bool = True
    noise: NoiseSpec | None = None


@dataclass
class DatasetSpec:
    """A parsed dataset spec. Build with :meth:`load` or :meth:`from_text`."""

    name: str
    robot: str
    skills: tuple[SkillSpec, ...]
    features: tuple[str, ...] = PAPER_FEATURES  # base features + extra_features, in column order
    extra_features: tuple[str, ...] = ()
    history: int = PAPER_HISTORY
    fps: float | None = None  # None: the robot's control rate (robot.toml [sim]); given, it must equal it
    description: str = ""
    clips_dir: Path | None = None  # None: processed/<robot>
    manifest: Path | None = None  # None: raw_mocap/clips.toml
    exclude_failed: bool = True
    quality_thresholds: Path | None = None
    condition_on_skill: bool = True
    noise: NoiseSpec | None = None
    cycles: CycleSpec | None = None
    path: Path | None = None
    text: str = ""

    @property
    def default_clips_dir(self) -> Path:
        return self.clips_dir if self.clips_dir is not None else paths.processed_dir() / self.robot

    @classmethod
    def load(cls, path: str | Path) -> "DatasetSpec":
        path = Path(path)
        if not path.is_file():
            raise ConfigError("dataset spec not found", path)
        return cls.from_text(path.read_text(), path)

    @classmethod
    def from_text(cls, text: str, path: str | Path | None = None) -> "DatasetSpec":
        """Parse spec TOML. Relative paths in it are relative to the spec file's folder (or the CWD)."""
        path = Path(path) if path is not None else None
        base = path.parent if path is not None else Path.cwd()
        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"invalid TOML: {e}", path) from None

        def err(msg: str) -> ConfigError:
            return ConfigError(msg, path)

        cycles_raw = raw.pop("cycles", None)
        f: _SpecFile = build(_SpecFile, raw, path)
        name = f.name if f.name is not None else (path.stem if path is not None else "dataset")
        if not name or "/" in name:
            raise err(f"'name' must be a plain file name, got {name!r}")
        for key in ("features", "extra_features"):
            if not all(getattr(f, key)):
                raise err(f"{key}: expected a list of names, got {list(getattr(f, key))!r}")
        features = tuple(f.features) + tuple(f.extra_features)
        unknown = [x for x in features if x not in FEATURES]
        if unknown:
            raise err(f"unknown feature(s) {unknown} (known: {', '.join(FEATURES)})")
        if f.history < 1:
            raise err(f"'history' must be >= 1, got {f.history}")
        if f.fps is not None and not f.fps > 0:
            raise err(f"'fps' must be positive, got {f.fps}")

        def a_path(v: str | None) -> Path | None:
            return None if v is None else (base / v).resolve()

        if f.noise is not None:
            n = f.noise
            if not n.groups or not all(n.groups):
                raise err("noise.groups must be a non-empty list of joint groups")
            if not (math.isfinite(n.sigma) and n.sigma > 0):
                raise err(f"noise.sigma must be positive, got {n.sigma}")
            if not (math.isfinite(n.correlation_s) and n.correlation_s >= 0):
                raise err(f"noise.correlation_s must be >= 0, got {n.correlation_s}")
        cycles = _cycles(cycles_raw, path)

        if not f.skill:
            raise err("the spec needs at least one [[skill]]")
        for s in f.skill:
            where = f"[[skill]] {s.name}: "
            if s.clips is not None and s.label is not None:
                raise err(f"{where}give 'clips' or 'label', not both")
            if s.clips is not None and not s.clips:
                raise err(f"{where}'clips' is empty")
            if s.clips is not None and not all(s.clips):
                raise err(f"{where}'clips' must be a list of names, got {list(s.clips)!r}")
            if s.standin is True:
                raise err(f"{where}'standin' must be a skill label or false, got True")
        names = [s.name for s in f.skill]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise err(f"skill names listed twice: {dup}")
        return cls(
            name=name, robot=f.robot, skills=f.skill, features=features, extra_features=tuple(f.extra_features),
            history=f.history, fps=f.fps, description=f.description,
            clips_dir=a_path(f.clips_dir), manifest=a_path(f.manifest), exclude_failed=f.exclude_failed,
            quality_thresholds=a_path(f.quality_thresholds), condition_on_skill=f.condition_on_skill,
            noise=f.noise, cycles=cycles, path=path, text=text,
        )


def _cycles(c: Any, path: Path | None) -> CycleSpec | None:
    """The spec's ``cycles``: true (the defaults), false / absent (None) or a ``[cycles]`` table."""
    if c is None or c is False:
        return None
    if c is True:
        return CycleSpec()
    if not isinstance(c, dict):
        raise ConfigError(f"'cycles' must be true, false or a table ([cycles]), got {c!r}", path)
    cy: CycleSpec = build(CycleSpec, c, path, "cycles")
    if not (math.isfinite(cy.min_s) and cy.min_s > 0):
        raise ConfigError(f"cycles.min_s must be positive, got {cy.min_s}", path)
    if not math.isfinite(cy.max_s) or cy.max_s < 0 or 0 < cy.max_s < cy.min_s:
        raise ConfigError(f"cycles.max_s must be 0 (no limit) or >= min_s, got {cy.max_s}", path)
    if not (math.isfinite(cy.tolerance) and cy.tolerance >= 0):
        raise ConfigError(f"cycles.tolerance must be >= 0, got {cy.tolerance}", path)
    return cy


# --------------------------------------------------------------------------- skill resolution


@dataclass
class ResolvedSkill:
    name: str
    clips: list[str]
    source: str  # how the clips were chosen, for provenance and `inspect`


def resolve_skills(spec: DatasetSpec, manifest: Any, clips_dir: Path) -> list[ResolvedSkill]:
    """Manifest clip names per skill (see ``docs/dataset.md``, "Skills")."""
    where = spec.path

    def standin_of(skill: SkillSpec, label: str) -> str | None:
        if skill.standin is False:
            return None
        if isinstance(skill.standin, str):
            return skill.standin
        return manifest.standins.get(label)

    def standin_clips(skill: SkillSpec, standin: str, why: str) -> ResolvedSkill:
        clips = [c.name for c in manifest.skill_clips(standin, present_only=True)]
        if not clips:
            raise ConfigError(f"skill '{skill.name}': stand-in skill label '{standin}' has no present clips in "
                              f"{manifest.path}", where)
        return ResolvedSkill(skill.name, clips, f"stand-in '{standin}' ({why})")

    out: list[ResolvedSkill] = []
    for skill in spec.skills:
        if skill.clips is not None:
            entries = []
            for n in skill.clips:
                e = manifest.by_name(n)
                if e is None and not (clips_dir / f"{n}.h5").is_file():
                    raise ConfigError(f"skill '{skill.name}': clip '{n}' is not in the manifest {manifest.path} "
                                      f"and there is no {clips_dir / (n + '.h5')}", where)
                entries.append((n, e))
            absent = [(n, e) for n, e in entries if e is not None and not e.present]
            if absent:
                labels = sorted({e.skill for _, e in absent})
                standins = {standin_of(skill, lab) for lab in labels}
                standin = standins.pop() if len(standins) == 1 else None
                if standin is None:
                    n, e = absent[0]
                    raise ConfigError(f"skill '{skill.name}': the source of clip '{n}' ({e.file}) is absent and no "
                                      f"stand-in is configured for skill label '{e.skill}'", where)
                out.append(standin_clips(skill, standin, "absent: " + ", ".join(n for n, _ in absent)))
            else:
                out.append(ResolvedSkill(skill.name, list(skill.clips), "clips"))
            continue
        label = skill.label or skill.name
        every = manifest.skill_clips(label, present_only=False)
        if not every:
            labels = sorted({c.skill for c in manifest.clips})
            raise ConfigError(f"skill '{skill.name}': no manifest clip has skill label '{label}' "
                              f"(labels in {manifest.path}: {', '.join(labels)})", where)
        present = [c.name for c in every if c.present]
        absent = [c.name for c in every if not c.present]
        standin = standin_of(skill, label) if absent else None
        if standin is not None:
            out.append(standin_clips(skill, standin, f"label '{label}' incomplete, absent: {', '.join(absent)}"))
        elif present:
            out.append(ResolvedSkill(skill.name, present, f"label '{label}'"))
        else:
            raise ConfigError(f"skill '{skill.name}': every clip of skill label '{label}' is absent "
                              f"({', '.join(absent)}) and no stand-in is configured", where)
    seen: dict[str, str] = {}
    for r in out:
        for c in r.clips:
            if c in seen:
                raise ConfigError(f"clip '{c}' belongs to skills '{seen[c]}' and '{r.name}'; a clip may serve one "
                                  "skill only", where)
            seen[c] = r.name
    return out


# --------------------------------------------------------------------------- noise


def noise_positions(rng: np.random.Generator, frames: int, joints: int, sigma: float, fps: float,
                    correlation_s: float = 0.0) -> np.ndarray:
    """``(frames, joints)`` N(0, sigma^2) draws: independent per frame, or a stationary AR(1)
    process with time constant ``correlation_s`` (same marginal distribution)."""
    e = rng.standard_normal((frames, joints))
    if correlation_s <= 0 or frames < 2:
        return sigma * e
    a = math.exp(-1.0 / (fps * correlation_s))
    b = math.sqrt(1.0 - a * a)
    x = np.empty_like(e)
    x[0] = e[0]
    for t in range(1, frames):
        x[t] = a * x[t - 1] + b * e[t]
    return sigma * x


def noise_velocities(pos: np.ndarray, fps: float) -> np.ndarray:
    """Joint velocities of the reference states (``qvel``, used for RSI) consistent with noise positions:
    backward differences at ``fps``, the operator of the velocity features (frame 0 takes frame 1's)."""
    if pos.shape[0] < 2:
        return np.zeros_like(pos)
    v = np.empty_like(pos)
    v[1:] = np.diff(pos, axis=0) * fps
    v[0] = v[1]
    return v


# --------------------------------------------------------------------------- cycles (MT baseline)

CYCLE_CRITERION = (
    "score(a, b) = 1/G sum_g ||z_g(b) - z_g(a)||^2 / (2 n_g s_g^2) over the G = 4 groups joint positions, joint "
    "velocities, root height, gravity direction in the root frame (yaw-free orientation); n_g columns, s_g^2 the "
    "group's mean per-column variance over the clip: 0 for a seamless loop, about 1 for two unrelated frames. "
    "Segment [a, b) with min_s <= (b - a) / fps <= max_s and b a frame of the clip; among the segments scoring "
    "within `tolerance` of the best, the longest (then the best scoring)"
)


@dataclass(frozen=True)
class CycleCut:
    """The segment ``[start, stop)`` of a clip kept by :func:`cut_cycle` and the loop it makes."""

    start: int
    stop: int  # exclusive: frame ``stop`` of the original clip is the state the loop returns to
    frames: int  # of the original clip
    score: float  # :data:`CYCLE_CRITERION` of (start, stop)
    loop_displacement: tuple[float, float]  # root xy from frame start to frame stop, in frame start's heading frame (m)
    loop_yaw: float  # heading change from frame start to frame stop (rad)

    def to_dict(self, clip: str, fps: float) -> dict[str, Any]:
        return {"clip": clip, "start": self.start, "stop": self.stop, "frames": self.frames,
                "period_s": (self.stop - self.start) / fps, "score": self.score,
                "loop_displacement": list(self.loop_displacement), "loop_yaw": self.loop_yaw}


def find_cycle(signal: np.ndarray | list[np.ndarray], min_frames: int, max_frames: int = 0,
               tolerance: float = 0.02) -> tuple[int, int, float]:
    """The most periodic segment ``[a, b)`` of a time series: ``(a, b, score)``.

    ``signal``: one ``(T, n)`` array or a list of groups ``(T, n_g)``; each group is scaled by its mean
    per-column variance so that every group weighs the same (:data:`CYCLE_CRITERION`). ``b - a`` is in
    ``[min_frames, max_frames]`` (``max_frames`` 0: ``T - 1``) and ``b <= T - 1`` (frame ``b`` must exist).
    Among the pairs scoring within ``tolerance`` of the best, the longest is taken. Raises ``ValueError``
    when the series is too short for ``min_frames``.
    """
    groups = [np.asarray(g, dtype=float) for g in (signal if isinstance(signal, (list, tuple)) else [signal])]
    groups = [g[:, None] if g.ndim == 1 else g for g in groups]
    T = groups[0].shape[0]
    if min_frames < 1:
        raise ValueError("min_frames must be >= 1")
    if T < min_frames + 1:
        raise ValueError(f"{T} frames are too few for a cycle of at least {min_frames} frames (needs {min_frames + 1})")
    cols = []
    for g in groups:
        if g.shape[0] != T:
            raise ValueError("signal groups must have the same number of frames")
        if g.shape[1] == 0:
            continue
        var = float(g.var(axis=0).mean())
        cols.append((g - g.mean(axis=0)) / math.sqrt(max(var, 1e-12) * 2.0 * g.shape[1]))
    z = np.concatenate(cols, axis=1) / math.sqrt(len(cols))
    sq = (z * z).sum(axis=1)
    hi = T - 1 if max_frames <= 0 else min(int(max_frames), T - 1)
    # score[a, b] for a block of start frames at a time: memory O(block x T), not O(T^2), for long clips
    block = max(1, min(T, 2_000_000 // T))

    def rows(a0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = np.arange(a0, min(T, a0 + block))
        score = np.maximum(sq[a, None] + sq[None, :] - 2.0 * (z[a] @ z.T), 0.0)  # [a, b]
        length = np.arange(T)[None, :] - a[:, None]
        return a, score, (length >= min_frames) & (length <= hi)

    best = min(float(sc[ok].min()) if ok.any() else np.inf for _, sc, ok in map(rows, range(0, T, block)))
    pick = (-1, np.inf, -1, -1)  # (length, score, a, b): the longest within tolerance, then the lowest score
    for a, score, ok in map(rows, range(0, T, block)):
        near = ok & (score <= best + tolerance)
        if not near.any():
            continue
        ia, ib = np.nonzero(near)
        length = ib - a[ia]
        top = length == length.max()
        k = int(np.argmin(np.where(top, score[ia, ib], np.inf)))
        cand = (int(length[k]), float(score[ia[k], ib[k]]), int(a[ia[k]]), int(ib[k]))
        if cand[0] > pick[0] or (cand[0] == pick[0] and cand[1] < pick[1]):
            pick = cand
    return pick[2], pick[3], pick[1]


def cycle_signal(clip: Any) -> list[np.ndarray]:
    """The state groups the cycle criterion compares: joint positions, joint velocities, root height, gravity
    direction in the root frame."""
    from motionkit import rotations as R

    quat = R.normalize(np.asarray(clip.root_quat, dtype=float))
    grav = R.quat_rotate(R.quat_conj(quat), np.broadcast_to([0.0, 0.0, -1.0], (len(quat), 3)))
    return [np.asarray(clip.joint_pos, dtype=float), np.asarray(clip.joint_vel, dtype=float),
            np.asarray(clip.root_pos, dtype=float)[:, 2:3], grav]


def cut_cycle(clip: Any, cycles: CycleSpec) -> CycleCut:
    """Find the clip's most periodic segment (:func:`find_cycle` on :func:`cycle_signal`); ``ValueError`` if the
    clip is shorter than ``min_s`` plus one frame."""
    from motionkit import rotations as R

    fps = float(clip.fps)
    mn = max(1, int(round(cycles.min_s * fps)))
    mx = int(round(cycles.max_s * fps)) if cycles.max_s > 0 else 0
    a, b, score = find_cycle(cycle_signal(clip), mn, mx, cycles.tolerance)
    yaw = R.yaw_of_quat(R.normalize(np.asarray(clip.root_quat, dtype=float)[[a, b]]))
    d = np.asarray(clip.root_pos, dtype=float)[b, :2] - np.asarray(clip.root_pos, dtype=float)[a, :2]
    c, s = math.cos(yaw[0]), math.sin(yaw[0])
    local = (c * d[0] + s * d[1], -s * d[0] + c * d[1])
    dyaw = float((yaw[1] - yaw[0] + math.pi) % (2 * math.pi) - math.pi)
    return CycleCut(start=a, stop=b, frames=int(clip.num_frames), score=score,
                    loop_displacement=(float(local[0]), float(local[1])), loop_yaw=dyaw)


def slice_clip(clip: Any, start: int, stop: int) -> Any:
    """Frames ``[start, stop)`` of a :class:`~motionkit.clip.RobotClip` (every time-first array sliced)."""
    import dataclasses

    T = clip.num_frames
    arrays = {f.name: getattr(clip, f.name)[start:stop] for f in dataclasses.fields(clip)
              if isinstance(getattr(clip, f.name), np.ndarray) and getattr(clip, f.name).shape[:1] == (T,)}
    return dataclasses.replace(clip, **arrays)


# --------------------------------------------------------------------------- packing


@dataclass
class PackResult:
    path: Path | None
    dataset: Any  # AmpDataset
    skills: list[ResolvedSkill]
    seconds: float
    messages: list[str] = field(default_factory=list)


def default_output(spec: DatasetSpec, clips_dir: Path | None = None) -> Path:
    """``<clips dir>/<name>.h5``: by default ``processed/<robot>/<name>.h5``."""
    return (clips_dir if clips_dir is not None else spec.default_clips_dir) / f"{spec.name}.h5"


def _load_robot(spec: DatasetSpec) -> Any:
    """The spec's robot (a RobotSpec); a spec's ``fps``, if given, must be its control rate."""
    from motionkit.robot import RobotSpec

    where = spec.path
    try:
        robot = RobotSpec.load(spec.robot)
    except ConfigError as e:
        raise ConfigError(f"robot '{spec.robot}': {e}", where) from None
    fps = robot.control_rate  # the rate of every clip and of the dataset: robot.toml [sim] timestep x substeps
    if spec.fps is not None and abs(spec.fps - fps) > 1e-6:
        raise ConfigError(f"fps = {spec.fps:g}, but robot {robot.name}'s control rate is {fps:g} Hz (robot.toml [sim] "
                          f"timestep x substeps); leave fps out or set it to {fps:g}", where)
    return robot


def _noise_columns(spec: DatasetSpec, robot: Any, fspec: FeatureSpec) -> tuple[list[str], np.ndarray]:
    """The joints ``[noise]`` substitutes (its groups' joints in order, each once) and the mask of their
    feature columns; each group must exist, be non-empty and actuated. No ``[noise]``: none, all False."""
    where = spec.path
    layout = fspec.layout
    noise_mask = np.zeros(layout.dim, dtype=bool)
    noise_joints: list[str] = []
    if spec.noise is None:
        return noise_joints, noise_mask
    if "joint_pos" not in layout:
        raise ConfigError("[noise] replaces joint positions, but 'joint_pos' is not a feature", where)
    for g in spec.noise.groups:
        if g not in robot.groups:
            raise ConfigError(f"[noise] '{g}' is not a joint group of robot {robot.name} "
                              f"(groups: {', '.join(robot.groups) or 'none'})", where)
        js = robot.groups[g]
        if not js:
            raise ConfigError(f"[noise] joint group '{g}' of robot {robot.name} is empty", where)
        not_act = [j for j in js if j not in fspec.joints]
        if not_act:
            raise ConfigError(f"[noise] group '{g}': joint(s) {not_act} are not actuated, so they are not "
                              "discriminator features", where)
        noise_joints += [j for j in js if j not in noise_joints]
    for cols in layout.joint_columns(noise_joints).values():
        noise_mask[cols] = True
    return noise_joints, noise_mask


def _check_clip_files(spec: DatasetSpec, resolved: list[ResolvedSkill], cdir: Path) -> None:
    """Every resolved clip has its file ``cdir/<clip>.h5``; else one error naming the missing ones."""
    missing = [c for r in resolved for c in r.clips if not (cdir / f"{c}.h5").is_file()]
    if missing:
        raise ConfigError(f"{len(missing)} clip file(s) missing in {cdir}: {', '.join(missing)} "
                          f"(make them with `motionkit retarget raw_mocap --robot {spec.robot}`)", spec.path)


def _check_clip(clip: Any, f: Path, name: str, robot: Any, model: mujoco.MjModel, fps: float,
                where: Path | None) -> None:
    """A clip read from ``f`` for the spec's clip ``name``: of the spec's robot, at its control rate, with
    the model's qpos/qvel widths, and holding that clip; else an error (not an exclusion)."""
    if clip.robot != robot.name:
        raise ConfigError(f"clip {f} is of robot {clip.robot}, but the spec's robot is {robot.name}", where)
    if abs(clip.fps - fps) > 1e-6:
        raise ConfigError(f"clip {f} is at {clip.fps:g} Hz, robot {robot.name}'s control rate is {fps:g} Hz "
                          f"(retarget it without --fps)", where)
    if clip.qpos.shape[1] != model.nq or clip.qvel.shape[1] != model.nv:
        raise ConfigError(f"clip {f} has qpos/qvel widths {clip.qpos.shape[1]}/{clip.qvel.shape[1]}, robot "
                          f"{robot.name}'s model has {model.nq}/{model.nv} (stale clip? retarget again)", where)
    if clip.clip != name:  # e.g. another clip's file copied over this name: it would pack under a wrong skill
        raise SchemaError(f"the file holds clip '{clip.clip}', not '{name}' that the spec uses it as (copied or "
                          f"renamed? retarget '{name}' again)", f)


def _too_short(clip: Any, spec: DatasetSpec, fps: float) -> str | None:
    """Why a clip is too short to pack (fewer frames than the history, or than ``[cycles]`` min_s needs),
    or None."""
    if clip.num_frames < spec.history:
        return f"{clip.num_frames} frames < history {spec.history}"
    if spec.cycles is not None and clip.num_frames < max(1, round(spec.cycles.min_s * fps)) + 1:
        return (f"{clip.num_frames} frames are too few for a cycle of at least {spec.cycles.min_s:g} s "
                f"([cycles] min_s)")
    return None


def _check_consistent(rep: Any, f: Path) -> None:
    """A clip whose stored arrays disagree with its qpos is a damaged or edited file, not a quality failure:
    an error, whatever ``--include-failed`` says."""
    if not rep.checks.get("consistency", True):
        why = next((x for x in rep.reasons if "recomputed from qpos" in x), "stored arrays disagree with qpos")
        raise SchemaError(f"inconsistent clip file ({why}); not packed, not even with --include-failed "
                          "(retarget it again)", f)


@dataclass
class _Selection:
    """The clips :func:`_select_clips` keeps and drops."""

    used: list[tuple[int, str, Path, Any]] = field(default_factory=list)  # (skill id, clip name, file, clip)
    excluded: list[dict[str, Any]] = field(default_factory=list)
    failed_included: list[dict[str, Any]] = field(default_factory=list)
    cuts: list[dict[str, Any]] = field(default_factory=list)  # [cycles]: the segment kept of every packed clip


def _select_clips(spec: DatasetSpec, resolved: list[ResolvedSkill], cdir: Path, robot: Any, model: mujoco.MjModel,
                  thr: Any, exclude: bool, say: Callable[[str], None]) -> _Selection:
    """Read and check every resolved clip. Quality is always evaluated (it is cheap) and recorded; failing
    clips are dropped only with ``exclude``. With ``[cycles]`` each kept clip is cut to its cycle."""
    from motionkit.clip import read_clip
    from motionkit.quality import evaluate_clip

    fps = robot.control_rate
    sel = _Selection()
    for sid, r in enumerate(resolved):
        for name in r.clips:
            f = cdir / f"{name}.h5"
            say(f"reading {f}")
            clip = read_clip(f)
            _check_clip(clip, f, name, robot, model, fps, spec.path)
            short = _too_short(clip, spec, fps)
            if short is not None:
                sel.excluded.append({"clip": name, "skill": r.name, "file": str(f), "reasons": [short]})
                continue
            say(f"checking {name}")
            rep = evaluate_clip(clip, robot, thr, path=f)
            _check_consistent(rep, f)
            if not rep.passed:
                entry = {"clip": name, "skill": r.name, "file": str(f), "reasons": list(rep.reasons)}
                if exclude:
                    sel.excluded.append(entry)
                    continue
                sel.failed_included.append(entry)
            if spec.cycles is not None:
                cut = cut_cycle(clip, spec.cycles)
                if cut.stop - cut.start < spec.history:
                    sel.excluded.append({"clip": name, "skill": r.name, "file": str(f), "reasons": [
                        f"its cycle of {cut.stop - cut.start} frames < history {spec.history}"]})
                    continue
                sel.cuts.append(cut.to_dict(name, fps))
                say(f"{name}: cycle [{cut.start}, {cut.stop}) of {cut.frames} frames, score {cut.score:.3f}")
                clip = slice_clip(clip, cut.start, cut.stop)
            sel.used.append((sid, name, f, clip))
    return sel


def _check_every_skill_used(spec: DatasetSpec, resolved: list[ResolvedSkill], sel: _Selection, cdir: Path) -> None:
    """Every skill keeps at least one clip; else one error with the first reasons its clips were excluded."""
    empty = [r.name for sid, r in enumerate(resolved) if not any(u[0] == sid for u in sel.used)]
    if empty:
        bad = [e for e in sel.excluded if e["skill"] in empty]
        detail = "; ".join(f"{e['clip']}: {e['reasons'][0]}" for e in bad[:2]) + (
            f"; and {len(bad) - 2} more" if len(bad) > 2 else "")
        raise ConfigError(f"skill(s) {', '.join(repr(n) for n in empty)} have no usable clip, all {len(bad)} were "
                          f"excluded ({detail}); see `motionkit validate {cdir}`, fix the clips, or pack them anyway "
                          "with exclude_failed = false or --include-failed", spec.path)


@dataclass
class _Frames:
    """Every packed frame and AMP window, concatenated over the used clips in order."""

    features: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    foot_contact: np.ndarray
    frame_clip: np.ndarray
    frame_index: np.ndarray
    windows: np.ndarray
    window_frame: np.ndarray
    window_clip: np.ndarray
    window_skill: np.ndarray


def _frames(spec: DatasetSpec, used: list[tuple[int, str, Path, Any]], model: mujoco.MjModel, fspec: FeatureSpec,
            noise_joints: list[str], noise_qpos: np.ndarray, noise_dof: np.ndarray, skills_hot: int) -> _Frames:
    """Features, noise and windows of the used clips. ``[noise]`` replaces the positions (qpos indices
    ``noise_qpos``) and velocities (``noise_dof``) of ``noise_joints`` by Gaussian noise (one generator,
    seeded once, over the clips in order); features by forward kinematics and backward differences, the
    environment's path (:mod:`motionkit.features`); windows end at frames t >= history, oldest first."""
    H = spec.history
    rng = np.random.default_rng(spec.noise.seed) if spec.noise is not None else None
    feats, qpos, qvel, fclip, findex, windows, wframe, wclip, wskill = [], [], [], [], [], [], [], [], []
    contact: list[np.ndarray] = []
    offset = 0
    for c, (sid, name, f, clip) in enumerate(used):
        T = clip.num_frames
        if T < H + 1:
            raise ConfigError(f"clip '{name}' has {T} frames; an AMP window of history {H} needs at least {H + 1}",
                              spec.path)
        clip_qpos = np.array(clip.qpos, dtype=float)
        clip_qvel = np.array(clip.qvel, dtype=float)
        if spec.noise is not None:  # the substituted joints' data is noise; everything else follows from it
            pos = noise_positions(rng, T, len(noise_joints), spec.noise.sigma, clip.fps, spec.noise.correlation_s)
            clip_qpos[:, noise_qpos] = pos
            clip_qvel[:, noise_dof] = noise_velocities(pos, clip.fps)
        # one path with the environment: forward kinematics of the configurations, velocities as
        # backward differences of consecutive frames (motionkit.features)
        x = sequence_features(state_from_qpos(model, fspec, clip_qpos), fspec, 1.0 / clip.fps)
        t = np.arange(H, T)  # windows end at t >= H: row 0 has no earlier frame to difference
        hist = x[t[:, None] + np.arange(-H + 1, 1)[None, :]]  # (W_c, H, D), oldest first
        windows.append(amp_observation(hist, sid, skills_hot).astype(np.float32))
        wframe.append(offset + t)
        wclip.append(np.full(len(t), c))
        wskill.append(np.full(len(t), sid))
        feats.append(x)
        qpos.append(clip_qpos)
        qvel.append(clip_qvel)
        contact.append(np.asarray(clip.foot_contact, dtype=bool))
        fclip.append(np.full(T, c))
        findex.append(np.arange(T))
        offset += T
    return _Frames(features=np.concatenate(feats), qpos=np.concatenate(qpos), qvel=np.concatenate(qvel),
                   foot_contact=np.concatenate(contact), frame_clip=np.concatenate(fclip),
                   frame_index=np.concatenate(findex), windows=np.concatenate(windows),
                   window_frame=np.concatenate(wframe), window_clip=np.concatenate(wclip),
                   window_skill=np.concatenate(wskill))


def _model_joints(model: mujoco.MjModel) -> list[list[Any]]:
    """[name, kind (free/ball/slide/hinge), qpos address, dof address] of every joint of the model."""
    model_joints = []
    for j in range(model.njnt):
        kind = mujoco.mjtJoint(model.jnt_type[j]).name.removeprefix("mjJNT_").lower()
        model_joints.append([model.joint(j).name, kind,
                             int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])])
    return model_joints


def _noise_meta(spec: DatasetSpec, layout: Any, noise_joints: list[str], noise_mask: np.ndarray) -> dict[str, Any]:
    """The dataset's record of ``[noise]`` (empty without one)."""
    if spec.noise is None:
        return {}
    names = layout.column_names
    return {"groups": list(spec.noise.groups), "joints": noise_joints, "sigma": spec.noise.sigma,
            "seed": spec.noise.seed, "correlation_s": spec.noise.correlation_s,
            "velocity": "backward differences of the noise positions at the clip fps; feet and "
                        "hand positions by forward kinematics of the substituted configuration",
            "columns": [names[i] for i in np.flatnonzero(noise_mask)]}


def build_dataset(
    spec: DatasetSpec,
    *,
    clips_dir: str | Path | None = None,
    include_failed: bool = False,
    thresholds: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[Any, list[ResolvedSkill]]:
    """Resolve, read, check and compute everything; write nothing. Returns (AmpDataset, skills)."""
    from motionkit.dataset import AmpDataset
    from motionkit.fileio import sha256_file
    from motionkit.manifest import Manifest
    from motionkit.quality import Thresholds

    say = progress or (lambda msg: None)
    where = spec.path
    cdir = Path(clips_dir) if clips_dir is not None else spec.default_clips_dir

    # ---- robot, features, noise columns
    robot = _load_robot(spec)
    fps = robot.control_rate
    try:
        fspec = FeatureSpec.build(robot, spec.features)
    except ConfigError as e:
        raise ConfigError(e.message, where) from None
    layout = fspec.layout
    noise_joints, noise_mask = _noise_columns(spec, robot, fspec)

    # ---- skills -> clip files
    resolved = resolve_skills(spec, Manifest.load(spec.manifest), cdir)
    _check_clip_files(spec, resolved, cdir)

    # ---- read and check clips
    exclude = spec.exclude_failed and not include_failed
    thr = Thresholds.load(thresholds if thresholds is not None else spec.quality_thresholds)
    model = robot.model
    noise_qpos = robot.qpos_indices(noise_joints, model) if noise_joints else np.zeros(0, dtype=np.int64)
    noise_dof = robot.dof_indices(noise_joints, model) if noise_joints else np.zeros(0, dtype=np.int64)
    sel = _select_clips(spec, resolved, cdir, robot, model, thr, exclude, say)
    used = sel.used
    _check_every_skill_used(spec, resolved, sel, cdir)

    # ---- features, noise, windows
    H = spec.history
    fr = _frames(spec, used, model, fspec, noise_joints, noise_qpos, noise_dof,
                 len(resolved) if spec.condition_on_skill else 0)
    count = np.bincount(fr.window_skill, minlength=len(resolved))
    clip_frames = np.array([u[3].num_frames for u in used])
    ds = AmpDataset(
        name=spec.name, description=spec.description, robot=robot.name, fps=fps, history=H,
        skill_names=[r.name for r in resolved], one_hot=spec.condition_on_skill,
        skills=[{"name": r.name, "source": r.source, "clips": r.clips} for r in resolved],
        layout=layout, joints=list(fspec.joints), feet_bodies=list(fspec.feet_bodies),
        hand_bodies=list(fspec.hand_bodies),
        features=fr.features, qpos=fr.qpos, qvel=fr.qvel,
        frame_clip=fr.frame_clip, frame_index=fr.frame_index,
        clip_names=[u[1] for u in used], clip_offsets=np.concatenate([[0], np.cumsum(clip_frames)[:-1]]),
        clip_frames=clip_frames, clip_skill=np.array([u[0] for u in used]),
        clip_files=[str(u[2]) for u in used], clip_sha256=[sha256_file(u[2]) for u in used],
        clip_source_sha256=[u[3].source_sha256 for u in used],
        windows=fr.windows, window_frame=fr.window_frame, window_clip=fr.window_clip,
        window_skill=fr.window_skill, skill_window_start=np.concatenate([[0], np.cumsum(count)[:-1]]),
        skill_window_count=count,
        feature_mean=fr.features.mean(axis=0), feature_std=fr.features.std(axis=0), noise_columns=noise_mask,
        model_joints=_model_joints(model), noise=_noise_meta(spec, layout, noise_joints, noise_mask),
        excluded=sel.excluded,
        foot_contact=fr.foot_contact,
        cycles={} if spec.cycles is None else {
            "criterion": CYCLE_CRITERION, "min_s": spec.cycles.min_s, "max_s": spec.cycles.max_s,
            "tolerance": spec.cycles.tolerance, "clips": sel.cuts},
        spec_text=spec.text, spec_path=str(spec.path) if spec.path else "",
        quality={"exclude_failed": exclude, "thresholds": thr.to_dict(), "failed_included": sel.failed_included},
        motionkit_version=__version__,
    )
    ds.check(where)
    return ds, resolved


def pack(
    spec: DatasetSpec | str | Path,
    out: str | Path | None = None,
    *,
    force: bool = False,
    clips_dir: str | Path | None = None,
    include_failed: bool = False,
    thresholds: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> PackResult:
    """Pack a dataset spec into an AMP dataset file (default ``<clips dir>/<name>.h5``).

    Nothing is written when anything is wrong; an existing output is kept
    unless ``force``.
    """
    from motionkit.dataset import write_dataset

    t0 = time.perf_counter()
    spec = spec if isinstance(spec, DatasetSpec) else DatasetSpec.load(spec)
    out = Path(out) if out is not None else default_output(spec, Path(clips_dir) if clips_dir else None)
    if out.exists() and not force:
        raise MotionkitError("output exists; use --force to overwrite", out)
    ds, resolved = build_dataset(spec, clips_dir=clips_dir, include_failed=include_failed, thresholds=thresholds,
                                 progress=progress)
    write_dataset(ds, out, force=force)
    ds.path = out
    return PackResult(path=out, dataset=ds, skills=resolved, seconds=time.perf_counter() - t0)

"""Evaluate clips: :func:`evaluate_clip` runs every check of :mod:`motionkit.quality.checks` on one clip;
:func:`validate_clips` does it for the clip files under some paths."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

from motionkit.clip import SCHEMA, RobotClip, read_clip
from motionkit.errors import MotionkitError, SchemaError
from motionkit.quality import checks as C
from motionkit.quality.context import _context, check_compatible
from motionkit.quality.report import QualityReport, QualitySeries
from motionkit.quality.thresholds import Thresholds
from motionkit.robot import RobotSpec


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
    T, fps = clip.num_frames, float(clip.fps)
    body_name = lambda b: m.body(int(b)).name  # noqa: E731
    fr = C.pose_frames(clip, spec, ctx, thr)
    contact = np.asarray(clip.foot_contact, dtype=bool)
    notes: list[str] = []
    if clip.source_contact is not None:
        intended, skating_contact = np.asarray(clip.source_contact, dtype=bool), "source_contact"
    else:
        intended, skating_contact = contact, "foot_contact"
        notes.append("skating judged on foot_contact: the clip file has no source_contact (written before "
                     "2026-12-18, or simulated motion); on physical labels a sliding foot is not counted")
    names, q = list(clip.joint_names), np.asarray(clip.joint_pos, dtype=float)
    v = C.Verdict()
    fields = {
        **C.check_penetration(fr, spec, thr, v, body_name),
        **C.check_skating(fr, intended, fps, spec.contact_height, thr, v),
        **C.check_self_collision(fr, thr, v, body_name),
        **C.check_joint_limits(q, names, spec, thr, v),
        **C.check_smoothness(q, names, fps, thr, v),
        **C.check_residuals(clip, thr, v),
        **C.check_consistency(clip, fr, q, names, spec, m, thr, v),
        **C.gait_figures(clip, fr, contact, spec, fps),
        **C.check_degenerate(clip, thr, v),
    }
    pen, floor_speed = fields.pop("_penetration"), fields.pop("_floor_speed")
    style = {}
    if source is not None:
        from motionkit.style import style_figures

        style = style_figures(clip, spec, source, fr.sole_z)
    speed_c = np.linalg.norm(np.gradient(fr.centre[:, :, :2], 1.0 / fps, axis=0), axis=-1) if T > 1 \
        else np.zeros((T, 2))
    series = QualitySeries(sole_z=fr.sole_z, sole_centre=fr.centre, foot_speed=speed_c, floor_speed=floor_speed,
                           contact=contact, intended=intended, penetration=pen, self_collision=fr.self_depth, jerk_spikes=fields["jerk_spike_frames"])
    return QualityReport(
        clip=clip.clip, robot=clip.robot, path=None if path is None else str(path),
        frames=T, fps=fps, duration=clip.duration, passed=not v.reasons, reasons=v.reasons, checks=v.checks,
        **fields, skating_contact=skating_contact, style=style, notes=notes,
        flagged_frames={k: f for k, f in v.flagged.items() if f and not v.checks.get(k, True)},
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

"""Rerun recordings of robot clips: `motionkit view` (rerun-sdk 0.41).

One recording holds one or more clips side by side. Per clip, under
``world/<label>`` (label = ``<robot>_<clip>``, offset sideways by ``spacing``
metres per clip along -Y):

- ``robot/<body>``: the body's world pose (Transform3D) per frame; its visual
  geometry is logged once, static, in the body frame: ``mesh`` (all mesh geoms
  of the body merged into one Mesh3D with per-vertex colours) and ``boxes``,
  ``spheres``, ``ellipsoids``, ``capsules``, ``cylinders`` for primitives.
  Bodies without visual geoms (contype = conaffinity = 0) show their
  collision geoms instead.
- ``contacts``: a green point at each foot's sole centre while in contact.
- ``failed``: a red point above the root on frames a quality check flags,
  labelled with the checks.
- ``skeleton``: the source BVH's keypoints (points) and bones (line strips),
  normalised and scaled as retargeting does, offset sideways by
  ``skeleton_offset`` metres (+Y, the robot's left).

Time series under ``plots/<label>``: ``joints/<joint>`` (position, lower and
upper limit), ``ik_residual`` (one series per target; ``ik_residual_rot`` for
orientation errors when the clip has them), ``foot_height`` (lowest
sole point, left/right) and ``depth`` (floor penetration and self-collision).
Extra series of a :class:`ViewItem` (``scalars``, e.g. a policy rollout's base
velocity against its target) go to ``plots/<label>/<name>``. ``report/<label>`` holds the quality report as a text document. Timelines:
``frame`` (sequence) and ``time`` (seconds), at the clip's own fps.
"""

from __future__ import annotations

import re
import sys
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from motionkit.clip import RobotClip
from motionkit.errors import MotionkitError
from motionkit.quality import QualityReport
from motionkit.robot import RobotSpec

APP_ID = "motionkit"
GREEN = (40, 200, 80, 255)
RED = (230, 40, 40, 255)
SKELETON_COLOR = (70, 130, 230, 255)


@dataclass
class ViewItem:
    """One clip to draw: the clip, its robot, its quality report, and optionally its source BVH."""

    clip: RobotClip
    spec: RobotSpec
    report: QualityReport | None = None
    bvh: Path | None = None
    label: str = ""
    # extra time series, logged under plots/<label>/<name>: name -> (series names, (T, k) values)
    scalars: dict[str, tuple[list[str], np.ndarray]] = field(default_factory=dict)


def _label(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_") or "clip"


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    q = np.asarray(q_wxyz, dtype=np.float32)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def _rgba(m: mujoco.MjModel, g: int) -> np.ndarray:
    rgba = m.geom_rgba[g].copy()
    mat = int(m.geom_matid[g])
    if mat >= 0:
        rgba = m.mat_rgba[mat].copy()
    return (np.clip(rgba, 0, 1) * 255).astype(np.uint8)


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    n = np.zeros_like(v)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # area-weighted
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.linalg.norm(n, axis=1, keepdims=True).clip(1e-12)


def _geom_pose(m: mujoco.MjModel, g: int) -> tuple[np.ndarray, np.ndarray]:
    Rg = np.empty(9)
    mujoco.mju_quat2Mat(Rg, m.geom_quat[g])
    return m.geom_pos[g].copy(), Rg.reshape(3, 3)


def body_parts(m: mujoco.MjModel) -> dict[int, dict[str, dict[str, np.ndarray]]]:
    """Per body id: its drawable geometry in the body frame, as plain arrays.

    Keys: ``mesh`` (vertex_positions, triangle_indices, vertex_normals,
    vertex_colors: the body's mesh geoms merged) and ``boxes``, ``spheres``,
    ``ellipsoids``, ``capsules``, ``cylinders`` (keyword arrays of the rerun
    archetype of the same kind). Visual geoms (contype = conaffinity = 0) are
    used; a body without any shows its collision geoms. Fully transparent
    geoms, planes, height fields and SDFs are skipped.
    """
    visual = (m.geom_contype == 0) & (m.geom_conaffinity == 0)
    out: dict[int, dict[str, dict[str, np.ndarray]]] = {}
    for b in range(1, m.nbody):
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b]
        geoms = [g for g in geoms if visual[g]] or geoms
        geoms = [g for g in geoms if m.geom_rgba[g, 3] > 0 or int(m.geom_matid[g]) >= 0]
        verts, faces, colors = [], [], []
        prims: dict[str, dict[str, list]] = {}
        nv = 0

        def add(kind: str, **kw: object) -> None:
            d = prims.setdefault(kind, {})
            for k, v in kw.items():
                d.setdefault(k, []).append(v)

        for g in geoms:
            t = int(m.geom_type[g])
            pos, Rg = _geom_pose(m, g)
            quat = _xyzw(m.geom_quat[g])
            size = m.geom_size[g]
            rgba = _rgba(m, g)
            if t == mujoco.mjtGeom.mjGEOM_MESH:
                mid = int(m.geom_dataid[g])
                va, vn = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
                fa, fnum = m.mesh_faceadr[mid], m.mesh_facenum[mid]
                verts.append(m.mesh_vert[va : va + vn] @ Rg.T + pos)
                faces.append(m.mesh_face[fa : fa + fnum] + nv)
                colors.append(np.tile(rgba, (vn, 1)))
                nv += vn
            elif t == mujoco.mjtGeom.mjGEOM_BOX:
                add("boxes", centers=pos, half_sizes=size.copy(), quaternions=quat, colors=rgba)
            elif t == mujoco.mjtGeom.mjGEOM_SPHERE:
                add("spheres", centers=pos, half_sizes=np.full(3, size[0]), quaternions=quat, colors=rgba)
            elif t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
                add("ellipsoids", centers=pos, half_sizes=size.copy(), quaternions=quat, colors=rgba)
            elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
                # rerun capsules start at their translation and run along their +Z for `length`
                add("capsules", translations=pos - Rg[:, 2] * size[1], lengths=2 * size[1], radii=size[0],
                    quaternions=quat, colors=rgba)
            elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
                add("cylinders", centers=pos, lengths=2 * size[1], radii=size[0], quaternions=quat, colors=rgba)
        parts: dict[str, dict[str, np.ndarray]] = {}
        if verts:
            v = np.concatenate(verts).astype(np.float32)
            f = np.concatenate(faces).astype(np.uint32)
            parts["mesh"] = {"vertex_positions": v, "triangle_indices": f, "vertex_normals": _vertex_normals(v, f),
                             "vertex_colors": np.concatenate(colors)}
        for kind, kw in prims.items():
            parts[kind] = {k: np.asarray(v) for k, v in kw.items()}
        if parts:
            out[b] = parts
    return out


def body_geometry(m: mujoco.MjModel) -> dict[int, dict[str, object]]:
    """Per body id: rerun archetypes of :func:`body_parts`."""
    import rerun as rr

    solid = rr.components.FillMode.Solid
    kinds = {
        "mesh": lambda kw: rr.Mesh3D(**kw),
        "boxes": lambda kw: rr.Boxes3D(fill_mode=solid, **kw),
        "spheres": lambda kw: rr.Ellipsoids3D(fill_mode=solid, **kw),
        "ellipsoids": lambda kw: rr.Ellipsoids3D(fill_mode=solid, **kw),
        "capsules": lambda kw: rr.Capsules3D(**kw),
        "cylinders": lambda kw: rr.Cylinders3D(fill_mode=solid, **kw),
    }
    return {b: {k: kinds[k](kw) for k, kw in parts.items()} for b, parts in body_parts(m).items()}


def source_skeleton(bvh: Path, clip: RobotClip) -> tuple[dict[str, np.ndarray], list[tuple[str, str]]]:
    """Keypoints of the clip's source motion at the clip's rate, normalised and scaled as
    retargeting does (prepare_human, times ``solver_settings['scale']``), and the bones."""
    from motionkit.retarget.post import resample_linear
    from motionkit.retarget.targets import KEYPOINT_PARENT, prepare_human
    from motionkit.skeleton import extract_keypoints, load_motion, recorded_map

    motion, skel = load_motion(bvh, recorded_map(clip.skeleton))
    human = prepare_human(extract_keypoints(motion, skel))
    scale = float(clip.solver_settings.get("scale", 1.0))
    pts = {k: resample_linear(p * scale, human.fps, clip.fps) for k, p in human.points.items()}
    n = next(iter(pts.values())).shape[0]
    if abs(n - clip.num_frames) > 1:
        print(f"motionkit: warning: {bvh}: source gives {n} frames at {clip.fps:g} Hz, clip has "
              f"{clip.num_frames} (a frame range?); drawing the overlap", file=sys.stderr)
    bones = [(k, p) for k, p in KEYPOINT_PARENT.items() if k in pts and p in pts]
    return pts, bones


def log_clips(
    rec: object,
    items: list[ViewItem],
    *,
    spacing: float = 2.0,
    skeleton_offset: float = 1.0,
) -> None:
    """Log ``items`` side by side to the rerun recording ``rec``."""
    import rerun as rr

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    labels: set[str] = set()
    lo = np.array([np.inf, np.inf])
    hi = -lo
    for i, item in enumerate(items):
        label = _label(item.label or f"{item.clip.robot}_{item.clip.clip}")
        base = label
        k = 2
        while label in labels:
            label, k = f"{base}_{k}", k + 1
        labels.add(label)
        item.label = label
        off = np.array([0.0, -spacing * i, 0.0])
        xy = item.clip.root_pos[:, :2] + off[:2]
        lo, hi = np.minimum(lo, xy.min(axis=0)), np.maximum(hi, xy.max(axis=0))
        _log_item(rec, item, off, skeleton_offset)
    if np.isfinite(lo).all():
        centre = np.append(0.5 * (lo + hi), -0.001)
        half = np.append(0.5 * (hi - lo) + 1.5, 0.001)
        rec.log("world/floor", rr.Boxes3D(centers=[centre], half_sizes=[half], colors=[(150, 150, 150, 255)],
                                          fill_mode=rr.components.FillMode.Solid), static=True)


def _log_item(rec: object, item: ViewItem, offset: np.ndarray, skeleton_offset: float) -> None:
    """Log one clip under ``world/<label>``, ``report/<label>`` and ``plots/<label>`` (see the module doc)."""
    import rerun as rr

    clip, spec = item.clip, item.spec
    m = spec.ik_model
    if clip.qpos.shape[1] != m.nq:
        raise MotionkitError(f"clip {clip.clip}: qpos has {clip.qpos.shape[1]} columns, robot {spec.name} has "
                             f"nq = {m.nq}")
    frames = np.arange(clip.num_frames)
    times = frames / clip.fps
    idx = [rr.TimeColumn("frame", sequence=frames), rr.TimeColumn("time", duration=times)]
    root = f"world/{item.label}"
    rec.log(root, rr.Transform3D(translation=offset), static=True)
    _log_robot(rec, root, m, clip.qpos, idx)
    _log_contacts(rec, root, item, idx)
    if item.report is not None:
        _log_flags(rec, root, item.report, clip)
        _log_report(rec, item.label, item.report, clip)
    if item.bvh is not None:
        _log_skeleton(rec, root, item.bvh, clip, skeleton_offset)
    _log_joint_series(rec, f"plots/{item.label}", clip, spec, idx)
    _log_clip_series(rec, f"plots/{item.label}", item, idx)


def _body_poses(m: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions (T, nbody, 3) and wxyz quaternions (T, nbody, 4) of every body of ``m`` at each ``qpos``."""
    T = qpos.shape[0]
    d = mujoco.MjData(m)
    pos = np.empty((T, m.nbody, 3))
    quat = np.empty((T, m.nbody, 4))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        pos[t] = d.xpos
        quat[t] = d.xquat
    return pos, quat


def _log_robot(rec: object, root: str, m: mujoco.MjModel, qpos: np.ndarray, idx: list) -> None:
    """``<root>/robot/<body>``: each body's visual geometry (static, body frame) and its world pose per frame."""
    import rerun as rr

    pos, quat = _body_poses(m, qpos)
    for b, arche in body_geometry(m).items():
        path = f"{root}/robot/{_label(m.body(b).name)}"
        for kind, a in arche.items():
            rec.log(f"{path}/{kind}", a, static=True)
        rec.send_columns(path, indexes=idx, columns=rr.Transform3D.columns(
            translation=pos[:, b].astype(np.float32), quaternion=_xyzw(quat[:, b])))


def _log_contacts(rec: object, root: str, item: ViewItem, idx: list) -> None:
    """``<root>/contacts``: a green point at each foot's sole centre on its contact frames (none: nothing logged)."""
    import rerun as rr

    clip, rep = item.clip, item.report
    if rep is not None and rep.series is not None:
        centres = rep.series.sole_centre
    else:
        centres = clip.feet_pos_world
    contact = np.asarray(clip.foot_contact, dtype=bool)
    pts = [centres[t, contact[t]] for t in range(clip.num_frames)]
    lens = [len(p) for p in pts]
    if sum(lens):
        rec.send_columns(f"{root}/contacts", indexes=idx, columns=rr.Points3D.columns(
            positions=np.concatenate(pts).astype(np.float32), colors=np.tile(GREEN, (sum(lens), 1)),
            radii=np.full(sum(lens), 0.03, dtype=np.float32)).partition(lens))


def _frame_flags(rep: QualityReport, T: int) -> dict[int, list[str]]:
    """``{frame: [checks flagging it]}`` over the report's flagged runs, frames below ``T`` only."""
    flags: dict[int, list[str]] = {}
    for check, runs in rep.flagged_frames.items():
        for s, e in runs:
            for f in range(s, min(e, T)):
                flags.setdefault(f, []).append(check)
    return flags


def _log_flags(rec: object, root: str, rep: QualityReport, clip: RobotClip) -> None:
    """``<root>/failed``: a red point above the root, labelled with the checks, on every flagged frame, cleared on
    the others (no flagged frame: nothing logged)."""
    import rerun as rr

    flags = _frame_flags(rep, clip.num_frames)
    if not flags:
        return
    fr = np.array(sorted(flags))
    p = clip.root_pos[fr] + np.array([0.0, 0.0, 0.6])
    rec.send_columns(f"{root}/failed", indexes=[rr.TimeColumn("frame", sequence=fr),
                                                rr.TimeColumn("time", duration=fr / clip.fps)],
                     columns=rr.Points3D.columns(
                         positions=p.astype(np.float32), colors=np.tile(RED, (len(fr), 1)),
                         radii=np.full(len(fr), 0.05, dtype=np.float32),
                         labels=[", ".join(flags[f]) for f in fr]))
    # clear the marker on frames without a flag
    clear = np.setdiff1d(np.arange(clip.num_frames), fr)
    if clear.size:
        rec.send_columns(f"{root}/failed", indexes=[rr.TimeColumn("frame", sequence=clear),
                                                    rr.TimeColumn("time", duration=clear / clip.fps)],
                         columns=rr.Points3D.columns(positions=np.zeros((0, 3), np.float32))
                         .partition(np.zeros(clear.size, dtype=int)))


def _log_report(rec: object, label: str, rep: QualityReport, clip: RobotClip) -> None:
    """``report/<label>``: the quality verdict and its reasons as a markdown document (static)."""
    import rerun as rr

    text = [f"# {clip.robot} / {clip.clip}: {'PASS' if rep.passed else 'FAIL'}", ""]
    text += [f"- {r}" for r in rep.reasons] or ["all checks passed"]
    rec.log(f"report/{label}", rr.TextDocument("\n".join(text), media_type="text/markdown"), static=True)


def _log_skeleton(rec: object, root: str, bvh: Path, clip: RobotClip, skeleton_offset: float) -> None:
    """``<root>/skeleton``: the source BVH's keypoints and bones per frame, ``skeleton_offset`` to the robot's left."""
    import rerun as rr

    kp, bones = source_skeleton(bvh, clip)
    names = list(kp)
    n = min(clip.num_frames, next(iter(kp.values())).shape[0])
    P = np.stack([kp[k][:n] for k in names], axis=1).astype(np.float32)  # (n, K, 3)
    sk = f"{root}/skeleton"
    rec.log(sk, rr.Transform3D(translation=[0.0, skeleton_offset, 0.0]), static=True)
    frames = np.arange(clip.num_frames)
    sidx = [rr.TimeColumn("frame", sequence=frames[:n]), rr.TimeColumn("time", duration=(frames / clip.fps)[:n])]
    rec.send_columns(f"{sk}/points", indexes=sidx, columns=rr.Points3D.columns(
        positions=P.reshape(-1, 3), colors=np.tile(SKELETON_COLOR, (n * len(names), 1)),
        radii=np.full(n * len(names), 0.02, dtype=np.float32)).partition([len(names)] * n))
    bi = [(names.index(a), names.index(b)) for a, b in bones]
    strips = P[:, [[a, b] for a, b in bi]].reshape(n * len(bi), 2, 3)
    rec.send_columns(f"{sk}/bones", indexes=sidx, columns=rr.LineStrips3D.columns(
        strips=list(strips), colors=np.tile(SKELETON_COLOR, (n * len(bi), 1)),
        radii=np.full(n * len(bi), 0.008, dtype=np.float32)).partition([len(bi)] * n))


def _log_joint_series(rec: object, plots: str, clip: RobotClip, spec: RobotSpec, idx: list) -> None:
    """``<plots>/joints/<joint>``: each joint's position, with its lower and upper limit where both are finite."""
    import rerun as rr

    T = clip.num_frames
    lim = spec.joint_limits(list(clip.joint_names))
    q = np.asarray(clip.joint_pos, dtype=float)
    for k, j in enumerate(clip.joint_names):
        path = f"{plots}/joints/{_label(j)}"
        if np.isfinite(lim[k]).all():
            vals = np.stack([q[:, k], np.full(T, lim[k, 0]), np.full(T, lim[k, 1])], axis=1)
            rec.log(path, rr.SeriesLines(names=[j, "lower", "upper"],
                                         colors=[(31, 119, 180), (120, 120, 120), (120, 120, 120)]), static=True)
        else:
            vals = q[:, k : k + 1]
            rec.log(path, rr.SeriesLines(names=[j]), static=True)
        rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=vals))


def _log_series(rec: object, path: str, names: list[str], values: np.ndarray, idx: list) -> None:
    """One plot: its series names (static) and the (T, k) ``values`` per frame."""
    import rerun as rr

    rec.log(path, rr.SeriesLines(names=names), static=True)
    rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=values))


def _log_clip_series(rec: object, plots: str, item: ViewItem, idx: list) -> None:
    """``<plots>/``: IK residuals (position; orientation where the clip has them), foot heights, the item's extra
    ``scalars`` and, with a quality report, floor penetration and self-collision depth."""
    clip, rep = item.clip, item.report
    if clip.ik_residual.shape[1]:
        _log_series(rec, f"{plots}/ik_residual", list(clip.target_names), clip.ik_residual, idx)
    rot = getattr(clip, "ik_residual_rot", None)
    if rot is not None and np.asarray(rot).shape[1] == len(clip.target_names) and len(clip.target_names):
        _log_series(rec, f"{plots}/ik_residual_rot", list(clip.target_names), np.asarray(rot), idx)
    fh = rep.series.sole_z if rep is not None and rep.series is not None else clip.foot_height
    _log_series(rec, f"{plots}/foot_height", ["left", "right"], fh, idx)
    for name, (names, vals) in item.scalars.items():
        vals = np.asarray(vals, dtype=float).reshape(clip.num_frames, -1)
        _log_series(rec, f"{plots}/{_label(name)}", list(names), vals, idx)
    if rep is not None and rep.series is not None:
        _log_series(rec, f"{plots}/depth", ["floor penetration", "self-collision"],
                    np.stack([rep.series.penetration, rep.series.self_collision], axis=1), idx)


def write_rrd(
    items: list[ViewItem], path: str | Path, *, force: bool = False, spacing: float = 2.0,
    skeleton_offset: float = 1.0,
) -> Path:
    """Write a recording of ``items`` to ``path`` atomically (nothing is left behind on error)."""
    import rerun as rr

    from motionkit.fileio import atomic_output

    path = Path(path)
    strict = rr.strict_mode()
    rr.set_strict_mode(True)  # a logging error must fail the command, not leave a half-drawn recording
    try:
        with atomic_output(path, force=force) as tmp:
            rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
            try:
                rec.save(tmp)
                log_clips(rec, items, spacing=spacing, skeleton_offset=skeleton_offset)
                rec.flush()
            finally:
                rec.disconnect()
            if not tmp.is_file() or tmp.stat().st_size == 0:
                raise MotionkitError("rerun wrote no data", path)
    finally:
        rr.set_strict_mode(strict)
    return path


def spawn_viewer(items: list[ViewItem], *, spacing: float = 2.0, skeleton_offset: float = 1.0) -> None:
    """Start a rerun viewer and stream ``items`` to it."""
    import rerun as rr

    rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
    rec.spawn()
    log_clips(rec, items, spacing=spacing, skeleton_offset=skeleton_offset)
    rec.flush()

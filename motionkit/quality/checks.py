"""The quality checks, one function each, on the per-frame measurements of :func:`pose_frames`.

Each check records whether it ran and passed in a :class:`Verdict` (with the reason, stating its
threshold, when it failed, and the frames beyond the threshold) and returns its fields of the
:class:`~motionkit.quality.report.QualityReport`.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from motionkit import rotations as R
from motionkit.clip import RobotClip
from motionkit.quality.context import SIDES, _Context, _self_contacts
from motionkit.quality.gait import gait_statistics, runs
from motionkit.quality.thresholds import Thresholds
from motionkit.retarget.post import equality_residual, sole_heights
from motionkit.retarget.post import floor_point_speed
from motionkit.robot import RobotSpec

MAD_TO_SIGMA = 1.4826  # MAD of a normal distribution times this is its standard deviation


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



# --------------------------------------------------------------------------- per-frame kinematics


@dataclass
class Frames:
    """What the per-frame pass (:func:`pose_frames`) measures on the posed model, every frame of a clip."""

    sole_z: np.ndarray  # (T, 2) m, lowest sole point of each foot
    centre: np.ndarray  # (T, 2, 3) m, mean of each foot's sole points, world
    soles: list[np.ndarray]  # per foot (T, P, 3) m, its sole points (robot.toml [feet] points), world
    feet_pos: np.ndarray  # (T, 2, 3) m, foot body origins, world
    geom_pen: np.ndarray  # (T,) m, deepest collision geom below the floor
    geom_pen_body: np.ndarray  # (T,) body of that geom (-1: none)
    self_depth: np.ndarray  # (T,) m, deepest counted self-contact
    constraint_residual: np.ndarray  # (T,) equality-constraint residual recomputed from qpos
    pair_frames: dict[tuple[int, int], int]  # self-collision frames beyond the tolerance, per body pair
    pair_depth: dict[tuple[int, int], float]  # deepest self-contact per body pair
    ignored: set[tuple[int, int]]  # pairs in contact at the nominal pose (not counted when so configured)


def pose_frames(clip: RobotClip, spec: RobotSpec, ctx: _Context, thr: Thresholds) -> Frames:
    """Pose the model at every frame: sole heights, sole centres, floor penetration of every geom,
    self-contacts and closed-chain residuals."""
    m = ctx.model
    d = mujoco.MjData(m)
    T = clip.num_frames
    fr = Frames(sole_z=np.empty((T, 2)), centre=np.empty((T, 2, 3)),
                soles=[np.empty((T, len(ctx.points[i]), 3)) for i in range(2)], feet_pos=np.empty((T, 2, 3)),
                geom_pen=np.zeros(T), geom_pen_body=np.full(T, -1), self_depth=np.zeros(T),
                constraint_residual=np.zeros(T), pair_frames={}, pair_depth={},
                ignored=ctx.nominal if thr.self_collision_ignore_nominal_contacts else set())
    for t in range(T):
        d.qpos[:] = clip.qpos[t]
        mujoco.mj_kinematics(m, d)
        fr.sole_z[t] = sole_heights(spec, m, d)
        for i, b in enumerate(ctx.feet):
            Rb = d.xmat[b].reshape(3, 3)
            fr.soles[i][t] = d.xpos[b] + ctx.points[i] @ Rb.T
            fr.centre[t, i] = fr.soles[i][t].mean(axis=0)
            fr.feet_pos[t, i] = d.xpos[b]
        mujoco.mj_collision(m, d)
        if d.ncon:
            _floor_penetration(ctx, d, fr, t)
            _self_collisions(ctx, d, fr, t, thr)
        if m.neq:
            fr.constraint_residual[t] = equality_residual(m, d)
    return fr


def _floor_penetration(ctx: _Context, d: mujoco.MjData, fr: Frames, t: int) -> None:
    n = d.ncon
    geom, dist = d.contact.geom[:n], d.contact.dist[:n]
    on_floor = (geom[:, 0] == ctx.floor) | (geom[:, 1] == ctx.floor)
    if on_floor.any():
        k = int(np.argmin(np.where(on_floor, dist, np.inf)))
        if dist[k] < 0:
            fr.geom_pen[t] = -dist[k]
            other = geom[k, 1] if geom[k, 0] == ctx.floor else geom[k, 0]
            fr.geom_pen_body[t] = ctx.model.geom_bodyid[other]


def _self_collisions(ctx: _Context, d: mujoco.MjData, fr: Frames, t: int, thr: Thresholds) -> None:
    seen: dict[tuple[int, int], float] = {}
    for pair, dd in _self_contacts(ctx, d):
        if pair in fr.ignored or dd >= 0:
            continue
        seen[pair] = max(seen.get(pair, 0.0), -dd)
    for pair, depth in seen.items():
        fr.self_depth[t] = max(fr.self_depth[t], depth)
        fr.pair_depth[pair] = max(fr.pair_depth.get(pair, 0.0), depth)
        if depth > thr.self_collision_tolerance:
            fr.pair_frames[pair] = fr.pair_frames.get(pair, 0) + 1


# --------------------------------------------------------------------------- checks


class Verdict:
    """The checks run so far (name -> passed), the reasons of the failing ones, in order, and each check's
    flagged frames."""

    def __init__(self) -> None:
        self.checks: dict[str, bool] = {}
        self.reasons: list[str] = []
        self.flagged: dict[str, list[list[int]]] = {}

    def ran(self, check: str, flagged: list[list[int]] | None = None) -> None:
        self.checks[check] = True
        if flagged is not None:
            self.flagged[check] = flagged

    def fail(self, check: str, reason: str) -> None:
        self.checks[check] = False
        self.reasons.append(reason)


def check_penetration(fr: Frames, spec: RobotSpec, thr: Thresholds, v: Verdict, body_name: Any) -> dict[str, Any]:
    """Ground penetration of the sole points and of every collision geom."""
    sole_pen = np.maximum(-fr.sole_z.min(axis=1), 0.0)
    pen = np.maximum(sole_pen, fr.geom_pen)
    worst_t = int(np.argmax(pen))
    pen_max = float(pen[worst_t])
    if pen_max > 1e-9:
        if sole_pen[worst_t] >= fr.geom_pen[worst_t]:
            worst_body = spec.feet[SIDES[int(np.argmin(fr.sole_z[worst_t]))]].body
        else:
            worst_body = body_name(fr.geom_pen_body[worst_t])
    else:
        worst_body = None
    pen_share = float(np.mean(pen > thr.penetration_tolerance))
    v.ran("penetration", runs(pen > thr.penetration_max_depth))
    if pen_max > thr.penetration_max_depth:
        a, b = compared(pen_max * 1e3, thr.penetration_max_depth * 1e3, 1)
        v.fail("penetration", f"ground penetration {a} mm > {b} mm "
               f"(penetration.max_depth) at frame {worst_t} ({worst_body}); {pen_share:.0%} of frames below the floor")
    return {"penetration_max": pen_max, "penetration_sole_max": float(sole_pen.max()),
            "penetration_geom_max": float(fr.geom_pen.max()), "penetration_frame_share": pen_share,
            "penetration_worst_frame": worst_t if pen_max > 1e-9 else None, "penetration_worst_body": worst_body,
            "_penetration": pen}


def check_skating(fr: Frames, intended: np.ndarray, fps: float, contact_height: float, thr: Thresholds,
                  v: Verdict) -> dict[str, Any]:
    """Foot skating: the horizontal speed of the sole points on the floor
    (:func:`motionkit.retarget.post.floor_point_speed`; a foot rolling over heel or toe reads ~0) over
    the intervals where ``intended`` (the source's contact, the intended contact) has the foot down and
    the robot foot has a sole point within ``contact_height`` at both ends. Not the robot's physical
    ``foot_contact`` labels, which leave a sliding foot out by construction (a check that could never
    fail). Also returns ``_floor_speed`` (T, 2) for the plots (NaN off the floor and at the last frame)."""
    T = len(intended)
    step = np.zeros((max(T - 1, 0), 2))
    floor = np.zeros((max(T - 1, 0), 2), dtype=bool)
    for i in range(2):
        step[:, i], floor[:, i] = floor_point_speed(fr.soles[i], fps, contact_height)
    sk_mean, sk_p95, sk_max, sk_n = {}, {}, {}, {}
    skate_flags = np.zeros(T, dtype=bool)
    for i, side in enumerate(SIDES):
        both = intended[:-1, i] & intended[1:, i] & floor[:, i]
        s = step[both, i]
        sk_n[side] = int(s.size)
        sk_mean[side] = float(s.mean()) if s.size else 0.0
        sk_p95[side] = float(np.percentile(s, 95)) if s.size else 0.0
        sk_max[side] = float(s.max()) if s.size else 0.0
        skate_flags[:-1] |= both & (step[:, i] > thr.skating_max_p95)
    v.ran("skating", runs(skate_flags))
    worst_side = max(SIDES, key=lambda s: sk_p95[s])
    if sk_p95[worst_side] > thr.skating_max_p95:
        a, b = compared(sk_p95[worst_side], thr.skating_max_p95, 3)
        v.fail("skating", f"foot skating: {worst_side} foot p95 {a} m/s > {b} m/s (skating.max_p95)")
    floor_speed = np.full((T, 2), np.nan)
    floor_speed[:-1] = np.where(floor, step, np.nan)
    return {"skating_mean": sk_mean, "skating_p95": sk_p95, "skating_max": sk_max, "skating_samples": sk_n,
            "_floor_speed": floor_speed}


def check_self_collision(fr: Frames, thr: Thresholds, v: Verdict, body_name: Any) -> dict[str, Any]:
    """Self-collision depth and the body pairs in contact."""
    T = len(fr.self_depth)
    sc_share = float(np.mean(fr.self_depth > thr.self_collision_tolerance))
    sc_max = float(fr.self_depth.max()) if T else 0.0
    pairs = sorted(fr.pair_depth, key=lambda p: -fr.pair_depth[p])
    sc_pairs = [{"bodies": [body_name(a), body_name(b)], "frames": fr.pair_frames.get((a, b), 0),
                 "max_depth": fr.pair_depth[(a, b)]} for a, b in pairs]
    v.ran("self_collision", runs(fr.self_depth > thr.self_collision_max_depth))
    if sc_max > thr.self_collision_max_depth:
        a, b = sc_pairs[0]["bodies"]
        va, vb = compared(sc_max * 1e3, thr.self_collision_max_depth * 1e3, 1)
        v.fail("self_collision", f"self-collision {va} mm > {vb} mm "
               f"(self_collision.max_depth), worst pair {a} / {b}")
    return {"self_collision_max_depth": sc_max, "self_collision_frame_share": sc_share,
            "self_collision_pairs": sc_pairs,
            "self_collision_ignored_pairs": sorted([body_name(a), body_name(b)] for a, b in fr.ignored)}


def check_joint_limits(q: np.ndarray, names: list[str], spec: RobotSpec, thr: Thresholds,
                       v: Verdict) -> dict[str, Any]:
    """Joint-limit violations beyond the tolerance, the smallest margin and the frames riding a limit."""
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
    v.ran("joint_limits", runs(viol.any(axis=1)) if viol.size else [])
    if n_viol > thr.joint_limits_max_violations:
        v.fail("joint_limits", f"{n_viol} joint-limit violations > {thr.joint_limits_max_violations} "
               f"(joint_limits.max_violations); worst {min_joint} {min_margin:+.3f} rad at frame {min_frame}")
    return {"joint_limit_violations": n_viol, "joint_limit_min_margin": min_margin,
            "joint_limit_min_margin_joint": min_joint, "joint_limit_min_margin_frame": min_frame,
            "joint_limit_violations_by_joint": by_joint, "joint_limit_saturated_frames": saturated}


def check_smoothness(q: np.ndarray, names: list[str], fps: float, thr: Thresholds, v: Verdict) -> dict[str, Any]:
    """Peak joint velocity, acceleration and jerk (finite differences at the clip's rate) and jerk spikes."""
    vel = np.diff(q, axis=0) * fps
    acc = np.diff(q, n=2, axis=0) * fps**2
    pv, pv_t, pv_j = _argmax2(vel)
    pa, pa_t, pa_j = _argmax2(acc)
    spikes, jerk = jerk_spikes(q, fps, thr.smoothness_spike_k, thr.smoothness_spike_floor)
    pj, pj_t, pj_j = _argmax2(jerk)
    v.ran("joint_velocity", runs(np.concatenate([(np.abs(vel) > thr.smoothness_max_joint_velocity).any(axis=1),
                                                 [False]])) if vel.size else [])
    if pv > thr.smoothness_max_joint_velocity:
        a, b = compared(pv, thr.smoothness_max_joint_velocity, 1)
        v.fail("joint_velocity", f"peak joint velocity {a} rad/s > {b} rad/s "
               f"(smoothness.max_joint_velocity): {names[pv_j]} at frame {pv_t}")
    v.ran("jerk_spikes", [[f, f + 1] for f in spikes])
    if len(spikes) > thr.smoothness_max_spikes:
        shown = ", ".join(map(str, spikes[:8])) + (", ..." if len(spikes) > 8 else "")
        v.fail("jerk_spikes", f"{len(spikes)} jerk spikes > {thr.smoothness_max_spikes} (smoothness.max_spikes) "
               f"at frames {shown}")
    return {"peak_joint_velocity": pv, "peak_joint_velocity_joint": None if pv_j is None else names[pv_j],
            "peak_joint_velocity_frame": pv_t,
            "peak_joint_acceleration": pa, "peak_joint_acceleration_joint": None if pa_j is None else names[pa_j],
            "peak_joint_acceleration_frame": None if pa_t is None else pa_t + 1,
            "peak_joint_jerk": pj, "peak_joint_jerk_joint": None if pj_j is None else names[pj_j],
            "peak_joint_jerk_frame": None if pj_t is None else pj_t + 1, "jerk_spike_frames": spikes}


def check_residuals(clip: RobotClip, thr: Thresholds, v: Verdict) -> dict[str, Any]:
    """IK target residuals (position, and rotation when stored) and the closed-chain residual."""
    T = clip.num_frames
    res = np.asarray(clip.ik_residual, dtype=float)
    ik_mean = {n: float(res[:, k].mean()) for k, n in enumerate(clip.target_names)}
    ik_max = {n: float(res[:, k].max()) for k, n in enumerate(clip.target_names)}
    v.ran("ik_residual", runs((res > thr.ik_max_residual_mean).any(axis=1)) if res.size else [])
    bad_targets = [n for n, r in ik_mean.items() if r > thr.ik_max_residual_mean]
    if bad_targets:
        worst = max(bad_targets, key=lambda n: ik_mean[n])
        a, b = compared(ik_mean[worst], thr.ik_max_residual_mean, 3)
        v.fail("ik_residual", f"IK residual mean {a} m > {b} m "
               f"(ik.max_residual_mean) for target(s) {', '.join(bad_targets)}")
    rot = getattr(clip, "ik_residual_rot", None)
    rot = np.zeros((T, 0)) if rot is None else np.asarray(rot, dtype=float)
    names_rot = list(clip.target_names) if rot.shape[1] == len(clip.target_names) else []
    cr = np.asarray(clip.constraint_residual, dtype=float)
    cr_max = float(cr.max()) if cr.size else 0.0
    v.ran("constraint_residual", runs(cr > thr.ik_max_constraint_residual))
    if cr_max > thr.ik_max_constraint_residual:
        v.fail("constraint_residual", f"closed-chain residual {cr_max:.2e} > {thr.ik_max_constraint_residual:.2e} "
               f"(ik.max_constraint_residual)")
    return {"ik_residual_mean": ik_mean, "ik_residual_max": ik_max,
            "ik_residual_rot_mean": {n: float(rot[:, k].mean()) for k, n in enumerate(names_rot)},
            "ik_residual_rot_max": {n: float(rot[:, k].max()) for k, n in enumerate(names_rot)},
            "constraint_residual_max": cr_max}


def check_consistency(clip: RobotClip, fr: Frames, q: np.ndarray, names: list[str], spec: RobotSpec,
                      model: mujoco.MjModel, thr: Thresholds, v: Verdict) -> dict[str, Any]:
    """The stored joint positions, foot heights, feet positions and residuals against their values from qpos."""
    hidx = spec.qpos_indices(names, model)
    errs = {
        "joint_pos": float(np.abs(clip.qpos[:, hidx] - q).max()) if names else 0.0,
        "foot_height": float(np.abs(clip.foot_height - fr.sole_z).max()),
        "feet_pos_world": float(np.abs(clip.feet_pos_world - fr.feet_pos).max()),
    }
    if model.neq:
        errs["constraint_residual"] = float(np.abs(np.asarray(clip.constraint_residual, dtype=float)
                                                   - fr.constraint_residual).max())
    cons_worst = max(errs, key=errs.get)
    cons_err = errs[cons_worst]
    v.ran("consistency")
    if cons_err > thr.consistency_max_error:
        v.fail("consistency", f"stored {cons_worst} differs from the value recomputed from qpos by {cons_err:.2e} > "
               f"{thr.consistency_max_error:.0e} (consistency.max_error)")
    return {"consistency_error": cons_err, "consistency_worst": cons_worst}


def gait_figures(clip: RobotClip, fr: Frames, contact: np.ndarray, spec: RobotSpec, fps: float) -> dict[str, Any]:
    """Contact intervals (the clip's foot contacts), and duty factor, steps and cadence from physical contact
    (sole within [gait] contact_height of the floor, as a policy's contact sensors measure it, with the step
    hysteresis); forward speed along the heading."""
    T = clip.num_frames
    gait = gait_statistics(fr.sole_z <= spec.contact_height, fps, fr.sole_z, spec.step_clearance)
    if T > 1:
        v_xy = np.gradient(np.asarray(clip.root_pos)[:, :2], 1.0 / fps, axis=0)
        yaw = R.yaw_of_quat(np.asarray(clip.root_quat))
        fwd = float(np.mean(v_xy[:, 0] * np.cos(yaw) + v_xy[:, 1] * np.sin(yaw)))
    else:
        fwd = 0.0
    return {"contact_intervals": {s: runs(contact[:, i]) for i, s in enumerate(SIDES)},
            "duty_factor": {s: gait.duty_factor[i] for i, s in enumerate(SIDES)}, "steps": gait.steps,
            "cadence": gait.cadence, "forward_speed": fwd}


def check_degenerate(clip: RobotClip, thr: Thresholds, v: Verdict) -> dict[str, Any]:
    """Clips too short to train on, and locomotion clips whose root goes nowhere."""
    T = clip.num_frames
    root_xy = np.asarray(clip.root_pos, dtype=float)[:, :2]
    travel = float(np.linalg.norm(root_xy - root_xy[:1], axis=-1).max()) if T else 0.0
    travel_speed = travel / clip.duration if T else 0.0
    v.ran("duration")
    if T == 0 or clip.duration < thr.clip_min_duration:
        a, b = compared(clip.duration if T else 0.0, thr.clip_min_duration, 3)
        v.fail("duration", f"clip lasts {a} s ({T} frames) < {b} s (clip.min_duration)")
    v.ran("motion")
    if any(fnmatch.fnmatchcase(clip.skill or "", pattern) for pattern in thr.locomotion_skills) \
            and travel_speed < thr.locomotion_min_speed:
        va, vb = compared(travel_speed, thr.locomotion_min_speed, 3)
        v.fail("motion", f"locomotion clip (skill '{clip.skill}') gets its root {travel:.3f} m from the start in "
               f"{clip.duration:.2f} s: {va} m/s < {vb} m/s (locomotion.min_speed)")
    return {"root_travel": travel}

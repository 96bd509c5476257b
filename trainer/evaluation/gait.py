"""Gait statistics of contact trajectories (cadence, stance, swing, double support, flight): of evaluated
episodes and of a dataset's reference clips."""

from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np

from motionkit.dataset import AmpDataset


def _weighted_nan_mean(values: Sequence[float], weights: Sequence[float]) -> float:
    v, w = np.asarray(values, dtype=float), np.asarray(weights, dtype=float)
    ok = np.isfinite(v)
    return float((v[ok] * w[ok]).sum() / w[ok].sum()) if ok.any() else float("nan")


GAIT_METRICS = ("cadence", "stance_s", "swing_s", "double_support", "flight")


def episode_gait(contact: np.ndarray, fps: float, skip_s: float = 1.0, *, sole_height: np.ndarray | None = None,
                 clearance: float | None = None) -> dict[str, float]:
    """:data:`GAIT_METRICS` of a contact trajectory ``(T, 2)`` after its first ``skip_s`` (the start from
    the nominal pose); NaN where undefined (too short, no complete phase, no steps). With ``sole_height``
    ``(T, 2)`` and ``clearance`` a step counts only after the sole lifted clear of the floor
    (:func:`motionkit.quality.gait_statistics`)."""
    from motionkit.quality import gait_statistics

    k = int(round(skip_s * fps))
    c = np.asarray(contact, dtype=bool)[k:]
    if len(c) < 2:
        return {m: float("nan") for m in GAIT_METRICS}
    h = None if sole_height is None else np.asarray(sole_height, dtype=float)[k:]
    g = gait_statistics(c, fps, h, clearance if h is not None else None)
    return {m: float("nan") if getattr(g, m) is None else float(getattr(g, m)) for m in GAIT_METRICS}


def reference_gait(ds: AmpDataset) -> dict[str, dict[str, float]]:
    """Per skill name: :data:`GAIT_METRICS` of its reference clips (frame-weighted mean over clips), from the
    reference states' sole heights (a foot is down within robot.toml ``[gait] contact_height``, steps with the
    ``step_clearance`` hysteresis); empty when the dataset has no ``foot_contact`` (packed before it existed)."""
    if ds.foot_contact is None:
        return {}
    from motionkit.retarget.post import sole_heights
    from motionkit.robot import RobotSpec

    spec = RobotSpec.load(ds.robot)
    m = spec.model
    d = mujoco.MjData(m)
    sole = np.empty((ds.num_frames, 2))
    for t in range(ds.num_frames):  # the reference states' soles, as validate measures them
        d.qpos[:] = ds.qpos[t]
        mujoco.mj_kinematics(m, d)
        sole[t] = sole_heights(spec, m, d)
    out: dict[str, dict[str, float]] = {}
    for k, name in enumerate(ds.skill_names):
        # physical contact (sole within [gait] contact_height), what the policy's contact sensors measure
        rows = [(episode_gait(sole[o:o + n] <= spec.contact_height, ds.fps, skip_s=0.0, sole_height=sole[o:o + n],
                              clearance=spec.step_clearance), n)
                for o, n, sk in zip(ds.clip_offsets, ds.clip_frames, ds.clip_skill) if sk == k]
        out[name] = {m: _weighted_nan_mean([r[m] for r, _ in rows], [w for _, w in rows]) for m in GAIT_METRICS}
    return out


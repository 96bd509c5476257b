"""Contact-pattern statistics of a two-foot trajectory: duty factor, steps, cadence, stance and swing."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from motionkit.quality.report import _jsonable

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

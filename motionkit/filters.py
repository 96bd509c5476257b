"""Zero-phase low-pass filtering of trajectories, in numpy alone.

A second-order Butterworth low-pass applied forward and backward, as
``scipy.signal.butter(2, wn)`` with ``scipy.signal.filtfilt(b, a, x, axis=0,
padtype="odd", padlen=...)`` computes it (tests/test_filters.py checks the two
agree to 1e-10). It lives here because importing ``scipy.signal`` costs 1-2 s,
most of a `motionkit retarget` process's fixed cost.
"""

from __future__ import annotations

import numpy as np


def butter2_lowpass(cutoff_hz: float, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the second-order digital Butterworth low-pass at ``cutoff_hz`` for samples at
    ``fps`` (bilinear transform with pre-warping; ``scipy.signal.butter(2, cutoff_hz / (fps / 2))``)."""
    k = np.tan(np.pi * cutoff_hz / fps)
    r2 = np.sqrt(2.0)
    norm = 1.0 / (1.0 + r2 * k + k * k)
    b0 = k * k * norm
    b = np.array([b0, 2.0 * b0, b0])
    a = np.array([1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - r2 * k + k * k) * norm])
    return b, a


def _lfilter_zi(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Initial state of a direct-form-II-transposed filter for a unit step (``scipy.signal.lfilter_zi``)."""
    n = len(a) - 1
    companion = np.zeros((n, n))
    companion[0] = -a[1:]
    companion[1:, :-1] = np.eye(n - 1)
    rhs = b[1:] - a[1:] * b[0]
    return np.linalg.solve(np.eye(n) - companion.T, rhs)


def _lfilter(b: np.ndarray, a: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """Direct-form-II-transposed IIR filter along axis 0 of ``x`` (T, C) with state ``zi`` (2, C)."""
    y = np.empty_like(x)
    z0, z1 = zi[0].copy(), zi[1].copy()
    b0, b1, b2 = b
    a1, a2 = a[1], a[2]
    for t in range(x.shape[0]):
        xt = x[t]
        yt = b0 * xt + z0
        z0 = b1 * xt - a1 * yt + z1
        z1 = b2 * xt - a2 * yt
        y[t] = yt
    return y


def filtfilt2(b: np.ndarray, a: np.ndarray, x: np.ndarray, padlen: int) -> np.ndarray:
    """Forward-backward filtering along axis 0 with odd extension of ``padlen`` samples at each end
    and steady-state initial conditions (``scipy.signal.filtfilt`` with ``padtype="odd"``)."""
    x = np.asarray(x, dtype=float)
    shape = x.shape
    x2 = x.reshape(shape[0], -1)
    if padlen > 0:
        left = 2.0 * x2[0] - x2[padlen:0:-1]
        right = 2.0 * x2[-1] - x2[-2:-padlen - 2:-1]
        ext = np.concatenate([left, x2, right])
    else:
        ext = x2
    zi = _lfilter_zi(b, a)[:, None]
    y = _lfilter(b, a, ext, zi * ext[0])
    y = _lfilter(b, a, y[::-1], zi * y[-1])[::-1]
    if padlen > 0:
        y = y[padlen:-padlen]
    return y.reshape(shape)


def lowpass(x: np.ndarray, fps: float, cutoff_hz: float | None) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass along axis 0 (no-op if the cutoff is
    None/0, at or above Nyquist, or the clip is too short to filter)."""
    if not cutoff_hz or cutoff_hz >= 0.5 * fps or len(x) < 16:
        return x
    b, a = butter2_lowpass(cutoff_hz, fps)
    return filtfilt2(b, a, x, padlen=min(len(x) - 1, 3 * max(len(a), len(b))))

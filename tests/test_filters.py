"""motionkit.filters reproduces scipy.signal's Butterworth filtfilt (it replaces it to save the import)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, filtfilt

from motionkit.filters import butter2_lowpass, lowpass


@pytest.mark.parametrize("cutoff,fps", [(6.0, 30.0), (0.5, 30.0), (6.0, 120.0), (14.0, 30.0)])
def test_coefficients_match_scipy(cutoff, fps):
    b, a = butter2_lowpass(cutoff, fps)
    sb, sa = butter(2, cutoff / (0.5 * fps))
    np.testing.assert_allclose(b, sb, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(a, sa, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("shape", [(16,), (68, 3), (300, 29), (40, 2, 3)])
def test_lowpass_matches_scipy_filtfilt(shape):
    rng = np.random.default_rng(0)
    t = np.arange(shape[0]) / 30.0
    x = np.sin(2 * np.pi * 1.3 * t).reshape((-1,) + (1,) * (len(shape) - 1)) + 0.1 * rng.standard_normal(shape)
    b, a = butter(2, 6.0 / 15.0)
    want = filtfilt(b, a, x, axis=0, padtype="odd", padlen=min(len(x) - 1, 9))
    np.testing.assert_allclose(lowpass(x, 30.0, 6.0), want, atol=1e-10)


def test_lowpass_removes_jitter_and_keeps_motion():
    t = np.arange(90) / 30.0
    slow = np.sin(2 * np.pi * 1.0 * t)
    jitter = 0.2 * (-1.0) ** np.arange(90)  # 15 Hz, the Nyquist rate
    y = lowpass(slow + jitter, 30.0, 6.0)
    assert np.abs(y - slow)[10:-10].max() < 0.03
    assert lowpass(slow, 30.0, None) is slow  # no cutoff: untouched
    short = slow[:10]
    assert lowpass(short, 30.0, 6.0) is short  # too short to filter: untouched

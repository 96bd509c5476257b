"""trainer.evaluation.metrics against hand-computed values on synthetic trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trainer.evaluation import metrics as M


# the trajectories of these tests are at 30 Hz (the metrics take the robot's control rate, no default)
def pose_error(q, ref, fps_ref=30.0, window_s=1.0, *, fps=30.0, mode="wrap"):
    return M.pose_error(q, ref, fps_ref, window_s, fps=fps, mode=mode)


def pose_error_per_step(q, ref, fps_ref=30.0, window_s=1.0, *, fps=30.0, mode="wrap"):
    return M.pose_error_per_step(q, ref, fps_ref, window_s, fps=fps, mode=mode)


def energy(torque, qvel, fps=30.0, window_s=1.0, edges="truncate"):
    return M.energy(torque, qvel, fps, window_s, edges)


def collapse_matrix(policy, refs, row_skills=None, *, fps_ref=30.0, window_s=1.0, fps=30.0, mode="wrap"):
    return M.collapse_matrix(policy, refs, row_skills, fps_ref=fps_ref, window_s=window_s, fps=fps, mode=mode)


def periodic_reference(frames: int = 180, period: int = 90, joints: int = 4) -> np.ndarray:
    t = np.arange(frames)[:, None]
    phase = np.linspace(0.0, 1.5, joints)[None, :]
    return 0.4 * np.sin(2 * np.pi * t / period + phase) + 0.1 * np.cos(4 * np.pi * t / period + 2 * phase)


def test_pose_error_zero_on_reference_and_constant_offset():
    ref = periodic_reference()
    assert pose_error(ref, ref) == 0.0
    J, c = ref.shape[1], 0.07
    # a constant offset c on every joint is c sqrt(J) away from the matching frame (other frames may be closer)
    assert pose_error(ref + c, ref) <= c * math.sqrt(J) + 1e-12
    # with a constant reference every frame is the same, so the minimum is exactly c sqrt(J)
    flat = np.tile([0.1, -0.2, 0.3, 0.0], (60, 1))
    assert pose_error(flat + c, flat) == pytest.approx(c * math.sqrt(J), abs=1e-15)
    assert pose_error(flat - c, flat) == pytest.approx(c * math.sqrt(J), abs=1e-15)


def test_pose_error_phase_shift_inside_and_outside_the_window():
    ref = periodic_reference(frames=180, period=90)  # 3 s period: a shift of 25 frames is a different pose
    T = 150
    t = np.arange(T)
    for shift in (-15, -7, 0, 5, 14):  # window of 30 frames: c - 15 .. c + 14
        q = ref[(t + shift) % len(ref)]
        assert pose_error(q, ref) == 0.0, shift
    for shift in (16, 25, -20):
        q = ref[(t + shift) % len(ref)]
        assert pose_error(q, ref) > 0.01, shift
    # a shorter window loses the 14-frame shift, a longer one finds the 25-frame one
    q14 = ref[(t + 14) % len(ref)]
    assert pose_error(q14, ref, window_s=0.5) > 0.01
    q25 = ref[(t + 25) % len(ref)]
    assert pose_error(q25, ref, window_s=2.0) == 0.0


def test_pose_error_longer_than_reference_wrap_and_clamp():
    ref = periodic_reference(frames=90, period=90)  # exactly one period: the loop is seamless
    loop = np.tile(ref, (3, 1))  # 270 steps replaying the clip
    assert pose_error(loop, ref, mode="wrap") == 0.0
    assert pose_error(loop, ref, mode="clamp") > 0.05
    # clamp, hand-computed: ramp reference q*_k = k (R = 40 frames), policy q_t = t for T = 60 steps;
    # the window of t covers t-15..t+14 clipped to [0, 39]: distance 0 while t <= 39, t - 39 after
    R, T = 40, 60
    ramp = np.arange(R, dtype=float)[:, None]
    q = np.arange(T, dtype=float)[:, None]
    expected = sum(max(0, t - (R - 1)) for t in range(T)) / T
    assert pose_error(q, ramp, mode="clamp") == pytest.approx(expected, abs=1e-12)
    # wrap on the same ramp: for t >= 40 the window (t-15..t+14) mod 40 contains frames near 39 as long as
    # t - 15 <= 39, i.e. distance t - 39 up to t = 54, then frames near 0..: distance min(t - 39, t - max in window)
    per_step = pose_error_per_step(q, ramp, mode="wrap")
    for t in range(T):
        window = [(k % R) for k in range(t - 15, t + 15)]
        assert per_step[t] == pytest.approx(min(abs(t - w) for w in window), abs=1e-12)
    with pytest.raises(ValueError):
        pose_error(q, ramp, mode="bogus")


def test_pose_error_several_clips_and_frame_rates():
    ref = periodic_reference()
    other = ref + 1.0
    # the minimum is over all clips' windows
    assert pose_error(ref, [other, ref]) == 0.0
    assert pose_error(ref + 1.0, [other, ref]) == 0.0
    # a 60 Hz reference of the same motion, policy at 30 Hz: centre index 2 t
    t60 = np.arange(360)[:, None]
    ref60 = 0.4 * np.sin(2 * np.pi * t60 / 180.0 + np.linspace(0, 1.5, 4)[None])
    q30 = ref60[::2]
    assert pose_error(q30, ref60, fps_ref=60.0) == 0.0


def test_energy_closed_form():
    T, J = 600, 5
    u = np.tile([10.0, -20.0, 5.0, 0.0, -1.0], (T, 1))
    qd = np.tile([0.5, 1.0, -2.0, 3.0, 4.0], (T, 1))
    P = 10 * 0.5 + 20 * 1.0 + 5 * 2.0 + 0 * 3.0 + 1 * 4.0  # 39 W
    assert np.allclose(M.power(u, qd), P)
    n, fps = 30, 30.0
    h, k = n // 2, n - 1 - n // 2
    expected = P / fps * (n - (h * (h + 1) + k * (k + 1)) / (2 * T))
    assert energy(u, qd) == pytest.approx(expected, rel=1e-12)
    assert energy(u, qd) == pytest.approx(0.9875 * P, rel=1e-12)
    # full windows only: exactly P * n / fps (= P for a 1 s window)
    assert energy(u, qd, edges="valid") == pytest.approx(P, rel=1e-12)
    assert energy(u, qd, window_s=2.0, edges="valid") == pytest.approx(2 * P, rel=1e-12)
    # brute force of Eq. 11 on a random trace
    rng = np.random.default_rng(0)
    u, qd = rng.normal(size=(97, 3)), rng.normal(size=(97, 3))
    p = (np.abs(u) * np.abs(qd)).sum(1)
    brute = np.mean([p[max(0, t - 15):min(97, t + 15)].sum() / 30.0 for t in range(97)])
    assert energy(u, qd) == pytest.approx(brute, rel=1e-12)
    assert math.isnan(energy(u[:10], qd[:10], edges="valid"))
    assert math.isnan(energy(np.zeros((0, 3)), np.zeros((0, 3))))


def test_velocity_rmse_success_and_lengths():
    good = np.tile([1.0, 0.0], (600, 1)), np.tile([0.8, 0.1], (600, 1))
    bad = np.tile([1.0, 0.0], (40, 1)), np.tile([-1.0, 0.0], (40, 1))
    vt, v = [good[0], bad[0]], [good[1], bad[1]]
    assert M.velocity_rmse(vt, v, [True, False]) == pytest.approx(math.sqrt(0.05), rel=1e-12)
    pooled = math.sqrt((600 * 0.05 + 40 * 4.0) / 640)
    assert M.velocity_rmse(vt, v) == pytest.approx(pooled, rel=1e-12)
    assert math.isnan(M.velocity_rmse(vt, v, [False, False]))
    assert M.success_rate([True, False, True, True]) == 0.75
    assert M.mean_episode_length([600, 40, 600, 20]) == 315.0
    with pytest.raises(ValueError):
        M.mean_episode_length([601])


def test_collapse_verdict_on_constructed_matrices():
    ok = np.array([[0.2, 0.5, 0.6], [0.4, 0.3, 0.5], [0.7, 0.6, 0.1]])
    r = M.collapse_verdict(ok)
    assert r.ok and r.row_ok.tolist() == [True, True, True]
    collapsed = np.array([[0.2, 0.5, 0.6], [0.2, 0.3, 0.5], [0.1, 0.6, 0.3]])  # rows 1, 2 prefer skill 0
    r = M.collapse_verdict(collapsed)
    assert not r.ok and r.row_ok.tolist() == [True, False, False]
    assert M.collapse_verdict(np.array([[0.3, 0.3], [0.5, 0.2]])).ok  # ties count as the minimum
    assert not M.collapse_verdict(np.array([[np.nan, 0.3], [0.5, 0.2]])).ok
    # one row (a single-skill policy evaluated as skill 1) against three references
    assert M.collapse_verdict(np.array([[0.5, 0.2, 0.4]]), row_skills=[1]).ok
    assert not M.collapse_verdict(np.array([[0.5, 0.2, 0.4]]), row_skills=[0]).ok


def test_collapse_matrix_from_trajectories():
    refs = [periodic_reference(period=90) + off for off in (0.0, 0.5, 1.0)]
    t = np.arange(120)
    # the policy reproduces each skill's reference with a phase shift: the diagonal is 0
    policy = [[r[(t + 5) % len(r)], r[(t - 10) % len(r)][:60]] for r in refs]
    res = collapse_matrix(policy, refs)
    assert res.ok and np.all(np.diag(res.matrix) == 0.0)
    off = res.matrix[~np.eye(3, dtype=bool)]
    assert np.all(off > 0.4)  # references 0.5 apart on every joint: at least 0.5 * 2 - 2 * 0.5 amplitude margin
    # collapse: every skill's policy plays reference 0
    collapsed = [[refs[0][t % 180]] for _ in refs]
    res = collapse_matrix(collapsed, refs)
    assert not res.ok and res.row_ok.tolist() == [True, False, False]
    assert np.allclose(res.matrix[:, 0], 0.0)

"""Parity of the physics backends: MuJoCo C (mujoco.batch, float64) vs MuJoCo Warp on Warp's CPU device (float32).

Same initial states (the C env's reset states copied into the Warp env), same
targets and skills, the same action sequence: the trajectories, observations,
task rewards, AMP windows (motionkit.features on torch tensors) and
terminations must agree within the tolerances below for ``STEPS`` control
steps on every robot. Warp compiles its kernels on first use (about 40 s for
the first model on a CPU, cached in ~/.cache/warp), so the envs are built once
per module.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco_warp")

from trainer.config import EnvConfig  # noqa: E402
from trainer.env import LocomotionEnv  # noqa: E402

N = 2
STEPS = 150
# Measured on the 2-core dev machine (benchmarks/results/backends.md), max |dqpos| over 150 steps of these
# actions: bhl 4.8e-5, g1 8.5e-6, cassie 4.2e-5, digit 5.2e-6 (float32 physics, Warp's own collision and
# solver kernels). Larger actions that make the robots fall diverge faster (contact impacts are chaotic).
TOL_QPOS = 1e-3  # max |qpos_C - qpos_Warp| over the run (m, rad)
TOL_FIRST = 1e-3  # the same after the first control step
TOL_FEATURE_FIRST = 2e-2  # observation / AMP window entries after the first step (joint velocities, rad/s)


def _pair(robot: str) -> tuple[LocomotionEnv, LocomotionEnv]:
    cfg = EnvConfig(rsi_prob=0.0, threads=1)
    c = LocomotionEnv(robot, cfg, N, seed=0)
    w = LocomotionEnv(robot, cfg, N, seed=0, backend="warp", device="cpu")
    c.reset()
    w.reset()
    qpos, qvel = c._qpos.copy(), c._qvel.copy()
    c.set_state(range(N), qpos, qvel)
    w.set_state(range(N), qpos, qvel)
    w.target_vel[:] = torch.as_tensor(c.target_vel, dtype=torch.float32)
    w.skill[:] = torch.as_tensor(c.skill)
    return c, w


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["bhl", "g1", "cassie", "digit"])
def test_warp_matches_mujoco(robot: str) -> None:
    c, w = _pair(robot)
    o_c, v_c = c.observations()
    o_w, v_w = w.observations()
    assert o_w.device.type == "cpu" and o_w.dtype == torch.float32
    np.testing.assert_allclose(o_w.numpy(), o_c.numpy(), atol=1e-5)  # the same state: the same obs code
    np.testing.assert_allclose(v_w.numpy(), v_c.numpy(), atol=1e-5)
    np.testing.assert_allclose(w.amp_observation().numpy(), c.amp_observation(), atol=1e-5)

    rng = np.random.default_rng(1)
    phase = rng.uniform(0, 2 * np.pi, (N, c.num_actions))
    worst = 0.0
    for k in range(STEPS):
        a = 0.1 * np.sin(2 * np.pi * k * c.control_dt + phase)
        out_c = c.step(a)
        out_w = w.step(torch.as_tensor(a, dtype=torch.float32))
        dq = float(np.abs(c._qpos - w._qpos.numpy()).max())
        worst = max(worst, dq)
        if k == 0:
            assert dq < TOL_FIRST, f"{robot}: |dqpos| {dq:.2e} after one step"
            for i in (0, 1):
                np.testing.assert_allclose(out_w[i].numpy(), out_c[i].numpy(), atol=TOL_FEATURE_FIRST)
            np.testing.assert_allclose(out_w[2].numpy(), out_c[2].numpy(), atol=1e-3)
            np.testing.assert_allclose(out_w[5]["amp_obs"].numpy(), out_c[5]["amp_obs"].numpy(),
                                       atol=TOL_FEATURE_FIRST)
        if bool(out_c[3].any()) or bool(out_w[3].any()):  # a reset draws different random numbers: stop
            assert torch.equal(out_w[3], out_c[3]), f"{robot}: dones differ at step {k + 1} (|dqpos| {dq:.2e})"
            break
    print(f"{robot}: max |dqpos| {worst:.2e} over {k + 1} steps")
    assert worst < TOL_QPOS, f"{robot}: max |dqpos| {worst:.3g} over {k + 1} steps"
    # the obs/reward/feature code is shared: at the reached states it must agree to float32 rounding
    w.set_state(range(N), c._qpos.copy(), c._qvel.copy())
    c.set_state(range(N), c._qpos.copy(), c._qvel.copy())
    w.prev_action[:] = torch.as_tensor(c.prev_action, dtype=torch.float32)
    o_c, v_c = c.observations()
    o_w, v_w = w.observations()
    np.testing.assert_allclose(o_w.numpy()[:, -c.layout.policy_frame - 2 - c.num_skills:],
                               o_c.numpy()[:, -c.layout.policy_frame - 2 - c.num_skills:], atol=1e-4)
    np.testing.assert_allclose(w.amp_observation().numpy(), c.amp_observation(), atol=1e-4)
    for k, v in c.termination_terms().items():
        assert np.array_equal(w.termination_terms()[k].numpy(), v), k


@pytest.mark.slow
def test_motion_tracking_on_warp_matches_mujoco(tmp_path) -> None:
    """MT (trainer.env.tracking, written against the array API) runs on the Warp backend: from the same state,
    tracked frame and anchor, the tracking errors, the reference block of the observation and the tracked
    frames agree with the C backend's step by step."""
    from motionkit.dataset import AmpLoader
    from trainer.synthetic import synthetic_dataset

    ds = synthetic_dataset("bhl", tmp_path / "bhl.h5")
    cfg = EnvConfig(rsi_prob=0.0, threads=1, reference_tracking=True)
    kw = dict(num_skills=ds.num_skills, features=ds.layout.names, amp_history=ds.history, seed=0)
    c = LocomotionEnv("bhl", cfg, N, reference=AmpLoader(ds, seed=0), **kw)
    w = LocomotionEnv("bhl", cfg, N, reference=AmpLoader(ds, seed=0), backend="warp", device="cpu", **kw)
    c.reset()
    w.reset()
    c.set_state(range(N), c._qpos.copy(), c._qvel.copy())
    w.set_state(range(N), c._qpos.copy(), c._qvel.copy())
    skill, target = c.command()
    w.set_command(slice(None), skill=skill, velocity=target)
    w.tracking.frame[:] = torch.as_tensor(c.tracking.frame)
    w.tracking.anchor[:] = torch.as_tensor(c.tracking.anchor, dtype=torch.float32)
    A = c.num_actions
    np.testing.assert_allclose(w.observations()[0].numpy()[:, -A:], c.observations()[0].numpy()[:, -A:], atol=1e-5)
    rng = np.random.default_rng(2)
    phase = rng.uniform(0, 2 * np.pi, (N, A))
    for k in range(40):
        a = 0.1 * np.sin(2 * np.pi * k * c.control_dt + phase)
        out_c, out_w = c.step(a), w.step(torch.as_tensor(a, dtype=torch.float32))
        if bool(out_c[3].any()) or bool(out_w[3].any()):  # resets draw different random numbers: stop
            break
        assert np.array_equal(w.tracking.frame.numpy(), c.tracking.frame), f"tracked frames differ at step {k + 1}"
        np.testing.assert_allclose(w.tracking.anchor.numpy(), c.tracking.anchor, atol=1e-5)
        np.testing.assert_allclose(out_w[0].numpy()[:, -A:], out_c[0].numpy()[:, -A:], atol=1e-5)
        for term, e in out_c[5]["tracking"].items():
            if term == "contact_force":  # MuJoCo Warp's contact sensors report no forces (refused by the config)
                continue
            np.testing.assert_allclose(out_w[5]["tracking"][term].numpy(), e.numpy(), rtol=2e-2, atol=2e-3,
                                       err_msg=f"{term} at step {k + 1}")
    assert k >= 10, "the robots fell too early for a comparison"
    from motionkit.errors import ConfigError
    from trainer.config import resolve

    resolve("mt", "bhl", ["env.backend=warp", "reward.tracking.contact_force.weight=0"])
    with pytest.raises(ConfigError, match="contact_force"):
        resolve("mt", "bhl", ["env.backend=warp"])
    w.restart_tracking([0, 1])  # the host clip tables index the device tables
    assert w.tracking.frame.device.type == "cpu" and int(w.tracking.frame[0]) in set(c.tracking.clip_offsets.tolist())

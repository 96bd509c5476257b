"""trainer/env.py: observation layout and order, PD servos, standing, terminations, RSI features, DR, physics errors."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
import torch

from motionkit.dataset import AmpLoader
from motionkit.features import compute_features, state_from_arrays
from motionkit.robot import RobotSpec
from trainer.config import DomainRandConfig, EnvConfig
from trainer.env import LocomotionEnv, PhysicsError, build_model
from trainer.synthetic import synthetic_dataset

torch.set_num_threads(1)

ROBOTS = ["bhl", "g1", "digit", "cassie"]


@pytest.fixture(scope="module")
def bhl() -> RobotSpec:
    return RobotSpec.load("bhl")


@pytest.fixture(scope="module")
def bhl_data(bhl):
    ds = synthetic_dataset(bhl, features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    return ds


def make_env(robot, n=4, ds=None, **cfg_kw) -> LocomotionEnv:
    cfg = EnvConfig(num_envs=n, rsi_prob=cfg_kw.pop("rsi_prob", 0.0), threads=1, **cfg_kw)
    kw = {}
    if ds is not None:
        kw = dict(features=ds.layout.names, amp_history=ds.history, num_skills=ds.num_skills,
                  reference=AmpLoader(ds, seed=3))
    return LocomotionEnv(robot, cfg, **kw)


# --------------------------------------------------------------------------- model


def test_pd_servos_carry_robot_toml_gains(bhl):
    m, info = build_model(bhl)
    assert m.opt.timestep == pytest.approx(bhl.timestep)
    for a in range(m.nu):
        joint = m.joint(m.actuator_trnid[a, 0]).name
        kp, kd = bhl.gain(bhl.kp, joint), bhl.gain(bhl.kd, joint)
        assert m.actuator_gainprm[a, 0] == kp
        np.testing.assert_array_equal(m.actuator_biasprm[a, :3], [0.0, -kp, -kd])
        assert m.actuator_gear[a, 0] == 1.0
    assert info["converted"] == []


def test_motor_actuators_become_position_servos(tmp_path, bhl):
    """A model whose actuators are motors: converted to servos, torque limit kept as force range."""
    spec = mujoco.MjSpec.from_file(str(bhl.scene_file))
    for act in spec.actuators:
        act.set_to_motor()
        act.gear[0] = 2.0
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-10.0, 10.0]
    spec.meshdir = str((bhl.scene_file.parent / spec.meshdir).resolve()) if spec.meshdir else str(bhl.directory)
    xml = tmp_path / "motor_scene.xml"
    xml.write_text(spec.to_xml())
    m, info = build_model(dataclasses.replace(bhl, scene_file=xml))
    assert len(info["converted"]) == m.nu
    for a in range(m.nu):
        jid = m.actuator_trnid[a, 0]
        assert m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
        np.testing.assert_allclose(m.actuator_forcerange[a], [-20.0, 20.0])
        if m.jnt_limited[jid]:
            np.testing.assert_allclose(m.actuator_ctrlrange[a], m.jnt_range[jid])


# --------------------------------------------------------------------------- observations


def test_observation_layout_and_history_order(bhl):
    env = make_env(bhl, n=3)
    L = env.layout
    A = env.num_actions
    assert L.orientation == 4 and L.policy_frame == 4 + 3 * A and L.value_frame == L.policy_frame + 6
    assert env.obs_dim == 10 * L.policy_frame + 2 + env.num_skills
    obs, vobs = env.reset()
    assert obs.shape == (3, env.obs_dim) and vobs.shape == (3, env.value_obs_dim)
    # right after a reset the history is the first frame repeated, previous action 0
    frames = obs[:, : 10 * L.policy_frame].reshape(3, 10, L.policy_frame)
    assert torch.allclose(frames, frames[:, -1:].expand_as(frames))
    assert torch.all(frames[..., -A:] == 0)
    actions = [torch.full((3, A), 0.1 * (k + 1)) for k in range(4)]
    for a in actions:
        obs, vobs, *_ = env.step(a)
    frames = obs[:, : 10 * L.policy_frame].reshape(3, 10, L.policy_frame)
    prev = frames[..., -A:]
    # newest step LAST: the last frame's previous action is the last action sent, the oldest is a reset frame
    for k in range(4):
        assert torch.allclose(prev[:, 9 - k], actions[3 - k]), k
    assert torch.all(prev[:, :6] == 0)
    # the tail: v* then the skill one-hot
    tail = obs[:, 10 * L.policy_frame:]
    np.testing.assert_allclose(tail[:, :2].numpy(), env.target_vel, rtol=1e-6)
    assert torch.all(tail[:, 2:].sum(1) == 1)
    assert np.all(tail[:, 2:].argmax(1).numpy() == env.skill)
    assert env.target_vel[:, 0].min() >= 0.5 and env.target_vel[:, 0].max() <= 1.5
    assert np.all(env.target_vel[:, 1] == 0)
    # value frames: the policy frame (no noise without DR) + heading-frame linear and body angular velocity
    vframes = vobs[:, : 10 * L.value_frame].reshape(3, 10, L.value_frame)
    assert torch.allclose(vframes[..., : L.policy_frame], frames)
    a = env.root_dof
    yaw = np.array([math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
                    for q in env._qpos[:, 3:7]])
    v = env._qvel[:, a:a + 3]
    vx_local = np.cos(yaw) * v[:, 0] + np.sin(yaw) * v[:, 1]
    np.testing.assert_allclose(vframes[:, -1, L.policy_frame].numpy(), vx_local, atol=1e-5)
    np.testing.assert_allclose(vframes[:, -1, -3:].numpy(), env._qvel[:, a + 3:a + 6], atol=1e-5)


def test_heading_removed_from_orientation(bhl):
    env = make_env(bhl, n=8)
    obs, _ = env.reset()
    q = obs[:, env.layout.policy_frame * 9: env.layout.policy_frame * 9 + 4]
    # random headings at reset, but the observed quaternion is heading-free: identity at the upright nominal pose
    assert np.ptp(env._qpos[:, 6]) > 0.1
    np.testing.assert_allclose(q.numpy(), np.tile([1, 0, 0, 0], (8, 1)), atol=1e-6)


def test_ss_mode_has_no_one_hot(bhl):
    env = LocomotionEnv(bhl, EnvConfig(num_envs=2, rsi_prob=0.0, threads=1), num_skills=3, skills=[1], skill_obs=False)
    obs, _ = env.reset()
    assert obs.shape[1] == 10 * env.layout.policy_frame + 2
    assert np.all(env.skill == 1)


# --------------------------------------------------------------------------- physics


@pytest.mark.parametrize("name", ROBOTS)
def test_pd_holds_nominal_pose_for_two_seconds(name):
    robot = RobotSpec.load(name)
    env = make_env(robot, n=2)
    env.reset()
    zero = torch.zeros(2, env.num_actions)
    for _ in range(int(round(2.0 / env.control_dt))):
        _, _, _, dones, _, _ = env.step(zero)
        assert not dones.any()
    height = env._xpos[:, env.root_body, 2]
    assert np.all(np.abs(height - robot.nominal_root_height) < 0.05), height
    assert np.abs(env._qpos[:, env.act_qpos] - env.q_nominal).max() < 0.1
    assert np.abs(env._qvel).max() < 0.2
    assert env.contact_flags()["feet"].min() > 0


def test_termination_rules(bhl):
    env = make_env(bhl, n=3)
    env.reset()
    a = env.root_qpos
    q = np.tile(env.nominal_qpos, (3, 1))
    q[0, 2] = env.min_root_height - 0.2  # 0: root too low (feet below the floor)
    tilt = math.radians(80.0)
    q[1, 2] += 0.3                        # 1: tilted 80 degrees, in the air
    q[1, a + 3:a + 7] = [math.cos(tilt / 2), math.sin(tilt / 2), 0, 0]
    q[2, 2] = 0.08                        # 2: lying on its side: the base touches the floor
    q[2, a + 3:a + 7] = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0]
    env.set_state([0, 1, 2], q)
    terms = env.termination_terms()
    assert terms["height"].tolist() == [True, False, True]
    assert terms["tilt"].tolist() == [False, True, True]
    assert terms["contact"][2] and not terms["contact"][1]
    _, _, _, dones, timeouts, info = env.step(torch.zeros(3, env.num_actions))
    assert dones.all() and not timeouts.any() and info["terminated"].all()
    assert np.all(env.episode_step == 0)  # reset


def test_tilted_robot_falls_and_terminates(bhl):
    env = make_env(bhl, n=2)
    env.reset()
    q = np.tile(env.nominal_qpos, (2, 1))
    ang = math.radians(35.0)
    q[:, 3:7] = [math.cos(ang / 2), 0, math.sin(ang / 2), 0]
    q[:, 2] += 0.05
    env.set_state([0, 1], q)
    done_at = None
    for t in range(90):
        _, _, _, dones, _, _ = env.step(torch.zeros(2, env.num_actions))
        if dones.all():
            done_at = t
            break
    assert done_at is not None and done_at < 60


def test_timeout(bhl):
    env = make_env(bhl, n=2, episode_length_s=0.2)
    env.reset()
    for t in range(env.max_episode_steps):
        _, _, _, dones, timeouts, info = env.step(torch.zeros(2, env.num_actions))
    assert dones.all() and timeouts.all()
    assert info["episode_length"].tolist() == [6, 6]


def test_nan_state_raises_physics_error(bhl):
    env = make_env(bhl, n=2)
    env.reset()
    env._qvel[1, 0] = np.nan
    with pytest.raises(PhysicsError) as e:
        env.step(torch.zeros(2, env.num_actions))
    assert 1 in e.value.ids


# --------------------------------------------------------------------------- RSI and discriminator features


def test_rsi_features_equal_packed_features(bhl, bhl_data):
    ds = bhl_data
    env = make_env(bhl, n=6, ds=ds, rsi_prob=1.0)
    env.reset()
    frames = env.reference_frame
    assert np.all(frames >= 0)
    # root moved to the origin, random heading: the heading-frame features are unchanged
    assert np.allclose(env._qpos[:, :2], 0.0)
    # positions are the dataset's; velocities restart (no earlier simulated state), the history is the dataset's
    feats = env._features(np.arange(6), restart=True)
    pos = ~env.feature_spec.velocity_columns()
    np.testing.assert_allclose(feats[:, pos], ds.features[frames][:, pos], atol=1e-6)
    np.testing.assert_array_equal(feats[:, ~pos], 0.0)
    # the whole window (t-2..t and the one-hot) is the dataset's window of that frame
    amp = env.amp_observation()
    rows = np.searchsorted(ds.window_frame, frames)
    np.testing.assert_allclose(amp, ds.windows[rows], atol=1e-5)
    # and the skill of the env is the skill of the reference clip
    assert np.all(env.skill == ds.window_skill[rows])


def test_amp_window_slides(bhl, bhl_data):
    ds = bhl_data
    env = make_env(bhl, n=2, ds=ds)
    env.reset()
    before = env.amp_hist.copy()
    state_before = env._feat_prev.take(slice(None))
    _, _, _, _, _, info = env.step(torch.zeros(2, env.num_actions))
    D = env.feature_spec.dim
    amp = info["amp_obs"].numpy()
    np.testing.assert_allclose(amp[:, :2 * D], before[:, 1:].reshape(2, -1), atol=1e-5)  # oldest dropped
    # newest last: velocities are the backward differences from the state before the step
    fs = env.feature_spec
    now = state_from_arrays(fs, env.model, env._qpos, env._xpos)
    want = compute_features(now, fs, state_before, env.control_dt)
    np.testing.assert_allclose(amp[:, 2 * D:3 * D], want, atol=1e-5)
    vel = fs.layout.group("joint_vel").slice
    np.testing.assert_allclose(want[:, vel], (now.joint_pos - state_before.joint_pos) / env.control_dt, atol=1e-12)


# --------------------------------------------------------------------------- domain randomization


def test_domain_randomization_runs_and_varies(bhl):
    dr = DomainRandConfig(enabled=True, push_interval_s=(0.1, 0.2))
    env = LocomotionEnv(bhl, EnvConfig(num_envs=4, rsi_prob=0.0, threads=1), domain_rand=dr, seed=1)
    env.reset()
    mass = env.sim.expanded("body_mass")
    assert np.ptp(mass[:, env.root_body]) > 0.05
    assert np.ptp(env.sim.expanded("geom_friction")[:, 0, 0]) > 0.01
    assert env.delay.max() <= int(0.05 / bhl.timestep) and env.delay.max() > 0
    obs0, _ = env.observations()
    for _ in range(15):
        obs, *_ = env.step(torch.zeros(4, env.num_actions))
    assert torch.isfinite(obs).all()


def test_action_delay_holds_previous_target(bhl):
    dr = DomainRandConfig(enabled=True, action_delay_s=(0.05, 0.05), push_interval_s=(100.0, 100.0),
                          noise_joint_pos=0.0, noise_joint_vel=0.0, noise_orientation=0.0)
    env = LocomotionEnv(bhl, EnvConfig(num_envs=1, rsi_prob=0.0, threads=1, action_filter_alpha=1.0), domain_rand=dr)
    env.reset()
    k = env.delay[0]
    assert k == 9  # floor(0.05 / 0.00556)
    big = torch.full((1, env.num_actions), 1.0)
    env.step(big)
    # 9 physics steps of delay > 6 substeps: the servo still holds the nominal target after the first control step
    np.testing.assert_allclose(env._ctrl[0], env.q_nominal)
    env.step(big)
    np.testing.assert_allclose(env._ctrl[0], np.clip(env.q_nominal + env.cfg.action_scale, env.ctrl_lo, env.ctrl_hi))

"""Discriminator features (motionkit/features.py): layout, frames, invariances, MuJoCo state builders."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from motionkit import rotations as R
from motionkit.errors import ConfigError
from motionkit.features import (
    FEATURES, PAPER_FEATURES, FeatureLayout, FeatureSpec, FeatureState, amp_observation, compute_features,
    features_from_mjdata, rotation_vector, sequence_features, state_from_arrays, state_from_clip, state_from_mjdata,
    state_from_qpos,
)
from motionkit.robot import RobotSpec

ROBOTS = ["g1", "bhl", "cassie", "digit"]


@pytest.fixture(scope="module")
def clips(sfu_short_clips):
    """(RobotSpec, 30-frame clip) per robot: the first second of the SFU walk (tests/conftest.py)."""
    return sfu_short_clips


def every_feature(spec: RobotSpec) -> list[str]:
    return [f for f in FEATURES if f != "hands_pos_local" or spec.hands]


@pytest.mark.parametrize("robot", ROBOTS)
def test_layout_uses_actuated_joints_in_actuator_order(clips, robot):
    spec, _ = clips[robot]
    feats = [f for f in PAPER_FEATURES if f != "hands_pos_local" or spec.hands]
    fs = FeatureSpec.build(spec, feats)
    J = spec.model.nu
    assert fs.joints == spec.actuated_joints and len(fs.joints) == J
    assert fs.layout.group("joint_pos").columns == spec.actuated_joints
    assert fs.layout.group("joint_vel").slice == slice(J, 2 * J)
    assert not set(spec.passive_joints) & set(fs.joints)
    H = len(spec.hands)
    assert fs.dim == 2 * J + 6 + 3 * H
    assert [g.name for g in fs.layout.groups] == feats
    assert fs.layout.column_names[2 * J] == "feet_pos_local/left.x"
    # the layout survives its JSON form
    assert FeatureLayout.from_json(fs.layout.to_json()) == fs.layout
    # contiguous, in order
    stops = [0] + [g.stop for g in fs.layout.groups]
    assert all(g.start == s for g, s in zip(fs.layout.groups, stops))


def test_passive_closed_chain_joints_are_not_features(clips):
    for robot in ("digit", "cassie"):
        spec, clip = clips[robot]
        assert spec.passive_joints, robot
        hinges = set(spec.passive_joints) & set(spec.hinge_joints)  # (Cassie's achilles rods are ball joints)
        assert hinges and hinges <= set(clip.joint_names)  # the clip has them ...
        assert not set(spec.passive_joints) & set(FeatureSpec.build(spec, ["joint_pos"]).joints)  # ... features not


@pytest.mark.parametrize("robot", ROBOTS)
def test_local_positions_match_the_clip_and_joints_are_picked_by_name(clips, robot):
    spec, clip = clips[robot]
    fs = FeatureSpec.build(spec, every_feature(spec))
    x = sequence_features(state_from_clip(clip, fs), fs, 1.0 / clip.fps)
    T = clip.num_frames
    assert x.shape == (T, fs.dim) and np.all(np.isfinite(x))
    np.testing.assert_array_equal(x[:, fs.layout.group("feet_pos_local").slice], clip.feet_pos_local.reshape(T, -1))
    if spec.hands:
        np.testing.assert_array_equal(x[:, fs.layout.group("hands_pos_local").slice],
                                      clip.hands_pos_local.reshape(T, -1))
    qidx = spec.qpos_indices(spec.actuated_joints)
    np.testing.assert_array_equal(x[:, fs.layout.group("joint_pos").slice], clip.qpos[:, qidx])
    # every velocity is the backward difference of two frames (row 0 takes row 1's)
    fps = clip.fps
    jv = np.diff(clip.qpos[:, qidx], axis=0) * fps
    np.testing.assert_allclose(x[1:, fs.layout.group("joint_vel").slice], jv, atol=1e-9)
    np.testing.assert_array_equal(x[0, fs.layout.group("joint_vel").slice], x[1, fs.layout.group("joint_vel").slice])
    yaw = R.yaw_of_quat(clip.root_quat)[1:]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]

    def local(v):  # world vectors (T-1, K, 3) into the heading frame at t
        return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)

    fd = np.diff(clip.feet_pos_world, axis=0) * fps
    fv = x[1:, fs.layout.group("feet_vel_local").slice].reshape(T - 1, 2, 3)
    np.testing.assert_allclose(fv, local(fd), atol=1e-9)
    rv = np.diff(clip.root_pos, axis=0)[:, None] * fps
    np.testing.assert_allclose(x[1:, fs.layout.group("root_lin_vel_local").slice], local(rv)[:, 0], atol=1e-9)
    # angular velocity: close to the clip's (central differences), and exact for a constant rotation rate
    w = x[1:, fs.layout.group("root_ang_vel_local").slice]
    assert np.median(np.abs(w - clip.root_ang_vel_local[1:])) < 0.3
    np.testing.assert_allclose(x[:, fs.layout.group("root_height").slice][:, 0], clip.root_pos[:, 2])
    g = x[:, fs.layout.group("gravity_local").slice]
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-9)
    assert np.all(g[:, 2] < -0.8)  # roughly upright


@pytest.mark.parametrize("robot", ["g1", "digit"])
def test_features_do_not_depend_on_world_yaw_or_position(clips, robot):
    spec, clip = clips[robot]
    fs = FeatureSpec.build(spec, [f for f in every_feature(spec) if f != "root_height"])
    st = state_from_clip(clip, fs)
    base = sequence_features(st, fs, 1.0 / clip.fps)
    yaw, shift = 2.1, np.array([3.0, -1.5, 0.0])
    Rz = R.axis_rotation("Z", np.array(yaw))
    qz = R.yaw_quat(np.array(yaw))
    moved = FeatureState(
        root_pos=st.root_pos @ Rz.T + shift,
        root_quat=R.quat_mul(np.broadcast_to(qz, st.root_quat.shape), st.root_quat),
        joint_pos=st.joint_pos,
        feet_pos=st.feet_pos @ Rz.T + shift, hands_pos=st.hands_pos @ Rz.T + shift,
    )
    np.testing.assert_allclose(sequence_features(moved, fs, 1.0 / clip.fps), base, atol=1e-9)


@pytest.mark.parametrize("robot", ROBOTS)
def test_mujoco_paths_agree(clips, robot):
    """state_from_mjdata (one MjData, a list) and state_from_arrays (a batch) give the clip's features."""
    spec, clip = clips[robot]
    fs = FeatureSpec.build(spec, every_feature(spec))
    dt = 1.0 / clip.fps
    ref = sequence_features(state_from_clip(clip, fs), fs, dt)
    model = mujoco.MjModel.from_xml_path(str(spec.scene_file))
    frames = [1, 11, clip.num_frames - 1]
    prev = state_from_qpos(model, fs, clip.qpos[[f - 1 for f in frames]])
    datas = []
    for t in frames:
        d = mujoco.MjData(model)
        d.qpos[:] = clip.qpos[t]
        datas.append(d)
    listed = features_from_mjdata(model, datas, fs, prev, dt)  # forward=True computes kinematics itself
    np.testing.assert_allclose(listed, ref[frames], rtol=0, atol=1e-9)
    one = compute_features(state_from_mjdata(model, datas[1], fs, forward=False), fs, prev.take([1]), dt)
    np.testing.assert_allclose(one[0], ref[11], rtol=0, atol=1e-9)
    batch = state_from_arrays(fs, model, np.stack([d.qpos for d in datas]), np.stack([d.xpos for d in datas]))
    np.testing.assert_allclose(compute_features(batch, fs, prev, dt), ref[frames], rtol=0, atol=1e-9)
    # the packer's path (forward kinematics of qpos) is the clip's arrays
    np.testing.assert_allclose(sequence_features(state_from_qpos(spec.model, fs, clip.qpos), fs, dt), ref,
                               rtol=0, atol=1e-9)


def test_rotation_vector_of_a_constant_rate_turn():
    w = np.array([0.3, -1.2, 2.0])  # rad/s, world frame
    dt = 1.0 / 30.0
    q0 = R.normalize(np.array([[0.9, 0.1, -0.3, 0.2]]))
    ang = np.linalg.norm(w) * dt
    dq = np.concatenate([[np.cos(ang / 2)], np.sin(ang / 2) * w / np.linalg.norm(w)])[None]
    q1 = R.quat_mul(dq, q0)
    np.testing.assert_allclose(rotation_vector(q1, q0)[0] / dt, w, atol=1e-12)
    np.testing.assert_allclose(rotation_vector(q0, q0)[0], 0.0, atol=1e-15)


def test_velocity_features_need_the_previous_state(clips):
    spec, clip = clips["bhl"]
    fs = FeatureSpec.build(spec, ["joint_pos", "joint_vel"])
    with pytest.raises(ValueError, match="previous"):
        compute_features(state_from_clip(clip, fs), fs)
    fs_pos = FeatureSpec.build(spec, ["joint_pos", "feet_pos_local"])
    assert compute_features(state_from_clip(clip, fs_pos), fs_pos).shape == (clip.num_frames, fs_pos.dim)


def test_forward_recomputes_stale_kinematics_after_a_step(clips):
    spec, clip = clips["g1"]
    fs = FeatureSpec.build(spec, every_feature(spec))
    model = mujoco.MjModel.from_xml_path(str(spec.scene_file))
    d = mujoco.MjData(model)
    d.qpos[:] = clip.qpos[5]
    d.qvel[:] = clip.qvel[5]
    mujoco.mj_forward(model, d)
    prev = state_from_mjdata(model, d, fs)
    mujoco.mj_step(model, d)  # body positions now lag qpos by one step
    fresh = mujoco.MjData(model)
    fresh.qpos[:] = d.qpos
    fresh.qvel[:] = d.qvel
    mujoco.mj_forward(model, fresh)
    dt = model.opt.timestep
    want = features_from_mjdata(model, fresh, fs, prev, dt, forward=False)
    np.testing.assert_allclose(features_from_mjdata(model, d, fs, prev, dt), want, rtol=0, atol=1e-9)


def test_amp_observation_stacks_oldest_first_then_one_hot():
    h = np.arange(2 * 3 * 4, dtype=float).reshape(2, 3, 4)
    obs = amp_observation(h, np.array([2, 0]), 3)
    assert obs.shape == (2, 3 * 4 + 3)
    np.testing.assert_array_equal(obs[0, :4], h[0, 0])  # t-2 first
    np.testing.assert_array_equal(obs[0, 8:12], h[0, 2])  # t last
    np.testing.assert_array_equal(obs[:, 12:], [[0, 0, 1], [1, 0, 0]])
    assert amp_observation(h, 0, 0).shape == (2, 12)
    with pytest.raises(ValueError):
        amp_observation(h, np.array([3, 0]), 3)


def test_bad_feature_lists_are_refused(clips):
    spec, _ = clips["bhl"]
    with pytest.raises(ConfigError, match="unknown feature"):
        FeatureSpec.build(spec, ["joint_pos", "joint_angles"])
    with pytest.raises(ConfigError, match="no hands"):
        FeatureSpec.build(spec, ["joint_pos", "hands_pos_local"])
    with pytest.raises(ConfigError, match="twice"):
        FeatureSpec.build(spec, ["joint_pos", "joint_pos"])

"""env.target_vx_mode: target forward speeds drawn per skill around the skill's reference speed."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from motionkit.errors import MotionkitError
from trainer.config import resolve
from trainer.fit import Trainer
from trainer.synthetic import synthetic_dataset

torch.set_num_threads(1)

TINY = ["env.num_envs=64", "ppo.num_steps_per_env=2", "policy.actor_hidden=[16]", "policy.critic_hidden=[16]",
        "amp.hidden=[16]", "train.disc_batch_size=32", "train.disc_updates=1", "env.threads=1",
        "amp.replay_capacity=200", "train.iterations=1"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("speed") / "bhl.h5"
    ds = synthetic_dataset("bhl", path, skills=("walk", "jog"),
                           features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    return path, ds


def _expected_speeds(ds) -> np.ndarray:
    qvel = np.asarray(ds.qvel)
    speeds = []
    for k in range(len(ds.skill_names)):
        rows = np.concatenate([np.arange(o, o + n) for o, n, s in zip(ds.clip_offsets, ds.clip_frames, ds.clip_skill)
                               if s == k])
        speeds.append(np.linalg.norm(qvel[rows, :2], axis=1).mean())  # free joint first: world linear velocity
    return np.array(speeds)


def test_reference_mode_draws_each_skills_speed(dataset, tmp_path):
    path, ds = dataset
    tr = Trainer(resolve("small_cpu", "bhl", TINY + ["env.target_vx_mode='reference'", "env.target_vx_factor=[0.9, 1.1]"]),
                 path, "bhl", tmp_path / "run")
    expected = _expected_speeds(ds)
    assert expected[1] > 1.5 * expected[0] > 0  # the synthetic jog is faster than the walk
    np.testing.assert_allclose(tr.env.skill_speed, expected, rtol=1e-9)
    tr.env.reset()
    env = tr.env
    for _ in range(3):  # resets of every env, both skills
        ratio = env.target_vel[:, 0] / expected[env.skill]
        assert (ratio >= 0.9 - 1e-12).all() and (ratio <= 1.1 + 1e-12).all()
        assert np.ptp(ratio) > 0.1  # drawn, not fixed
        assert set(env.skill.tolist()) == {0, 1}
        assert (env.target_vel[:, 1] == 0).all()
        env.reset_to(range(env.num_envs), rsi=False)


def test_uniform_mode_is_the_paper_range(dataset, tmp_path):
    path, _ = dataset
    tr = Trainer(resolve("small_cpu", "bhl", TINY), path, "bhl", tmp_path / "run")
    tr.env.reset()
    assert tr.env.skill_speed is None
    v = tr.env.target_vel[:, 0]
    assert v.min() >= 0.5 and v.max() <= 1.5


def test_bad_mode_refused():
    with pytest.raises(MotionkitError, match="target_vx_mode"):
        resolve("small_cpu", "bhl", ["env.target_vx_mode='fast'"])
    with pytest.raises(MotionkitError, match="target_vx_factor"):
        resolve("small_cpu", "bhl", ["env.target_vx_factor=[1.2, 0.8]"])

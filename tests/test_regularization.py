"""The regularisation extras ([reward.regularization], the paper's G1 sim-to-real terms): errors and reward."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from motionkit.errors import ConfigError
from trainer.config import resolve
from trainer.env import REGULARIZATION_TERMS, LocomotionEnv
from trainer.fit import Trainer
from trainer.rewards import RewardConfig, RewardTable
from trainer.rewards.terms import exp_terms
from trainer.synthetic import synthetic_dataset

torch.set_num_threads(1)


def test_errors_at_known_states():
    from trainer.config import EnvConfig

    env = LocomotionEnv("bhl", EnvConfig(rsi_prob=0.0, threads=1), num_envs=3, seed=0)
    env.reset()
    env.reset()
    A = env.num_actions
    a = np.zeros((3, A))
    a[1, :] = 0.5   # a constant offset: the first step changes the action by 0.5 on every joint
    a[2, 0] = -2.0
    _, _, _, _, _, info = env.step(torch.from_numpy(a).float())
    reg = {k: v.numpy() for k, v in info["regularization"].items()}
    assert set(reg) == set(REGULARIZATION_TERMS)
    np.testing.assert_allclose(reg["action_rate"], [0.0, 0.25 * A, 4.0], rtol=1e-6)
    # the same action again: no change
    _, _, _, _, _, info = env.step(torch.from_numpy(a).float())
    np.testing.assert_allclose(info["regularization"]["action_rate"].numpy(), 0.0, atol=1e-12)
    # the other terms are the squared magnitudes of the state they name
    q = env._qpos[:, env.act_qpos]
    np.testing.assert_allclose(info["regularization"]["nominal_pose"].numpy(),
                               ((q - env.q_nominal) ** 2).sum(1), rtol=1e-5)
    np.testing.assert_allclose(info["regularization"]["torque"].numpy(), (env._force ** 2).sum(1), rtol=1e-5)
    w = env._qvel[:, env.root_dof + 3:env.root_dof + 6]
    np.testing.assert_allclose(info["regularization"]["angular_velocity"].numpy(), (w ** 2).sum(1), rtol=1e-5)
    assert info["regularization"]["nominal_pose"][1] > info["regularization"]["nominal_pose"][0]


def test_exp_terms_reward_formula():
    errors = {"action_rate": torch.tensor([0.0, 2.0]), "angular_velocity": torch.tensor([1.0, 0.0]),
              "torque": torch.tensor([5.0, 5.0]), "nominal_pose": torch.tensor([0.0, 0.0])}
    cfg = RewardConfig()
    for k, w, rho in zip(REGULARIZATION_TERMS, (0.5, 0.25, 0.0, 1.0), (0.1, 2.0, 1.0, 3.0)):
        getattr(cfg.regularization, k).weight, getattr(cfg.regularization, k).scale = w, rho
    info = {"velocity_error": torch.zeros(2, dtype=torch.float64), "feet_contact": torch.ones(2, dtype=torch.bool),
            "power": torch.zeros(2), "regularization": errors}
    r = RewardTable(cfg, 1.0).step(info)[1]["regularization"]
    expected = [0.5 + 0.25 * math.exp(-2.0) + 1.0, 0.5 * math.exp(-0.2) + 0.25 + 1.0]
    np.testing.assert_allclose(r.numpy(), expected, rtol=1e-6)


def test_training_adds_the_terms_and_logs_them(tmp_path):
    synthetic_dataset("bhl", tmp_path / "bhl.h5", features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    tiny = ["env.num_envs=4", "ppo.num_steps_per_env=4", "policy.actor_hidden=[16]", "policy.critic_hidden=[16]",
            "amp.hidden=[16]", "train.disc_batch_size=32", "train.disc_updates=1", "env.threads=1",
            "amp.replay_capacity=200", "train.iterations=2"]
    off = Trainer(resolve("small_cpu", "bhl", tiny), tmp_path / "bhl.h5", "bhl", None).run()
    assert all(s.values["regularization_reward"] == 0.0 for s in off)
    on = Trainer(resolve("small_cpu", "bhl", tiny + ["reward.regularization.action_rate.weight=0.5",
                                                       "reward.regularization.nominal_pose.weight=0.25"]),
                 tmp_path / "bhl.h5", "bhl", None).run()
    for s in on:  # each term is in (0, w]: the sum is in (0, 0.75]
        assert 0.0 < s.values["regularization_reward"] <= 0.75


def test_bad_regularization_config():
    with pytest.raises(ConfigError, match="4 values"):  # the positional key of configurations before [reward]
        resolve("small_cpu", "bhl", ["train.reg_weights=[0.1, 0.1]"])
    with pytest.raises(ConfigError, match=">= 0"):
        resolve("small_cpu", "bhl", ["train.reg_weights=[-0.1, 0, 0, 0]"])
    with pytest.raises(ConfigError, match="reward.regularization.torque.weight must be"):
        resolve("small_cpu", "bhl", ["reward.regularization.torque.weight=-1"])
    cfg = resolve("sim2real", "g1", [])
    assert [t.weight for _, t in exp_terms(cfg.reward.regularization)] == [0.2, 0.1, 0.1, 0.1]  # sim-to-real extras on
    assert not resolve("paper", "g1", []).reward.uses_regularization  # ... no other G1 run has them
    assert not resolve("paper", "bhl", []).reward.uses_regularization


def test_feet_air_time_counts_swing_and_reports_touchdowns():
    from trainer.config import EnvConfig

    env = LocomotionEnv("bhl", EnvConfig(rsi_prob=0.0, threads=1, random_heading=False), num_envs=2, seed=0)
    env.reset()
    dt = env.control_dt
    rng = np.random.default_rng(0)
    seen = []
    for _ in range(60):
        prev_air = env.feet_air_time.copy()
        prev_down = env._feet_down.copy()
        _, _, _, dones, _, info = env.step(torch.from_numpy(rng.normal(0, 1.0, (2, env.num_actions))).float())
        air = info["air_time_at_touchdown"].numpy()
        down = env._feet_down
        for i in range(2):
            if bool(dones[i]):
                continue
            for f in range(2):
                if down[i, f] and not prev_down[i, f]:  # touchdown: the swing's duration, counted in control steps
                    assert air[i, f] == pytest.approx(prev_air[i, f] + dt)
                    seen.append(air[i, f])
                else:
                    assert air[i, f] == 0.0
                expect = 0.0 if down[i, f] else prev_air[i, f] + dt
                assert env.feet_air_time[i, f] == pytest.approx(expect)
    assert seen and min(seen) >= dt - 1e-12  # random actions lift and plant feet


def test_air_time_reward_uses_each_skills_reference_swing(tmp_path):
    ds = synthetic_dataset("bhl", tmp_path / "bhl.h5", features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    from trainer.evaluation.gait import reference_gait
    tiny = ["env.num_envs=4", "ppo.num_steps_per_env=4", "policy.actor_hidden=[16]", "policy.critic_hidden=[16]",
            "amp.hidden=[16]", "train.disc_batch_size=32", "train.disc_updates=1", "env.threads=1",
            "amp.replay_capacity=200", "train.iterations=1"]
    tr = Trainer(resolve("small_cpu", "bhl", tiny + ["reward.air_time.weight=1.0"]), tmp_path / "bhl.h5", "bhl", None)
    gait = reference_gait(ds)
    np.testing.assert_allclose(tr.reward.air_time_target.numpy(), [gait[n]["swing_s"] for n in ds.skill_names], rtol=1e-6)
    fixed = Trainer(resolve("small_cpu", "bhl", tiny + ["reward.air_time.weight=1.0", "reward.air_time.target=0.4"]),
                    tmp_path / "bhl.h5", "bhl", None)
    assert fixed.reward.air_time_target.tolist() == pytest.approx([0.4] * len(ds.skill_names))
    stats = fixed.run()  # 4 steps from standing: any swing is shorter than 0.4 s, so every touchdown costs
    assert stats[0].values["air_time_reward"] <= 0.0
    off = Trainer(resolve("small_cpu", "bhl", tiny), tmp_path / "bhl.h5", "bhl", None)
    assert off.reward.air_time_target is None and off.run()[0].values["air_time_reward"] == 0.0
    with pytest.raises(ConfigError, match=">= 0"):
        resolve("small_cpu", "bhl", ["reward.air_time.weight=-1"])
    assert resolve("small_cpu", "bhl", ["train.w_air_time=0.5"]).reward.air_time.weight == 0.5  # the old key

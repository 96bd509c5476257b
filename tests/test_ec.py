"""EC baseline (energy-consumption reward of Fu et al.): formula, env power, a 2-iteration `--config ec` fit."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from motionkit.errors import ConfigError
from trainer.cli import main
from trainer.config import resolve
from trainer.env import LocomotionEnv
from trainer.rewards import RewardConfig, RewardTable, mechanical_power
from trainer.synthetic import synthetic_dataset

torch.set_num_threads(1)

TINY = ["--envs", "6", "--set", "ppo.num_steps_per_env=6", "--set", "policy.actor_hidden=[16]",
        "--set", "policy.critic_hidden=[16]", "--set", "amp.hidden=[16]", "--set", "env.threads=1",
        "--set", "train.disc_batch_size=32", "--set", "amp.replay_capacity=500"]


def test_energy_term_formula():
    tau = np.array([[2.0, -3.0, 0.5], [0.0, 1.0, -1.0]])
    qd = np.array([[1.0, 2.0, -4.0], [5.0, -2.0, -3.0]])
    want_p = np.array([2 + 6 + 2, 0 + 2 + 3], dtype=float)
    assert np.allclose(mechanical_power(tau, qd), want_p)
    assert torch.allclose(mechanical_power(torch.tensor(tau), torch.tensor(qd)), torch.tensor(want_p))
    # r_energy = -w_energy sum|tau qdot| / (m g)
    cfg = RewardConfig()
    cfg.energy.weight = 0.2
    info = {"velocity_error": torch.zeros(2, dtype=torch.float64), "feet_contact": torch.ones(2, dtype=torch.bool),
            "power": mechanical_power(torch.tensor(tau), torch.tensor(qd)).float(), "regularization": {}}
    assert np.allclose(RewardTable(cfg, robot_weight=50.0).step(info)[1]["energy"].numpy(), -0.2 * want_p / 50.0)


def test_env_power_is_actuator_force_times_joint_velocity():
    cfg = resolve("ec", "bhl", ["env.num_envs=3", "env.threads=1"])
    env = LocomotionEnv("bhl", cfg.env, seed=1)
    env.reset()
    for _ in range(3):
        _, _, _, dones, _, info = env.step(torch.randn(3, env.num_actions))
    force = env.sim.bind("actuator_force")
    # the step's reached state (no env ended, so nothing was reset after it)
    assert not dones.any()
    want = np.abs(force * env._qvel[:, env.act_dof]).sum(1)
    assert np.allclose(info["power"].numpy(), want, rtol=1e-5) and (want > 0).all()
    m = env.model
    assert env.robot_weight == pytest.approx(m.body_mass[env._robot_bodies].sum() * 9.81)


def test_ec_config_and_fit(tmp_path, capsys):
    cfg = resolve("ec", "bhl")
    assert (cfg.reward.method, cfg.reward.style.weight, cfg.env.rsi_prob) == ("ec", 0.0, 0.0)
    assert cfg.reward.energy.weight > 0
    with pytest.raises(ConfigError, match="train.reward"):  # the key of configurations before [reward]
        resolve("ec", "bhl", ["train.reward=\"xyz\""])
    ds = tmp_path / "bhl.h5"
    synthetic_dataset("bhl", ds, features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    run = tmp_path / "ec"
    assert main(["fit", str(ds), "--robot", "bhl", "--config", "ec", *TINY, "--iterations", "2",
                 "--out", str(run)]) == 0
    assert " energy -" in capsys.readouterr().out
    log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert len(log) == 2
    c = resolve("ec", "bhl")
    for r in log:
        assert r["power"] > 0 and r["energy_reward"] < 0
        assert r["energy_reward"] == pytest.approx(-c.reward.energy.weight * r["power"] / 157.516865631, rel=1e-4)
        assert r["reward"] == pytest.approx(r["task_reward"] + c.reward.alive.weight + r["energy_reward"], rel=1e-5)
        assert r["style_reward"] is None and r["disc_loss"] is None  # no style, no discriminator updates
    assert main(["rollout", str(run), str(ds), "--envs", "2", "--steps", "5"]) == 0

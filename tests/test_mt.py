"""MT baseline: phase-indexed reference, next-step target joints in the observation, a 2-iteration fit."""

from __future__ import annotations

import json

import numpy as np
import torch

from motionkit.dataset import AmpLoader, read_dataset
from trainer.cli import main
from trainer.config import resolve
from trainer.env import TRACKING_TERMS, LocomotionEnv
from trainer.rewards import RewardTable
from trainer.rewards.terms import exp_terms
from trainer.synthetic import synthetic_dataset

torch.set_num_threads(1)

TINY = ["--envs", "6", "--set", "ppo.num_steps_per_env=6", "--set", "policy.actor_hidden=[16]",
        "--set", "policy.critic_hidden=[16]", "--set", "amp.hidden=[16]", "--set", "env.threads=1",
        "--set", "train.disc_batch_size=32", "--set", "amp.replay_capacity=500"]


def test_reference_phase_obs_and_errors(tmp_path):
    p = tmp_path / "bhl.h5"
    synthetic_dataset("bhl", p, features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    ds = read_dataset(p)
    cfg = resolve("mt", "bhl", ["env.num_envs=4", "env.threads=1"])
    env = LocomotionEnv("bhl", cfg.env, features=ds.layout.names, amp_history=ds.history, num_skills=ds.num_skills,
                        reference=AmpLoader(ds, seed=0), seed=0)
    plain = LocomotionEnv("bhl", resolve("paper", "bhl", ["env.num_envs=4", "env.rsi_prob=0.0"]).env,
                          features=ds.layout.names, amp_history=ds.history, num_skills=ds.num_skills, seed=0)
    A = env.num_actions
    assert env.obs_dim == plain.obs_dim + A and env.value_obs_dim == plain.value_obs_dim + A
    env.reset()
    env.reset_to([0, 1, 2, 3], rsi=True)
    f = env.tracking.frame.copy()
    assert (f == env.reference_frame).all()
    # at a reference state the tracking errors of joints, orientation and angular velocity are zero
    a = env.root_qpos
    quat = env._qpos[:, a + 3:a + 7]
    err = env.tracking_errors(quat / np.linalg.norm(quat, axis=1, keepdims=True), np.zeros((4, 2)))
    for k in ("q_lower", "qdot", "orientation", "angular_velocity"):
        assert np.allclose(err[k], 0.0, atol=1e-8), (k, err[k])
    # the observation ends with the next frame's reference joints (minus nominal)
    obs, _ = env.observations()
    nxt = env.tracking.next_frame(f)
    assert np.allclose(obs[:, -A:].numpy(), env.tracking.q[nxt] - env.q_nominal, atol=1e-5)
    # one step advances the phase by one frame (looping inside the clip)
    _, _, _, dones, _, info = env.step(torch.zeros(4, A))
    alive = ~dones.numpy()
    assert (env.tracking.frame[alive] == nxt[alive]).all()
    st = env.tracking.clip_start[f]
    assert ((nxt - st) == (f - st + 1) % env.tracking.clip_len[f]).all()
    assert set(info["tracking"]) == set(TRACKING_TERMS)
    # the reward: sum_k w_k exp(-rho_k e_k)
    e = {k: torch.full((2,), 0.5) for k in TRACKING_TERMS}
    info = {"velocity_error": torch.zeros(2, dtype=torch.float64), "feet_contact": torch.ones(2, dtype=torch.bool),
            "power": torch.zeros(2), "regularization": {}, "tracking": e}
    r = RewardTable(cfg.reward, 1.0).step(info)[0]
    want = sum(t.weight * np.exp(-t.scale * 0.5) for _, t in exp_terms(cfg.reward.tracking))
    assert np.allclose(r.numpy(), want)


def test_mt_fit_two_iterations(tmp_path, capsys):
    p = tmp_path / "bhl.h5"
    synthetic_dataset("bhl", p, features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    run = tmp_path / "mt"
    assert main(["fit", str(p), "--robot", "bhl", "--config", "mt", *TINY, "--iterations", "2",
                 "--out", str(run)]) == 0
    log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert len(log) == 2
    for r in log:
        assert 0 < r["tracking_reward"] <= sum(t.weight for _, t in exp_terms(resolve("mt", "bhl").reward.tracking)) + 1e-6
        assert r["style_reward"] is None and r["disc_loss"] is None
        assert abs(r["reward"] - r["tracking_reward"]) < 1e-5
    # the trained policy runs in rollout and eval (the env gets the reference clips from the dataset)
    assert main(["rollout", str(run), str(p), "--envs", "2", "--steps", "5"]) == 0
    assert main(["eval", str(run), "--episodes", "1", "--steps", "10", "--out", str(tmp_path / "ev")]) == 0

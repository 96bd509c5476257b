"""trainer export: ONNX (onnxruntime) and TorchScript give the checkpoint's actions; the sidecar describes the env."""

from __future__ import annotations

import json
import warnings

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from trainer.config import resolve
from trainer.evaluation.policy import load_eval_dataset, load_policy, make_env
from trainer.export import export_policy, sidecar_path
from trainer.fit import Trainer
from trainer.synthetic import synthetic_dataset

from test_eval import TINY, cli

torch.set_num_threads(1)


def load_torchscript(path, extra=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return torch.jit.load(str(path), _extra_files=extra or {})


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    synthetic_dataset("bhl", d / "bhl.h5", features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    cfg = resolve("small_cpu", "bhl", TINY)
    tr = Trainer(cfg, d / "bhl.h5", "bhl", d / "run")
    tr.run()
    with torch.no_grad():  # a 2-iteration policy barely moves (output gain 0.01): make its actions O(1)
        tr.actor_critic.actor[-1].weight.mul_(20.0)
    tr.save_checkpoint()
    return d / "run"


@pytest.fixture(scope="module")
def recorded(run):
    """Observations of a rollout of the checkpoint's policy (with DR noise, so off-distribution values occur)."""
    pol = load_policy(run)
    ds = load_eval_dataset(pol, None)
    env = make_env(pol, ds, 4, dr=True, seed=5, skills=pol.trained_skills)
    obs, vobs = env.reset()
    rows, states = [], []
    with torch.no_grad():
        for _ in range(40):
            rows.append(obs.clone())
            states.append((vobs.clone(), env.target_vel.copy(), env.skill.copy()))
            obs, vobs, *_ = env.step(pol.actor_critic.act_inference(obs))
    obs = torch.cat(rows)
    with torch.no_grad():
        actions = pol.actor_critic.act_inference(obs).numpy()
    return pol, env, obs, actions, states


def test_onnx_and_torchscript_match_the_checkpoint(run, recorded, tmp_path):
    pol, env, obs, actions, _ = recorded
    assert np.abs(actions).max() > 0.5 and np.abs(actions).mean() > 0.05
    f_onnx, side_onnx = export_policy(run, "onnx", tmp_path / "policy.onnx")
    f_ts, side_ts = export_policy(run, "torchscript", tmp_path / "policy.pt")
    assert side_onnx == sidecar_path(f_onnx) == tmp_path / "policy.onnx.json" and side_ts == tmp_path / "policy.pt.json"
    sess = ort.InferenceSession(str(f_onnx), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["obs"] and [o.name for o in sess.get_outputs()] == ["action"]
    got = sess.run(["action"], {"obs": obs.numpy().astype(np.float32)})[0]
    np.testing.assert_allclose(got, actions, atol=1e-5, rtol=0)
    one = sess.run(["action"], {"obs": obs[:1].numpy()})[0]  # any batch size
    np.testing.assert_allclose(one, actions[:1], atol=1e-5, rtol=0)
    extra = {"policy.json": ""}
    ts = load_torchscript(f_ts, extra)
    with torch.no_grad():
        np.testing.assert_allclose(ts(obs).numpy(), actions, atol=1e-5, rtol=0)
    # the sidecar travels inside both files too
    meta = {p.key: p.value for p in onnx.load(str(f_onnx)).metadata_props}
    side = json.loads(side_onnx.read_text())
    embedded = json.loads(meta["trainer.policy"])
    side.pop("network"), embedded.pop("network")
    assert embedded == side
    assert json.loads(extra["policy.json"])["action"] == side["action"]


def test_sidecar_describes_the_observation_and_action(run, recorded, tmp_path):
    pol, env, obs, _, states = recorded
    _, side_path = export_policy(run, "onnx", tmp_path / "p.onnx")
    side = json.loads(side_path.read_text())
    rb = pol.robot
    A, S = rb.model.nu, len(pol.skill_names)
    assert side["robot"] == "bhl" and side["control"]["rate_hz"] == pytest.approx(30.0)
    a = side["action"]
    assert a["joint_names"] == list(rb.actuated_joints) and np.allclose(a["nominal"], env.q_nominal)
    assert a["scale"] == pol.cfg.env.action_scale and a["filter_alpha"] == pol.cfg.env.action_filter_alpha
    assert side["pd"]["kp"] == [rb.gain(rb.kp, j) for j in rb.actuated_joints]
    assert side["pd"]["kd"] == [rb.gain(rb.kd, j) for j in rb.actuated_joints]
    ob = side["observation"]
    assert ob["dim"] == env.obs_dim == pol.obs_dim and ob["history"] == 10
    frames, blocks = ob["frames"], {b["name"]: b for b in ob["blocks"]}
    assert frames[-1]["step"] == 0 and frames[-1]["stop"] == blocks["history"]["stop"]
    assert blocks["skill_one_hot"]["stop"] == ob["dim"] and blocks["skill_one_hot"]["columns"] == pol.skill_names
    fr = {f["name"]: f for f in ob["frame"]}
    assert sum(f["stop"] - f["start"] for f in ob["frame"]) == ob["frame_dim"]
    # read the recorded observations with the sidecar only and compare with the simulator's state
    n = len(states[0][1])
    lay = env.layout
    for k, (vobs, target, skill) in enumerate(states):
        o = obs[k * n:(k + 1) * n].numpy()
        cur = o[:, frames[-1]["start"]:frames[-1]["stop"]]
        vcur = vobs.numpy()[:, (lay.history - 1) * lay.value_frame:]
        q_clean = vcur[:, lay.orientation:lay.orientation + A]
        noise = pol.cfg.domain_rand.noise_joint_pos
        q_obs = cur[:, fr["joint_pos"]["start"]:fr["joint_pos"]["stop"]]
        assert np.abs(q_obs - q_clean).max() <= noise + 1e-6  # DR sensor noise is bounded
        tv = o[:, blocks["target_velocity"]["start"]:blocks["target_velocity"]["stop"]]
        np.testing.assert_allclose(tv, target, atol=1e-6)
        oh = o[:, blocks["skill_one_hot"]["start"]:blocks["skill_one_hot"]["stop"]]
        assert oh.shape == (n, S) and np.array_equal(oh.argmax(1), skill)


def test_export_cli(run, tmp_path, capsys):
    f = tmp_path / "out" / "policy.onnx"
    assert cli(["export", str(run), "--format", "onnx", "--out", str(f)]) == 0
    assert f.is_file() and sidecar_path(f).is_file()
    assert cli(["export", str(run), "--format", "onnx", "--out", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--force" in err
    assert cli(["export", str(run), "--format", "torchscript"]) == 0  # default: RUN/export/
    assert (run / "export" / "policy.torchscript.pt").is_file()
    assert (run / "export" / "policy.torchscript.pt.json").is_file()

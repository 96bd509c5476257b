"""MT baseline, the parts of issue 7 that make it complete: the global-position and foot-contact-force terms, the
packer's cycle cutter ([cycles]) and MT checkpoints in fit, eval (metrics and --schedule) and export."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from motionkit.dataset import AmpLoader, read_dataset
from motionkit.errors import ConfigError
from motionkit.pack import CycleSpec, DatasetSpec, build_dataset, cut_cycle, find_cycle
from motionkit.retarget.pipeline import clip_from_qpos
from motionkit.clip import write_clip
from motionkit.robot import RobotSpec
from trainer.cli import main
from trainer.config import resolve
from trainer.env import TRACKING_TERMS, LocomotionEnv
from trainer.rewards import contact_force_error, support_share
from trainer.rewards.terms import exp_terms
from trainer.synthetic import synthetic_dataset

torch.set_num_threads(1)

BHL_FEATURES = ("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local")
TINY = ["--envs", "6", "--set", "ppo.num_steps_per_env=6", "--set", "policy.actor_hidden=[16]",
        "--set", "policy.critic_hidden=[16]", "--set", "amp.hidden=[16]", "--set", "env.threads=1",
        "--set", "train.disc_batch_size=32", "--set", "amp.replay_capacity=500"]
PERIOD_S = 0.9  # gait period of the synthetic clips
FPS = 30.0


def mt_env(ds, n=2, **kw):
    cfg = resolve("mt", "bhl", [f"env.num_envs={n}", "env.threads=1", "env.random_heading=true"])
    return LocomotionEnv("bhl", cfg.env, features=ds.layout.names, amp_history=ds.history, num_skills=ds.num_skills,
                         reference=AmpLoader(ds, seed=0), seed=kw.get("seed", 0))


def quat_of(env):
    a = env.root_qpos
    q = env._qpos[:, a + 3:a + 7]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# --------------------------------------------------------------------------- the two new terms


def test_terms_order_and_config_lengths():
    assert TRACKING_TERMS == ("q_lower", "q_upper", "qdot", "position", "velocity", "orientation",
                              "angular_velocity", "torque", "contact_force")
    cfg = resolve("mt", "bhl")
    assert tuple(k for k, _ in exp_terms(cfg.reward.tracking)) == TRACKING_TERMS
    assert all(t.weight > 0 for _, t in exp_terms(cfg.reward.tracking))
    with pytest.raises(ConfigError, match="9 values"):  # the positional key of configurations before [reward]
        resolve("mt", "bhl", ["train.mt_weights=[1.0, 1.0]"])
    with pytest.raises(ConfigError, match="unknown key reward.tracking.q_middle"):
        resolve("mt", "bhl", ["reward.tracking.q_middle.weight=1.0"])


def test_contact_force_error_constructed():
    share = support_share(np.array([[True, True], [True, False], [False, True], [False, False]]))
    assert np.allclose(share, [[0.5, 0.5], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    assert np.allclose(contact_force_error(share, share), 0.0)  # the reference's own support: error 0
    # known offsets: all weight on the left in double support; weight on the wrong foot; a 1.5 g impact; flight
    f = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 1.5], [0.0, 0.0]])
    assert np.allclose(contact_force_error(f, share), [0.5, 2.0, 0.25, 0.0])


def test_position_term_zero_on_reference_and_known_offset(tmp_path):
    ds = synthetic_dataset("bhl", tmp_path / "bhl.h5", features=BHL_FEATURES)
    env = mt_env(ds, 3)
    env.reset()
    env.reset_to([0, 1, 2], rsi=True)  # reference states, root at the origin, random heading
    err = env.tracking_errors(quat_of(env), np.zeros((3, 2)))
    assert np.allclose(err["position"], 0.0, atol=1e-12)
    # a known offset of the root: (0.3, -0.4) m -> 0.25 m^2
    qpos = env._qpos.copy()
    qpos[:, env.root_qpos:env.root_qpos + 2] += [0.3, -0.4]
    env.set_state([0, 1, 2], qpos, env._qvel.copy())
    err = env.tracking_errors(quat_of(env), np.zeros((3, 2)))
    assert np.allclose(err["position"], 0.25, atol=1e-12)


def test_position_reference_continues_across_the_loop(tmp_path):
    """Uncut clip: the loop map extrapolates the last frame by its velocity, so the reference root moves on at
    the clip's speed through the loop (no jump back to the start)."""
    ds = synthetic_dataset("bhl", tmp_path / "bhl.h5", features=BHL_FEATURES, frames=20)
    env = mt_env(ds, 2)
    env.reset()
    env.skill[:] = [0, 1]
    env.restart_tracking([0, 1])
    speed = np.array([0.6, 1.0])  # synthetic clips: root x = speed * t, no yaw
    yaw = env.tracking.anchor[:, 2]
    P = []
    for _ in range(45):  # more than two loops of 20 frames
        P.append(env.reference_position())
        env.tracking.advance()
    step = np.diff(np.array(P), axis=0)  # (44, 2 envs, 2)
    want = speed[:, None] / FPS * np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    assert np.allclose(step, want[None], atol=1e-9)


def test_cut_cycle_loop_map_adds_the_recorded_displacement(tmp_path):
    """A [cycles] record: each loop adds the cycle's displacement (in the heading of the loop's start) and turn."""
    ds = synthetic_dataset("bhl", tmp_path / "bhl.h5", features=BHL_FEATURES, frames=20)
    ds.cycles = {"clips": [{"clip": ds.clip_names[0], "loop_displacement": [1.0, 0.5], "loop_yaw": math.pi / 2}]}
    env = mt_env(ds, 1)
    env.reset()
    env.skill[:] = 0
    env.restart_tracking([0])
    p0, th0 = env.reference_position()[0].copy(), float(env.tracking.anchor[0, 2])
    for loops in (1, 2):
        for _ in range(20):
            env.tracking.advance()
        assert env.tracking.frame[0] == 0
        c, s = math.cos(th0), math.sin(th0)
        first = p0 + np.array([c * 1.0 - s * 0.5, s * 1.0 + c * 0.5])
        if loops == 1:
            assert np.allclose(env.reference_position()[0], first, atol=1e-9)
        else:  # the second loop's displacement is turned by the first loop's 90 degrees
            c2, s2 = math.cos(th0 + math.pi / 2), math.sin(th0 + math.pi / 2)
            assert np.allclose(env.reference_position()[0], first + [c2 * 1.0 - s2 * 0.5, s2 * 1.0 + c2 * 0.5],
                               atol=1e-9)
        assert math.isclose(env.tracking.anchor[0, 2], th0 + loops * math.pi / 2, abs_tol=1e-12)


def test_foot_forces_carry_the_robot_weight(tmp_path):
    """The contact-force sensors: a robot holding its nominal pose on the floor has F_z,l + F_z,r = m g."""
    ds = synthetic_dataset("bhl", tmp_path / "bhl.h5", features=BHL_FEATURES)
    env = mt_env(ds, 1)
    env.reset()
    env.reset_to([0], rsi=False)
    for _ in range(30):
        _, _, _, dones, _, info = env.step(torch.zeros(1, env.num_actions))
        assert not bool(dones[0])
    f = env.foot_forces()[0]
    assert abs(f.sum() - 1.0) < 0.05 and f.min() > 0.3, f
    share = env.tracking.support[env.tracking.frame[0]]
    assert np.isclose(float(info["tracking"]["contact_force"][0]), ((f - share) ** 2).sum(), atol=1e-5)


# --------------------------------------------------------------------------- the cycle cutter


def periodic(T: int, period: float, seed: int = 0, noise: float = 0.0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None]
    groups = []
    for n in (6, 6, 1, 3):
        ph = rng.uniform(0, 2 * np.pi, n)
        x = np.sin(2 * np.pi * t / period + ph) + 0.3 * np.sin(4 * np.pi * t / period + 2 * ph)
        groups.append(x + noise * rng.standard_normal(x.shape))
    return groups


@pytest.mark.parametrize("period,noise", [(27.0, 0.0), (27.4, 0.0), (33.6, 0.02)])
def test_find_cycle_finds_the_period(period, noise):
    T = int(1.9 * period)  # one period fits, two do not
    a, b, score = find_cycle(periodic(T, period, noise=noise), min_frames=int(0.6 * period))
    assert abs((b - a) - period) <= 1.0, (a, b)
    assert score < 0.05
    # a longer series: the longest near-seamless segment is a whole number of periods
    a, b, _ = find_cycle(periodic(int(3.5 * period), period), min_frames=int(0.6 * period), tolerance=0.02)
    k = round((b - a) / period)
    assert k >= 2 and abs((b - a) - k * period) <= 1.0


def test_find_cycle_on_a_long_clip_in_blocks():
    # 6000 frames: the score matrix is computed a block of start frames at a time (not 6000 x 6000 at once);
    # with at most 5 periods allowed the longest near-seamless segment is 5 periods, wherever it starts
    period = 33.6
    a, b, score = find_cycle(periodic(6000, period, noise=0.01), min_frames=20, max_frames=int(5.2 * period))
    assert abs((b - a) - 5 * period) <= 1.0 and score < 0.05


def test_find_cycle_refuses_short_series():
    with pytest.raises(ValueError, match="too few"):
        find_cycle(periodic(20, 27.0), min_frames=20)
    a, b, _ = find_cycle(periodic(21, 27.0), min_frames=20)
    assert (a, b) == (0, 20)


def synthetic_clip(robot: RobotSpec, name: str, seconds: float, period_s: float, speed: float, seed: int):
    """A kinematic periodic walk of ``robot``: joints oscillate around nominal, the root moves forward."""
    m = robot.ik_model
    T = int(round(seconds * FPS))
    t = np.arange(T) / FPS
    qpos = np.tile(robot.nominal_qpos(m), (T, 1))
    act = robot.qpos_indices(robot.actuated_joints, m)
    ph = np.random.default_rng(seed).uniform(0, 2 * np.pi, len(act))
    qpos[:, 0] = speed * t
    qpos[:, act] += 0.12 * np.sin(2 * np.pi * t[:, None] / period_s + ph)
    left = np.sin(2 * np.pi * t / period_s) > -0.2
    contact = np.stack([left, ~left | (np.sin(2 * np.pi * t / period_s) < 0.2)], axis=1)
    return clip_from_qpos(robot, qpos, FPS, contact, clip_name=name, skill="walk")


SPEC = """name = "{name}"
robot = "bhl"
features = ["joint_pos", "joint_vel", "feet_pos_local"]
extra_features = ["feet_vel_local"]
clips_dir = "{clips}"
exclude_failed = false
{cycles}
[[skill]]
name = "walk"
clips = ["walk_a"]

[[skill]]
name = "jog"
clips = ["jog_a", "jog_short"]
"""


@pytest.fixture(scope="module")
def cut_dataset(tmp_path_factory):
    """Periodic BHL clips packed with [cycles]: walk 2.5 s at a 0.9 s period, jog 1.6 s at 0.6 s, and a clip
    shorter than min_s."""
    d = tmp_path_factory.mktemp("mt_cycles")
    rb = RobotSpec.load("bhl")
    clips = d / "clips"
    write_clip(synthetic_clip(rb, "walk_a", 2.5, PERIOD_S, 0.8, 0), clips / "walk_a.h5")
    write_clip(synthetic_clip(rb, "jog_a", 1.6, 0.6, 1.4, 1), clips / "jog_a.h5")
    write_clip(synthetic_clip(rb, "jog_short", 0.4, 0.6, 1.4, 2), clips / "jog_short.h5")
    spec = d / "mt.toml"
    spec.write_text(SPEC.format(name="mt", clips=clips, cycles="[cycles]\nmin_s = 0.5\n"))
    out = d / "mt.h5"
    from motionkit.pack import pack

    pack(spec, out)
    return d, out


def test_pack_cuts_cycles(cut_dataset):
    d, out = cut_dataset
    ds = read_dataset(out)  # the AMP reader validates the cut dataset
    cuts = {c["clip"]: c for c in ds.cycles["clips"]}
    assert set(cuts) == {"walk_a", "jog_a"}  # jog_short: 12 frames < 0.5 s + 1 frame
    assert [e["clip"] for e in ds.excluded] == ["jog_short"] and "too few" in ds.excluded[0]["reasons"][0]
    # the longest whole number of periods that fits, within a frame: walk 75 frames at 27 -> 54, jog 48 at 18 -> 36
    for name, period, frames in (("walk_a", PERIOD_S * FPS, 75), ("jog_a", 0.6 * FPS, 48)):
        k = int((frames - 1) // period)
        assert abs(cuts[name]["stop"] - cuts[name]["start"] - k * period) <= 1, (name, cuts[name])
    for name, c in cuts.items():
        k = ds.clip_names.index(name)
        assert ds.clip_frames[k] == c["stop"] - c["start"] and c["score"] < 0.05
        dx, dy = c["loop_displacement"]  # root moves along x at 0.8 / 1.4 m/s
        speed = 0.8 if name == "walk_a" else 1.4
        assert abs(dx - speed * c["period_s"]) < 1e-6 and abs(dy) < 1e-9 and abs(c["loop_yaw"]) < 1e-9
    assert ds.foot_contact.shape == (ds.num_frames, 2)
    # the uncut pack of the same spec keeps the whole clips
    spec = DatasetSpec.from_text(SPEC.format(name="full", clips=d / "clips", cycles=""), d / "full.toml")
    full, _ = build_dataset(spec)
    assert full.cycles == {} and list(full.clip_frames) == [75, 48, 12]


def test_cycles_spec_errors(tmp_path):
    for bad, msg in (("[cycles]\nmin_s = 0\n", "min_s"), ("[cycles]\nmin_s = 1.0\nmax_s = 0.5\n", "max_s"),
                     ("[cycles]\nperiod = 1\n", "unknown key cycles.period"), ("cycles = 3\n", "'cycles' must be")):
        with pytest.raises(ConfigError, match=msg):
            DatasetSpec.from_text(SPEC.format(name="x", clips=tmp_path, cycles=bad), tmp_path / "x.toml")
    assert DatasetSpec.from_text(SPEC.format(name="x", clips=tmp_path, cycles="cycles = true\n")).cycles == CycleSpec()


# --------------------------------------------------------------------------- fit, eval, schedule, export


def test_mt_fit_eval_schedule_export(cut_dataset, tmp_path, capsys):
    _, data = cut_dataset
    run = tmp_path / "mt"
    assert main(["fit", str(data), "--robot", "bhl", "--config", "mt", *TINY, "--iterations", "3",
                 "--out", str(run)]) == 0
    log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert len(log) == 3 and all(0 < r["tracking_reward"] <= 1.0 + 1e-6 for r in log)
    # eval: the dataset path stored in the checkpoint gives the env its reference clips
    assert main(["eval", str(run), "--episodes", "2", "--steps", "12", "--out", str(tmp_path / "ev")]) == 0
    res = json.loads((tmp_path / "ev" / "eval.json").read_text())
    assert set(res["runs"][0]["sim"]["skills"]) == {"walk", "jog"}
    # --schedule: the tracked clip follows the commanded skill
    sched = tmp_path / "s.toml"
    sched.write_text('duration_s = 0.6\n[[segment]]\ntime = 0.0\nskill = "walk"\nvx = 0.8\n'
                     '[[segment]]\ntime = 0.3\nskill = "jog"\nvx = 1.2\n')
    assert main(["eval", str(run), "--schedule", str(sched), "--out", str(tmp_path / "sc")]) == 0
    assert json.loads((tmp_path / "sc" / "schedule.json").read_text())["series"]["t"]
    # export: the sidecar describes the reference block and carries the clips; the ONNX model gives the actions
    model = tmp_path / "policy.onnx"
    assert main(["export", str(run), "--format", "onnx", "--out", str(model)]) == 0
    side = json.loads((tmp_path / "policy.onnx.json").read_text())
    obs = side["observation"]
    block = [b for b in obs["blocks"] if b["name"] == "reference_joint_pos"]
    A = side["action"]["dim"]
    assert len(block) == 1 and block[0]["stop"] == obs["dim"] and block[0]["stop"] - block[0]["start"] == A
    ref = side["reference"]
    ds = read_dataset(data)
    assert [c["frames"] for c in ref["clips"]] == list(ds.clip_frames) and ref["cycles"]
    from trainer.evaluation.policy import load_policy, make_env
    pol = load_policy(run)
    env = make_env(pol, ds, 2, dr=False, seed=1, skills=pol.trained_skills)
    o, _ = env.reset()
    # the runner's rule: reference_joint_pos = clip.joint_pos[(k + 1) mod frames] - nominal, k frames since start
    names = [c["name"] for c in ref["clips"]]
    for i in range(2):
        f = int(env.tracking.frame[i])
        c = names.index(ds.clip_names[int(ds.frame_clip[f])])
        k = int(ds.frame_index[f])
        q = np.array(ref["clips"][c]["joint_pos"])[(k + 1) % ref["clips"][c]["frames"]]
        assert np.allclose(o[i, block[0]["start"]:].numpy(), q - side["action"]["nominal"], atol=1e-5)
    got = ort.InferenceSession(str(model)).run(None, {"obs": o.numpy()})[0]
    with torch.no_grad():
        want = pol.actor_critic.act_inference(o).numpy()
    assert np.allclose(got, want, atol=1e-5)


def test_mt_eval_without_dataset_is_one_line(tmp_path, capsys):
    ds = synthetic_dataset("bhl", tmp_path / "bhl.h5", features=BHL_FEATURES)
    run = tmp_path / "mt"
    assert main(["fit", str(tmp_path / "bhl.h5"), "--robot", "bhl", "--config", "mt", *TINY, "--iterations", "1",
                 "--out", str(run)]) == 0
    (tmp_path / "bhl.h5").unlink()
    capsys.readouterr()
    assert main(["export", str(run), "--out", str(tmp_path / "p.onnx")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--dataset" in err
    assert main(["eval", str(run), "--episodes", "1", "--steps", "5", "--out", str(tmp_path / "ev"),
                 "--dataset", str(tmp_path / "missing.h5")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    del ds

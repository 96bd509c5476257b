"""trainer eval end to end on tiny trained checkpoints: JSON, tables, heatmap, ranges, several seeds."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import torch

from motionkit.errors import MotionkitError
from trainer.config import resolve
from trainer.evaluation.evaluate import evaluate
from trainer.evaluation.policy import load_eval_dataset, load_policy
from trainer.evaluation.summary import reference_clips
from trainer.evaluation.rollout import run_episodes
from trainer.fit import Trainer
from trainer.synthetic import synthetic_dataset

torch.set_num_threads(1)

SKILLS = ("cat-walk", "walk", "jog")
TINY = ["env.num_envs=8", "ppo.num_steps_per_env=8", "policy.actor_hidden=[32]", "policy.critic_hidden=[32]",
        "amp.hidden=[32]", "train.disc_batch_size=64", "train.disc_updates=2", "env.threads=1",
        "amp.replay_capacity=1000", "train.iterations=2"]


def cli(argv: list[str]) -> int:
    """``trainer.cli.main``, or the same handling around the eval/export parsers until they are wired in."""
    from trainer import cli as trainer_cli
    from trainer.commands_eval import add_eval_parser, add_export_parser

    parser = trainer_cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    if argv[0] in sub.choices:
        return trainer_cli.main(argv)
    p = argparse.ArgumentParser(prog="trainer")
    s = p.add_subparsers(dest="command", required=True)
    add_eval_parser(s)
    add_export_parser(s)
    args = p.parse_args(argv)
    try:
        return args.func(args)
    except MotionkitError as e:
        import sys

        print(f"trainer: error: {e}", file=sys.stderr)
        return 2


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("eval")
    synthetic_dataset("bhl", d / "bhl.h5", skills=SKILLS,
                      features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    out = []
    for seed in (0, 1):
        cfg = resolve("small_cpu", "bhl", TINY + [f"train.seed={seed}"])
        Trainer(cfg, d / "bhl.h5", "bhl", d / f"run{seed}").run()
        out.append(d / f"run{seed}")
    return d, out


def finite(x) -> bool:
    return x is not None and math.isfinite(x)


def test_eval_cli_end_to_end(runs, tmp_path, capsys):
    d, (run, _) = runs
    out = tmp_path / "eval"
    assert cli(["eval", str(run), "--episodes", "2", "--dr", "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert "Table II" in stdout and "wrote" in stdout
    res = json.loads((out / "eval.json").read_text())
    assert res["format"] == "trainer.eval" and res["evaluated_skills"] == list(SKILLS)
    r = res["runs"][0]
    assert r["iteration"] == 2 and r["episodes_per_skill"] == 2
    for setting in ("sim", "sim_dr"):
        block = r[setting]
        assert block["max_episode_steps"] == 600
        assert 0.0 <= block["all"]["success_rate"] <= 1.0
        for name in SKILLS:
            s = block["skills"][name]
            assert s["episodes"] == 2 and 0 <= s["successes"] <= 2
            assert 0.0 <= s["success_rate"] <= 1.0
            assert 1.0 <= s["mean_episode_length"] <= 600.0
            for ep in s["episode_list"]:
                assert 1 <= ep["length"] <= 600 and ep["success"] == (ep["length"] == 600)
                assert 0.5 <= ep["target_vx"] <= 1.5 and ep["target_vy"] == 0.0
            for m in ("pose_error", "energy", "velocity_rmse"):
                assert finite(s["all_episodes"][m]) and s["all_episodes"][m] >= 0.0, (setting, name, m)
                # Table II numbers: successful episodes only
                assert finite(s[m]) == (s["successes"] > 0), (setting, name, m)
            assert s["all_episodes"]["pose_error"] < 5.0 and s["all_episodes"]["velocity_rmse"] < 5.0
    col = r["collapse"]
    m = np.array(col["matrix"], dtype=float)
    assert m.shape == (3, 3) and np.isfinite(m).all() and (m >= 0).all()
    assert col["ok"] == all(m[i, i] <= m[i].min() for i in range(3))
    md = (out / "eval.md").read_text()
    for text in ("Table II", "Table III", "Sim-DR", "pose error CW", "velocity RMSE J", "Mode collapse", "Verdict",
                 "## Gait", "cadence policy"):
        assert text in md
    # gait: the reference's numbers come from the dataset's foot contacts, one entry per skill
    assert set(r["reference_gait"]) == set(SKILLS)
    for name in SKILLS:
        g = r["sim"]["skills"][name]["gait"]
        assert set(g) == {"cadence", "stance_s", "swing_s", "double_support", "flight"}
        for share in ("double_support", "flight"):
            assert not finite(g[share]) or 0.0 <= g[share] <= 1.0
    assert (out / "collapse.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # outputs are not replaced silently
    assert cli(["eval", str(run), "--episodes", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--force" in err
    assert cli(["eval", str(run), "--episodes", "1", "--out", str(out), "--force", "--steps", "30"]) == 0
    assert json.loads((out / "eval.json").read_text())["runs"][0]["sim_dr"] is None


def test_eval_several_seeds_mean_and_std(runs):
    d, paths = runs
    res = evaluate(paths, episodes=2, steps=60, skills=["walk", "jog"])
    assert res["evaluated_skills"] == ["walk", "jog"] and len(res["runs"]) == 2
    summ = res["summary"]
    assert summ["runs"] == 2 and summ["sim_dr"] is None
    for name in ("walk", "jog"):
        st = summ["sim"]["skills"][name]["all_episodes"]["pose_error"]
        vals = [r["sim"]["skills"][name]["all_episodes"]["pose_error"] for r in res["runs"]]
        assert st["n"] == 2 and st["mean"] == pytest.approx(np.mean(vals))
        assert st["std"] == pytest.approx(np.std(vals, ddof=1))
    assert np.array(summ["collapse"]["matrix"]).shape == (2, 3)
    assert summ["collapse"]["row_skills"] == [1, 2]


def test_episode_recording_and_references(runs):
    d, (run, _) = runs
    pol = load_policy(run)
    ds = load_eval_dataset(pol, None)
    refs = reference_clips(ds, pol.robot.actuated_joints)
    cols = pol.robot.qpos_indices(pol.robot.actuated_joints)
    assert [len(r) for r in refs] == [1, 1, 1]
    assert np.array_equal(refs[1][0], ds.qpos[ds.clip_offsets[1]:ds.clip_offsets[1] + ds.clip_frames[1]][:, cols])
    eps, T = run_episodes(pol, ds, [0, 2], 2, steps=45)
    assert T == 45 and [e.skill for e in eps] == [0, 0, 2, 2]
    A = pol.robot.model.nu
    for e in eps:
        n = e.length if e.success else e.length - 1
        assert e.q.shape == e.qvel.shape == e.torque.shape == (n, A)
        assert e.base_vel.shape == (n, 2) and e.feet_contact.shape == (n, 2)
        assert np.isfinite(e.torque).all() and np.isfinite(e.q).all()
        if n:
            assert np.abs(e.torque).max() > 0  # the PD servos hold the robot up
            assert np.abs(e.q[0] - ds.qpos[0, cols]).max() < 1.5  # joint positions, not offsets


def test_eval_errors(runs, tmp_path, capsys):
    d, (run, other) = runs
    with pytest.raises(MotionkitError, match="unknown skills"):
        evaluate([run], skills=["moonwalk"], episodes=1, steps=5)
    assert cli(["eval", str(run), str(other), "--episodes", "1"]) == 2
    assert "--out" in capsys.readouterr().err
    assert cli(["eval", str(run), "--dataset", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "missing.h5" in err
    assert cli(["eval", str(tmp_path / "norun"), "--out", str(tmp_path / "o")]) == 2
    assert "checkpoint" in capsys.readouterr().err


def test_schedule_transitions(runs, tmp_path, capsys):
    d, (run, _) = runs
    sched = tmp_path / "s.toml"
    sched.write_text('duration_s = 3.0\n[[segment]]\ntime = 0.0\nskill = "cat-walk"\nvx = 0.4\n'
                     '[[segment]]\ntime = 1.0\nskill = "walk"\nvx = 0.7\n[[segment]]\ntime = 2.0\nskill = "jog"\n'
                     'vx = 1.0\nvy = 0.1\n')
    out = tmp_path / "sched"
    assert cli(["eval", str(run), "--schedule", str(sched), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    res = json.loads((out / "schedule.json").read_text())
    s = res["series"]
    n = len(s["t"])
    assert res["duration_s"] == 3.0 and (n == 90 or res["fell_at_s"] is not None)
    assert all(len(v) == n for v in s.values())
    want = [0 if k < 30 else 1 if k < 60 else 2 for k in range(n)]  # segments start at steps 30 and 60
    assert s["skill"] == want
    assert set(s["target_vx"]) <= {0.4, 0.7, 1.0} and all(np.isfinite(s["torque_abs_sum"]))
    assert (out / "schedule.png").read_bytes()[:4] == b"\x89PNG"
    summ = res["segment_summary"]  # per segment: its steps, mean speed after 1 s of settling, gait
    assert [g["skill"] for g in summ] == ["cat-walk", "walk", "jog"] and [g["target_vx"] for g in summ] == [0.4, 0.7, 1.0]
    assert sum(g["steps"] for g in summ) == n
    if res["fell_at_s"] is None:
        assert [g["steps"] for g in summ] == [30, 30, 30]
        # 1-s segments are all settling time: no speed or gait is reported for them
        assert all(not finite(g["mean_vx"]) and not finite(g["cadence"]) for g in summ)
    bad = tmp_path / "bad.toml"
    bad.write_text('[[segment]]\ntime = 0.0\nskill = "moonwalk"\nvx = 1\n')
    assert cli(["eval", str(run), "--schedule", str(bad), "--out", str(tmp_path / "b")]) == 2
    assert "unknown skill 'moonwalk'" in capsys.readouterr().err


def test_schedule_on_the_onnx_export_matches_torch(runs, tmp_path, capsys):
    """`trainer eval --schedule --onnx MODEL` drives the episode by onnxruntime on the export: the same
    episode as torch's to float32 rounding; a model of another width is refused in one line."""
    d, (run, _) = runs
    sched = tmp_path / "s.toml"
    sched.write_text('duration_s = 2.0\n[[segment]]\ntime = 0.0\nskill = "walk"\nvx = 0.6\n')
    assert cli(["export", str(run), "--format", "onnx", "--out", str(tmp_path / "p.onnx")]) == 0
    for name, extra in (("torch", []), ("onnx", ["--onnx", str(tmp_path / "p.onnx")])):
        assert cli(["eval", str(run), "--schedule", str(sched), "--out", str(tmp_path / name), *extra]) == 0
    a, b = (json.loads((tmp_path / n / "schedule.json").read_text()) for n in ("torch", "onnx"))
    assert (a["actor"], b["actor"]) == ("torch", "onnx") and len(a["series"]["t"]) == len(b["series"]["t"]) > 0
    np.testing.assert_allclose(a["series"]["vx"], b["series"]["vx"], atol=1e-3)
    assert a["series"]["contact_left"] == b["series"]["contact_left"]
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    capsys.readouterr()
    assert cli(["eval", str(run), "--schedule", str(sched), "--out", str(tmp_path / "j"),
                "--onnx", str(tmp_path / "junk.onnx")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "junk.onnx" in err and not (tmp_path / "j" / "schedule.json").exists()


def test_gait_metrics_against_constructed_contacts(runs):
    from motionkit.dataset import read_dataset
    from motionkit.quality import gait_statistics
    from trainer.evaluation.gait import episode_gait, reference_gait
    fps = 30.0
    t = np.arange(120)
    walk = np.stack([(t % 30) < 18, ((t + 15) % 30) < 18], axis=1)
    g = episode_gait(walk, fps, skip_s=1.0)  # the first 30 frames are skipped
    assert g["cadence"] == pytest.approx(120.0) and g["stance_s"] == pytest.approx(0.6)
    assert g["swing_s"] == pytest.approx(0.4) and g["double_support"] == pytest.approx(0.2) and g["flight"] == 0.0
    standing = episode_gait(np.ones((90, 2), dtype=bool), fps)
    assert not finite(standing["cadence"]) and standing["double_support"] == 1.0
    assert all(not finite(v) for v in episode_gait(walk[:20], fps).values())  # shorter than the skipped second
    # reference gait: frame-weighted over the skill's clips, from the packed foot contacts
    d, _ = runs
    ds = read_dataset(d / "bhl.h5")
    ref = reference_gait(ds)
    import mujoco

    from motionkit.retarget.pipeline import sole_heights
    from motionkit.robot import RobotSpec

    spec = RobotSpec.load(ds.robot)
    data = mujoco.MjData(spec.model)
    for k, name in enumerate(ds.skill_names):
        (o, n), = [(o, n) for o, n, sk in zip(ds.clip_offsets, ds.clip_frames, ds.clip_skill) if sk == k]
        sole = []
        for q in ds.qpos[o:o + n]:
            data.qpos[:] = q
            mujoco.mj_kinematics(spec.model, data)
            sole.append(sole_heights(spec, spec.model, data))
        # steps with the sole-height hysteresis (robot.toml [gait] step_clearance)
        sole = np.array(sole)  # physical contact: the sole within [gait] contact_height of the floor
        expect = gait_statistics(sole <= spec.contact_height, ds.fps, sole, spec.step_clearance)
        assert ref[name]["double_support"] == pytest.approx(expect.double_support)
        assert ref[name]["flight"] == pytest.approx(expect.flight)


def test_eval_compares_methods_in_one_table(runs, tmp_path, capsys):
    d, (run0, run1) = runs
    ec = d / "run_ec"
    if not ec.exists():
        Trainer(resolve("ec", "bhl", TINY + ["env.rsi_prob=0.0"]), d / "bhl.h5", "bhl", ec).run()
    out = tmp_path / "cmp"
    assert cli(["eval", str(run0), str(ec), str(run1), "--dataset", str(d / "bhl.h5"), "--episodes", "1",
                "--steps", "40", "--out", str(out)]) == 0
    res = json.loads((out / "eval.json").read_text())
    assert [m["method"] for m in res["methods"]] == ["Ours", "EC"]
    assert [m["runs"] for m in res["methods"]] == [[0, 2], [1]]  # seeds of one method are summarised together
    assert res["methods"][0]["summary"]["runs"] == 2 and res["methods"][1]["summary"]["runs"] == 1
    assert [r["method"] for r in res["runs"]] == ["Ours", "EC", "Ours"]
    md = (out / "eval.md").read_text()
    assert "2 methods compared" in md and "| Ours (bhl) |" in md and "| EC (bhl) |" in md
    table2 = md.split("## Table II")[1].split("##")[0]
    assert len([ln for ln in table2.splitlines() if ln.startswith("| Ours") or ln.startswith("| EC")]) == 2
    assert "# Ours" in md and "# EC" in md and "### Gait" in md  # each method's own sections follow
    for name in ("collapse_Ours.png", "collapse_EC.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    assert not (out / "collapse.png").exists()
    # an existing per-method heatmap is refused like the other outputs
    assert cli(["eval", str(run0), str(ec), "--dataset", str(d / "bhl.h5"), "--episodes", "1", "--steps", "5",
                "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err

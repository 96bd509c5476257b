"""Rerun recordings of policy rollouts: `trainer rollout --rrd`, `trainer eval --schedule --rrd`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from test_view import entities, rows, rrd  # noqa: E402

from motionkit.robot import RobotSpec  # noqa: E402
from trainer.cli import main  # noqa: E402
from trainer.config import resolve  # noqa: E402
from trainer.fit import Trainer  # noqa: E402
from trainer.evaluation.record import scene_to_model_qpos  # noqa: E402
from trainer.synthetic import synthetic_dataset  # noqa: E402

torch.set_num_threads(1)

SKILLS = ("cat-walk", "walk", "jog")
TINY = ["env.num_envs=4", "ppo.num_steps_per_env=4", "policy.actor_hidden=[16]", "policy.critic_hidden=[16]",
        "amp.hidden=[16]", "train.disc_batch_size=32", "train.disc_updates=1", "env.threads=1",
        "amp.replay_capacity=500", "train.iterations=1"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("record")
    synthetic_dataset("bhl", d / "bhl.h5", skills=SKILLS,
                      features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    Trainer(resolve("small_cpu", "bhl", TINY), d / "bhl.h5", "bhl", d / "run").run()
    return d


def test_rollout_rrd(run, tmp_path, capsys):
    out = tmp_path / "roll.rrd"
    assert main(["rollout", str(run / "run"), str(run / "bhl.h5"), "--envs", "3", "--steps", "25",
                 "--rrd", str(out)]) == 0
    assert "26 frames of env 0" in capsys.readouterr().out
    rrd("verify", str(out))
    ents = entities(out)
    spec = RobotSpec.load("bhl")
    label = "bhl_rollout"
    for e in (f"/world/{label}/robot/{spec.root_body}", f"/plots/{label}/base_velocity",
              f"/plots/{label}/feet_contact"):
        assert e in ents, (e, sorted(ents)[:20])
    assert rows(out, f"/world/{label}/robot/{spec.root_body}", "Transform3D:translation") == 26  # reset + 25 steps
    assert rows(out, f"/plots/{label}/base_velocity", "Scalars:scalars") == 26
    assert rows(out, f"/plots/{label}/feet_contact", "Scalars:scalars") == 26
    # an existing file is refused before any rollout, --force overwrites
    assert main(["rollout", str(run / "run"), str(run / "bhl.h5"), "--envs", "2", "--steps", "3",
                 "--rrd", str(out)]) == 2
    assert main(["rollout", str(run / "run"), str(run / "bhl.h5"), "--envs", "2", "--steps", "3",
                 "--rrd", str(out), "--force"]) == 0
    assert rows(out, f"/world/{label}/robot/{spec.root_body}", "Transform3D:translation") == 4


def test_schedule_rrd(run, tmp_path, capsys):
    sched = tmp_path / "s.toml"
    sched.write_text('duration_s = 1.0\n[[segment]]\ntime = 0.0\nskill = "walk"\nvx = 0.5\n'
                     '[[segment]]\ntime = 0.5\nskill = "jog"\nvx = 1.0\n')
    out, rec = tmp_path / "sched", tmp_path / "sched.rrd"
    assert main(["eval", str(run / "run"), "--schedule", str(sched), "--out", str(out), "--rrd", str(rec)]) == 0
    capsys.readouterr()
    rrd("verify", str(rec))
    res = json.loads((out / "schedule.json").read_text())
    frames = len(res["series"]["t"]) + (res["fell_at_s"] is not None)  # one frame per control step run
    spec = RobotSpec.load("bhl")
    assert rows(rec, f"/world/bhl_schedule/robot/{spec.root_body}", "Transform3D:translation") == frames
    assert main(["eval", str(run / "run"), "--rrd", str(tmp_path / "x.rrd")]) == 2  # only with --schedule


def test_scene_to_model_qpos_is_by_name(run):
    from trainer.env import LocomotionEnv

    env = LocomotionEnv("bhl", resolve("small_cpu", "bhl", ["env.num_envs=1", "env.rsi_prob=0.0"]).env)
    idx = scene_to_model_qpos(env)
    m = env.robot.ik_model
    assert len(idx) == m.nq and (idx >= 0).all() and len(set(idx.tolist())) == m.nq
    env.reset()
    q = env._qpos[0][idx]
    j = m.joint(env.joints[0])
    sj = env.model.joint(env.joints[0])
    assert np.isclose(q[m.jnt_qposadr[j.id]], env._qpos[0, env.model.jnt_qposadr[sj.id]])

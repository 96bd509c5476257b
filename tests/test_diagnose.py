"""trainer diagnose: per-feature gaps between reference and policy windows."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from motionkit.errors import MotionkitError
from trainer.cli import main
from trainer.diagnose import diagnose_run, feature_gaps
from trainer.synthetic import synthetic_dataset

torch.set_num_threads(1)


def test_feature_gaps_measure_offset_and_spread():
    rng = np.random.default_rng(0)
    ref = rng.normal([0.0, 1.0, 5.0], [1.0, 0.5, 2.0], size=(20000, 3))
    pol = rng.normal([2.0, 1.0, 5.0], [1.0, 1.5, 2.0], size=(20000, 3))  # column a offset by 2 std, b 3x wider
    gaps = feature_gaps(ref, pol, ["a", "b", "c"])
    assert [g.name for g in gaps][0] == "a"
    by = {g.name: g for g in gaps}
    assert by["a"].smd == pytest.approx(2.0, abs=0.05) and by["a"].std_ratio == pytest.approx(1.0, abs=0.03)
    assert by["b"].smd < 0.05 and by["b"].std_ratio == pytest.approx(3.0, abs=0.1)
    assert by["c"].smd < 0.05 and by["c"].std_ratio == pytest.approx(1.0, abs=0.03)
    with pytest.raises(ValueError):
        feature_gaps(ref, pol[:, :2], ["a", "b", "c"])


def test_diagnose_a_run(tmp_path, capsys):
    ds = tmp_path / "bhl.h5"
    synthetic_dataset("bhl", ds, features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    run = tmp_path / "run"
    tiny = ["--config", "small_cpu", "--envs", "8", "--iterations", "2", "--set", "ppo.num_steps_per_env=8",
            "--set", "policy.actor_hidden=[32]", "--set", "policy.critic_hidden=[32]", "--set", "amp.hidden=[32]",
            "--set", "train.disc_batch_size=64", "--set", "env.threads=1", "--set", "amp.replay_capacity=1000"]
    assert main(["fit", str(ds), "--robot", "bhl", *tiny, "--out", str(run)]) == 0
    res = diagnose_run(run)
    assert res.iteration == 2 and res.gaps
    for skill, gaps in res.gaps.items():
        n_ref, n_pol = res.samples[skill]
        assert n_ref >= 2 and 2 <= n_pol <= 2 * 8 * 8
        assert len(gaps) == 36 and all(np.isfinite(g.smd) and g.std_ratio >= 0 for g in gaps)
        assert [g.smd for g in gaps] == sorted((g.smd for g in gaps), reverse=True)
    capsys.readouterr()
    assert main(["diagnose", str(run), "--top", "3"]) == 0
    out = capsys.readouterr().out
    assert "most vibrating" in out and "joint_" in out
    # a policy-only checkpoint has no replay buffer: one clear error
    with pytest.raises(MotionkitError, match="resume.pt"):
        diagnose_run(tmp_path / "nowhere")

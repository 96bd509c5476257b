"""The shipped BHL policy (models/bhl, written by `trainer ship`): it loads from a fresh clone, is
policy-sized, its ONNX export matches torch, and it walks 5 s without falling."""

from __future__ import annotations

import json

import pytest
import torch

from motionkit.paths import PROJECT_ROOT
from trainer.evaluation.policy import load_policy
from trainer.export import check_onnx, export_policy
from trainer.evaluation.schedule import Segment, run_schedule
from trainer.export.ship import sha256_file

MODEL = PROJECT_ROOT / "models" / "bhl"


def test_shipped_checkpoint_is_policy_only_and_matches_its_dataset():
    ck_path = MODEL / "latest.pt"
    assert ck_path.stat().st_size < 10 * 2**20
    ck = torch.load(ck_path, map_location="cpu", weights_only=False)
    assert ck["replay"] is None and "optimizer" not in ck["ppo"] and "env" not in ck
    meta = json.loads((MODEL / "dataset.json").read_text())
    assert meta["sha256"] == sha256_file(MODEL / "dataset.h5")
    policy = load_policy(MODEL)
    assert policy.robot.name == "bhl" and policy.skill_names == meta["skills"]
    for name in ("config.toml", "curves.png", "rollout.png", "rollout.rrd", "eval/eval.json", "eval/eval.md",
                 "README.md"):
        assert (MODEL / name).is_file(), name


def test_shipped_policy_onnx_matches_torch(tmp_path):
    model, side = export_policy(MODEL, "onnx", tmp_path / "policy.onnx")
    res = check_onnx(MODEL, model, steps=30, num_envs=3)
    assert res["max_abs_diff"] < 1e-4 * max(1.0, res["max_abs_action"])


def test_shipped_policy_walks_5_s_without_falling():
    policy = load_policy(MODEL)
    res = run_schedule(policy, [Segment(time_s=0.0, skill="walk", vx=0.6, vy=0.0)], 5.0)
    assert res["fell_at_s"] is None
    assert len(res["series"]["t"]) == 150

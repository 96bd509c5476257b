"""trainer fit stops cleanly on SIGTERM, and on SIGINT even when started with SIGINT ignored (`cmd &`)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from trainer.synthetic import synthetic_dataset

TINY = ["--config", "small_cpu", "--envs", "8", "--iterations", "100000", "--set", "ppo.num_steps_per_env=8",
        "--set", "policy.actor_hidden=[32]", "--set", "policy.critic_hidden=[32]", "--set", "amp.hidden=[32]",
        "--set", "train.disc_batch_size=64", "--set", "env.threads=1", "--set", "amp.replay_capacity=1000",
        "--set", "train.checkpoint_every=1", "--set", "train.log_every=1", "--set", "train.max_wall_s=0"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("sig") / "bhl.h5"
    synthetic_dataset("bhl", path, features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    return path


@pytest.mark.parametrize("sig", ["TERM", "INT-ignored"])
def test_signal_stops_training_with_a_checkpoint(dataset, tmp_path, sig):
    out = tmp_path / "run"
    ignore_int = sig == "INT-ignored"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "trainer.cli", "fit", str(dataset), "--robot", "bhl", *TINY,
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignore_int else None)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and not list((out / "checkpoints").glob("ckpt_*.pt")):
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.5)
        assert list((out / "checkpoints").glob("ckpt_*.pt")), "no checkpoint within 240 s"
        proc.send_signal(signal.SIGINT if ignore_int else signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted at iteration" in err and "last checkpoint" in err
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert rows and all(r["iteration"] == i for i, r in enumerate(rows))  # whole lines only

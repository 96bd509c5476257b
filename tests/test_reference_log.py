"""Behaviour is unchanged: seeded training runs reproduce the log recorded before the trainer redesign (issue 14).

Recorded at commit 1b77484 (main's HEAD when issue 14 started, before any trainer code changed) with
``PYTHONPATH=. python -m tests.test_reference_log --record`` on the MuJoCo C backend, one torch thread
and one physics thread. Each case runs ``trainer fit``'s loop (:class:`trainer.fit.Trainer` with a run
directory) on the synthetic BHL dataset of :func:`trainer.synthetic.synthetic_dataset` and compares
every line of ``RUN/log.jsonl`` (every logged scalar: the reward terms, losses, learning rate,
discriminator statistics, episode lengths, foot contact, power) except the four wall-clock figures
(``wall_s``, ``samples_per_s``, ``rollout_s``, ``update_s``), plus the sum of every actor-critic and
discriminator parameter after the last iteration.

The comparison is exact (``==`` on the JSON floats, which round-trip float64): the same build, seeds and
thread counts give bit-identical runs on the C backend. A machine with another torch/MKL build or CPU
instruction set may round float32 matrix products differently; the reference then needs recording
again on that machine at the pre-redesign commit above, never with the redesigned code.

The configuration of each case is stored in the reference file as a full ``TrainConfig.to_dict()`` of
the pre-redesign code (positional ``reg_weights``/``mt_weights`` tuples included), so the test also
proves that such stored configurations still load, and it depends on no shipped config file.

Cases: ``amp`` (20 iterations; style + task with every extra on: energy, alive bonus, regularisation
terms, feet air time; domain randomisation; RSI; discriminator warm-up), ``ec`` (5 iterations, the
energy baseline with Cassie's contact-gated task reward), ``mt`` (5 iterations, motion tracking),
``ss`` (3 iterations, one skill, no one-hot).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

REFERENCE = Path(__file__).resolve().parent / "data" / "reference_log.json"
TIMING_KEYS = ("wall_s", "samples_per_s", "rollout_s", "update_s")

_BASE = {
    "env": {"num_envs": 8, "threads": 1, "rsi_prob": 0.5, "episode_length_s": 2.0, "obs_history": 3},
    "policy": {"actor_hidden": [32], "critic_hidden": [32]},
    "ppo": {"num_steps_per_env": 8, "learning_rate": 3e-4, "lr_max": 3e-3, "num_learning_epochs": 2,
            "num_mini_batches": 2},
    "amp": {"hidden": [32], "replay_capacity": 1000, "learning_rate": 1e-4},
    "train": {"disc_batch_size": 64, "disc_updates": 2, "torch_threads": 1, "checkpoint_every": 1000,
              "seed": 7},
}
CASES = {
    "amp": (20, {"train": {"w_style": 1.0, "w_energy": 0.05, "alive_bonus": 0.1, "reg_weights": [0.1, 0.1, 0.1, 0.1],
                           "w_air_time": 0.5, "air_time_target": 0.0, "disc_warmup_iterations": 2},
                 "domain_rand": {"enabled": True}, "env": {"target_vx_mode": "reference"}}),
    "ec": (5, {"env": {"rsi_prob": 0.0, "task_reward_requires_contact": True},
               "train": {"reward": "ec", "w_style": 0.0, "w_energy": 0.2, "alive_bonus": 0.5}}),
    "mt": (5, {"env": {"reference_tracking": True}, "train": {"reward": "mt", "w_style": 0.0}}),
    "ss": (3, {"train": {"mode": "ss", "single_skill": "jog"}}),
}


def _merge(a: dict, b: dict) -> dict:
    out = {k: dict(v) for k, v in a.items()}
    for s, values in b.items():
        out.setdefault(s, {}).update(values)
    return out


def case_config(name: str) -> dict:
    """The case's configuration as a stored (``to_dict``) configuration of the current code."""
    from trainer.config import TrainConfig, validate

    iterations, over = CASES[name]
    cfg = TrainConfig.from_dict(_merge(_merge(_BASE, over), {"train": {"iterations": iterations}}), name)
    validate(cfg)
    return cfg.to_dict()


def run_case(stored_config: dict, dataset: Path, out: Path) -> dict:
    """Train from a stored configuration; ``{"log": [per-iteration records], "param_sums": {...}}``."""
    from trainer.config import TrainConfig, validate
    from trainer.fit import Trainer

    torch.set_num_threads(1)
    cfg = TrainConfig.from_dict(stored_config, "reference")
    validate(cfg)
    tr = Trainer(cfg, dataset, "bhl", out)
    tr.run()
    log = [{k: v for k, v in json.loads(ln).items() if k not in TIMING_KEYS}
           for ln in (out / "log.jsonl").read_text().splitlines()]
    sums = {"actor_critic": float(sum(p.detach().double().sum() for p in tr.actor_critic.parameters())),
            "discriminator": float(sum(p.detach().double().sum() for p in tr.amp.discriminator.parameters()))}
    return {"log": log, "param_sums": sums}


def make_dataset(path: Path) -> Path:
    from trainer.synthetic import synthetic_dataset

    synthetic_dataset("bhl", path)
    return path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("reflog") / "bhl.h5")


@pytest.mark.parametrize("name", list(CASES))
def test_training_log_equals_reference(dataset, tmp_path, name):
    ref = json.loads(REFERENCE.read_text())["cases"][name]
    got = run_case(ref["config"], dataset, tmp_path / "run")
    assert len(got["log"]) == len(ref["log"])
    for it, (g, r) in enumerate(zip(got["log"], ref["log"])):
        # keys added after the reference: only the per-term reward breakdown ("<group>.<term>_reward"),
        # whose terms sum to their group's logged value
        added = set(g) - set(r)
        assert set(r) <= set(g) and all("." in k and k.endswith("_reward") for k in added), \
            f"{name} iteration {it}: logged keys differ: {sorted(set(r) ^ set(g))}"
        for group in {k.split(".")[0] for k in added}:
            parts = sum(g[k] for k in added if k.startswith(group + "."))
            assert parts == pytest.approx(g[f"{group}_reward"], rel=1e-5, abs=1e-7), (name, it, group)
        diff = {k: (g[k], r[k]) for k in r if g[k] != r[k]}
        assert not diff, f"{name} iteration {it}: {diff}"
    assert got["param_sums"] == ref["param_sums"]


def record() -> None:
    """Write tests/data/reference_log.json (only ever at the pre-redesign commit named in the docstring)."""
    import subprocess
    import tempfile

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    out = {"commit": commit, "cases": {}}
    with tempfile.TemporaryDirectory() as d:
        ds = make_dataset(Path(d) / "bhl.h5")
        for name in CASES:
            stored = case_config(name)
            out["cases"][name] = {"config": stored, **run_case(stored, ds, Path(d) / name)}
    REFERENCE.parent.mkdir(exist_ok=True)
    REFERENCE.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python -m tests.test_reference_log --record")
    record()

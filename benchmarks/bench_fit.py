"""Training throughput of a trainer configuration: samples per second including every update.

``python -m benchmarks.bench_fit [--config cpu] [--robot bhl] [--dataset FILE] [--iterations 6] [--warmup 2]
[--set section.key=value ...] [--json FILE]``

Runs ``trainer.fit.Trainer`` for ``warmup + iterations`` iterations (no checkpoints) and reports, over the
timed iterations, samples per second of the whole loop (rollout, style reward, PPO and discriminator
updates), and the rollout and update shares. The dataset is the packed ``processed/<robot>/<robot>_paper.h5``
when it exists, else a synthetic one of the robot's features (same shapes, so the same cost). Issue 12's goal
for ``--config cpu``: at least 10k samples/s on the idle 2-core machine. Results: benchmarks/results/fit.md.
Run it with nothing else on the machine.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from motionkit.paths import PROJECT_ROOT
from trainer.config import resolve
from trainer.fit import Trainer


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="cpu")
    ap.add_argument("--robot", default="bhl")
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], dest="overrides")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    cfg = resolve(a.config, a.robot, a.overrides)
    cfg.train.checkpoint_every = 10**9
    torch.set_num_threads(cfg.train.torch_threads)
    with tempfile.TemporaryDirectory() as tmp:
        ds = Path(a.dataset) if a.dataset else PROJECT_ROOT / "processed" / a.robot / f"{a.robot}_paper.h5"
        if not ds.is_file():
            from trainer.env import default_features
            from trainer.synthetic import synthetic_dataset
            from motionkit.robot import RobotSpec

            spec = RobotSpec.load(a.robot)
            feats = default_features(spec) + (("feet_vel_local",) if a.robot == "bhl" else ())
            ds = Path(tmp) / "synthetic.h5"
            synthetic_dataset(spec, ds, skills=("cat-walk", "walk", "jog"), frames=120, features=feats)
        tr = Trainer(cfg, ds, a.robot)
        times = []
        for i in range(a.warmup + a.iterations):
            t0 = time.perf_counter()
            stats = tr.train_iteration()
            if i >= a.warmup:
                times.append((time.perf_counter() - t0, stats.values["rollout_s"], stats.values["update_s"]))
    n = cfg.env.num_envs * cfg.ppo.num_steps_per_env
    wall = sum(t[0] for t in times)
    res = {"config": a.config, "robot": a.robot, "overrides": a.overrides, "dataset": str(ds.name),
           "envs": cfg.env.num_envs, "steps_per_env": cfg.ppo.num_steps_per_env, "samples_per_iteration": n,
           "policy": list(cfg.policy.actor_hidden), "discriminator": list(cfg.amp.hidden),
           "iterations_timed": len(times), "seconds_per_iteration": wall / len(times),
           "samples_per_s": n * len(times) / wall,
           "rollout_share": sum(t[1] for t in times) / wall, "update_share": sum(t[2] for t in times) / wall}
    print(f"{a.config} on {a.robot}: {res['samples_per_s']:.0f} samples/s including updates "
          f"({res['seconds_per_iteration']:.2f} s per iteration of {n} samples; rollout {res['rollout_share']:.0%}, "
          f"update {res['update_share']:.0%})")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()

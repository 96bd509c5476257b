"""Package a trained run for sharing: ``trainer ship RUN --out models/<robot>``.

The packaged directory is itself a run directory that ``trainer eval``, ``trainer export``,
``trainer rollout`` and ``trainer eval --schedule`` accept, small enough for a repository:

``latest.pt``
    a policy-only checkpoint: actor-critic (with its observation normalisers) and the discriminator
    with their configuration, without optimiser states, the replay buffer or the environments' state;
    ``dataset`` points at the ``dataset.h5`` beside it.
``config.toml``
    the checkpoint's configuration (what ``trainer fit`` writes as the run's config.toml).
``dataset.h5``, ``dataset.json``
    the packed dataset the policy was trained on (reference motions for eval's pose error, reference
    speeds for ``env.target_vx_mode = "reference"``) and its sha256, name, robot and where it came from.
``curves.png``
    the learning curves (``trainer plot``).
``export/policy.onnx``, ``export/policy.onnx.json``
    the deployable policy (``trainer export --format onnx``) and its sidecar.
``eval/``
    ``eval.json`` and ``eval.md`` (``trainer eval``), the walk schedule's ``schedule.json`` / ``.png``, run
    on ``export/policy.onnx`` by onnxruntime (``"actor": "onnx"``).
``rollout.png``, ``rollout.rrd``
    a contact sheet and a rerun recording of a rollout (``trainer rollout --png --rrd``).
``README.md``
    how it was trained and what it measures, written by the caller (kept when it exists).

Nothing is overwritten without ``force``; every file is written to a temporary name and renamed.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import torch

from motionkit.errors import MotionkitError
from motionkit.fileio import atomic_output, sha256_file
from trainer import checkpoint
from trainer.checkpoint import atomic_torch_save
from trainer.export import export_policy

POLICY_KEYS = ("format", "version", "world_size", "iteration", "wall_s", "robot", "dataset", "dataset_name",
               "skill_names", "config", "obs_dim", "value_obs_dim", "action_dim")


def policy_only(ck: dict[str, Any], dataset_name: str) -> dict[str, Any]:
    """The checkpoint's policy and discriminator weights and what loading them needs, nothing else."""
    out = {k: ck[k] for k in POLICY_KEYS if k in ck}
    out["ppo"] = {"actor_critic": ck["ppo"]["actor_critic"]}
    out["amp"] = {k: ck["amp"][k] for k in ("discriminator", "normalizer") if k in ck["amp"]}
    out["replay"] = None
    out["dataset"] = dataset_name  # resolved relative to the checkpoint's directory by load_policy
    out["shipped"] = True
    return out


def ship(run: str | Path, out: str | Path, *, dataset: str | Path | None = None, episodes: int = 6,
         schedule: str | Path | None = None, rollout_steps: int = 300, force: bool = False) -> Path:
    """Write the packaged run ``out`` from run directory (or checkpoint) ``run``; returns ``out``."""
    from trainer.evaluation.policy import checkpoint_file
    src = checkpoint_file(run)
    if not src.is_file():
        raise MotionkitError("no checkpoint (a checkpoint file, or a run directory with latest.pt)", run)
    out = Path(out)
    if out.exists() and any(p.name != "README.md" for p in out.iterdir()) and not force:
        raise MotionkitError("output directory is not empty; use --force to replace its files", out)
    out.mkdir(parents=True, exist_ok=True)
    ck = checkpoint.load(src)
    ds_path = Path(dataset) if dataset is not None else Path(ck.get("dataset") or "")
    if not ds_path.is_file():
        raise MotionkitError(f"the run's dataset {str(ds_path)!r} is not available; pass --dataset", src)
    # the dataset and the policy-only checkpoint
    ds_dst = out / "dataset.h5"
    with atomic_output(ds_dst, force=True) as tmp:
        shutil.copyfile(ds_path, tmp)
    from motionkit.dataset import read_dataset

    ds = read_dataset(ds_dst)
    meta = {"file": ds_dst.name, "sha256": sha256_file(ds_dst), "name": ds.name, "robot": ds.robot,
            "skills": list(ds.skill_names), "source": str(ds_path), "spec": ds.spec_path,
            "clips": list(ds.clip_names), "clip_sha256": list(ds.clip_sha256)}
    with atomic_output(out / "dataset.json", force=True) as tmp:
        tmp.write_text(json.dumps(meta, indent=1) + "\n")
    atomic_torch_save(policy_only(ck, ds_dst.name), out / "latest.pt")
    run_dir = src.parent.parent if src.parent.name == "checkpoints" else src.parent  # RUN/checkpoints/ckpt_N.pt
    # the checkpoint's own config (the run's config.toml is the last process's: a --resume with other
    # --iterations rewrites it)
    from trainer.config import TrainConfig

    with atomic_output(out / "config.toml", force=True) as tmp:
        tmp.write_text(TrainConfig.from_dict(ck["config"], "checkpoint").to_toml())
    # learning curves, metrics, a rollout
    log = run_dir / "log.jsonl"
    if log.is_file():
        from trainer.evaluation.plots import plot_runs

        plot_runs([run_dir], out / "curves.png", force=True)
    from trainer.evaluation.evaluate import evaluate
    from trainer.evaluation.report import render_markdown, write_outputs
    res = evaluate([out], None, episodes=episodes)
    write_outputs(res, out / "eval", force=True)
    # the deployable model; the schedule runs on it (onnxruntime), as a robot would
    onnx_path, _ = export_policy(out, "onnx", out / "export" / "policy.onnx", force=True)
    if schedule is not None:
        from trainer.evaluation.schedule import schedule_outputs

        schedule_outputs(out, schedule, out / "eval", force=True, onnx=onnx_path)
    from trainer.fit import rollout_stats

    # what `trainer rollout OUT DATASET --envs 1 --steps N [--skill walk] --png --rrd --force` writes
    st = rollout_stats(out, ds_dst, num_envs=1, steps=rollout_steps, seed=123, rrd=out / "rollout.rrd",
                       png=out / "rollout.png", force=True, skill="walk" if "walk" in ds.skill_names else None)
    a = st["all"]
    print(f"rollout of the packaged policy: {a['episodes']} ended + {a['running']} running, fall rate "
          f"{a['fall_rate']:.2f}, vx {a['vx']:.2f} m/s (target {a['vx_target']:.2f}); {out / 'rollout.png'}")
    return out

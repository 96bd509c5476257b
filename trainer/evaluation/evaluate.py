"""``trainer eval``: the paper's evaluation of trained checkpoints (Piseno et al., IV-C, V; SPEC 8).

For every checkpoint: the policy (mean action, ``act_inference``, with its observation normaliser) runs in
the environment built from the checkpoint's own configuration, ``episodes`` episodes per skill in one batch
(one simulation per episode; :func:`trainer.evaluation.rollout.run_episodes`); an episode that lasts
``env.episode_length_s`` (600 steps) is a success. Per skill: pose error against the skill's reference clips,
energy, target-velocity RMSE, success rate, mean episode length, gait (:mod:`trainer.evaluation.summary`).
With ``dr`` the evaluation is repeated with the configuration's domain randomization enabled (Sim-DR:
Table III). Several checkpoints (seeds, methods) are summarised together; :mod:`trainer.evaluation.report`
writes the outputs.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Sequence

import torch

from motionkit.dataset import AmpDataset
from motionkit.errors import MotionkitError
from trainer.evaluation.gait import reference_gait
from trainer.evaluation.policy import load_eval_dataset, load_policy, method_label
from trainer.evaluation.summary import (
    MetricSettings, collapse_from_episodes, evaluate_setting, group_results, reference_clips,
)


def evaluate_checkpoint(path: str | Path, dataset: str | Path | AmpDataset | None = None, *, episodes: int = 10,
                        skills: Sequence[str] | None = None, dr: bool = False, seed: int = 0,
                        steps: int | None = None, settings: MetricSettings | None = None) -> dict[str, Any]:
    """Evaluate one checkpoint: ``{"checkpoint", "iteration", "sim", "sim_dr", "collapse", ...}``."""
    policy = load_policy(path)
    torch.set_num_threads(max(1, policy.cfg.train.torch_threads))
    ds = load_eval_dataset(policy, dataset)
    st = copy.copy(settings) if settings is not None else MetricSettings()
    st.fps = policy.robot.control_rate
    if skills:
        unknown = [s for s in skills if s not in policy.skill_names]
        if unknown:
            raise MotionkitError(f"unknown skills {unknown} (dataset skills: {', '.join(policy.skill_names)})")
        ids = [policy.skill_names.index(s) for s in skills]
    else:
        ids = list(policy.trained_skills)
    if episodes < 1:
        raise MotionkitError("--episodes must be >= 1")
    joints = list(policy.robot.actuated_joints)
    noise = set(ds.noise.get("joints", [])) if st.pose_exclude_noise else set()
    pose_joints = [j for j in joints if j not in noise]
    if not pose_joints:
        raise MotionkitError("no joints left for the pose error", ds.path)
    st.pose_columns = None if len(pose_joints) == len(joints) else [joints.index(j) for j in pose_joints]
    refs = reference_clips(ds, pose_joints)
    sim, by_skill = evaluate_setting(policy, ds, refs, ids, episodes, dr=False, seed=seed, steps=steps, st=st)
    sim_dr = None
    if dr:
        sim_dr, _ = evaluate_setting(policy, ds, refs, ids, episodes, dr=True, seed=seed, steps=steps, st=st)
    return {
        "checkpoint": str(policy.path), "iteration": policy.iteration, "robot": policy.robot.name,
        "mode": policy.cfg.train.mode, "method": method_label(policy), "seed": policy.cfg.train.seed,
        "skill_names": policy.skill_names,
        "evaluated_skills": [policy.skill_names[i] for i in ids], "dataset": str(ds.path) if ds.path else ds.name,
        "episodes_per_skill": episodes, "eval_seed": seed,
        "settings": {"window_s": st.window_s, "pose_mode": st.pose_mode, "energy_edges": st.energy_edges,
                     "fps": st.fps, "pose_joints": pose_joints},
        "sim": sim, "sim_dr": sim_dr,
        "reference_gait": reference_gait(ds),
        "collapse": collapse_from_episodes(by_skill, refs, ds.fps, st),
    }


def evaluate(paths: Sequence[str | Path], dataset: str | Path | None = None, **kw: Any) -> dict[str, Any]:
    """Evaluate every checkpoint (e.g. one per seed) and summarise: the ``eval.json`` content."""
    if not paths:
        raise MotionkitError("no checkpoint to evaluate")
    runs = [evaluate_checkpoint(p, dataset, **kw) for p in paths]
    return group_results(runs)


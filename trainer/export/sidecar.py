"""The JSON sidecar of an exported policy: observation layout, action rule, PD gains, control rate and (MT)
the reference clips, what a robot-side runner needs besides the network."""

from __future__ import annotations

from typing import Any

import numpy as np

from trainer.env import LocomotionEnv
from trainer.evaluation.policy import LoadedPolicy
from trainer.evaluation.summary import reference_clips

EXPORT_FORMAT = "trainer.policy_export"


EXPORT_VERSION = 1


ORIENTATION_TEXT = {
    "quat_heading": "root quaternion wxyz with the heading (yaw) removed, sign chosen so that w >= 0",
    "quat_world": "root quaternion wxyz in the world frame, sign chosen so that w >= 0",
    "gravity": "unit gravity direction (0, 0, -1) expressed in the root body frame",
}


def _slice(name: str, start: int, width: int, **extra: Any) -> dict[str, Any]:
    return {"name": name, "start": int(start), "stop": int(start + width), **extra}


def policy_sidecar(policy: LoadedPolicy, env: LocomotionEnv) -> dict[str, Any]:
    """The runner-side description of the policy's interface (see the module docstring)."""
    A = env.layout.num_actions
    return {
        "format": EXPORT_FORMAT,
        "version": EXPORT_VERSION,
        "robot": policy.robot.name,
        "checkpoint": str(policy.path),
        "iteration": policy.iteration,
        "mode": policy.cfg.train.mode,
        "skill_names": list(policy.skill_names),
        "trained_skills": [policy.skill_names[i] for i in policy.trained_skills],
        "network": {
            "input": {"name": "obs", "shape": ["batch", env.obs_dim], "dtype": "float32",
                      "note": "raw observation: the normalisation is part of the network"},
            "output": {"name": "action", "shape": ["batch", A], "dtype": "float32",
                       "note": "deterministic action (policy mean), before clipping"},
        },
        "control": {"rate_hz": policy.robot.control_rate, "dt_s": env.control_dt,
                    "physics_timestep_s": policy.robot.timestep, "substeps": int(policy.robot.substeps)},
        "observation": _observation_sidecar(policy, env),
        "action": _action_sidecar(policy, env),
        "pd": _pd_sidecar(env),
        "normalization": {"baked_in": True, "clip": policy.cfg.policy.obs_clip if policy.cfg.policy.normalize_obs
                          else None},
        **({"reference": reference_sidecar(policy, env)} if policy.cfg.env.reference_tracking else {}),
    }


def _observation_sidecar(policy: LoadedPolicy, env: LocomotionEnv) -> dict[str, Any]:
    """The policy observation: frame layout, history order, absolute slices of every block."""
    cfg, lay = policy.cfg.env, env.layout
    A, H, pf, ori = lay.num_actions, lay.history, lay.policy_frame, lay.orientation
    frame = [
        _slice("orientation", 0, ori, description=ORIENTATION_TEXT[cfg.base_orientation],
               mode=cfg.base_orientation),
        _slice("joint_pos", ori, A, description="q - q_nominal of the actuated joints (rad), actuator order"),
        _slice("joint_vel", ori + A, A, description="qdot of the actuated joints (rad/s), actuator order"),
        _slice("previous_action", ori + 2 * A, A,
               description="the previous step's raw action clipped to +-action.clip (0 after a reset)"),
    ]
    blocks = [_slice("history", 0, H * pf, description=f"{H} frames, oldest first, current step last")]
    blocks.append(_slice("target_velocity", H * pf, 2, columns=["vx", "vy"],
                         description="commanded base xy velocity in the heading (robot yaw) frame, m/s"))
    if lay.num_skills_obs:
        blocks.append(_slice("skill_one_hot", H * pf + 2, lay.num_skills_obs, columns=list(policy.skill_names),
                             description="1 at the commanded skill, 0 elsewhere"))
    if cfg.reference_tracking:
        blocks.append(_slice("reference_joint_pos", H * pf + 2 + lay.num_skills_obs, A, columns=list(env.joints),
                             description="MT: joint positions of the tracked reference clip's next frame minus "
                                         "action.nominal (rad), actuator order; see `reference`"))
    return {
        "dim": env.obs_dim,
        "history": H,
        "history_order": "oldest first, current step last",
        "on_reset": "every history frame is the first frame (previous action 0); the filtered target "
                    "starts at the nominal pose",
        "frame_dim": pf,
        "frame": frame,
        "frames": [{"step": k - (H - 1), "start": k * pf, "stop": (k + 1) * pf} for k in range(H)],
        "blocks": blocks,
    }


def _action_sidecar(policy: LoadedPolicy, env: LocomotionEnv) -> dict[str, Any]:
    """The action rule: joint order, nominal pose, scale, clip, low-pass filter and PD target limits."""
    cfg, m = policy.cfg.env, env.model
    lim = m.actuator_ctrllimited.astype(bool)
    return {
        "dim": env.layout.num_actions,
        "joint_names": list(env.joints),
        "nominal": env.q_nominal.tolist(),
        "scale": cfg.action_scale,
        "clip": cfg.action_clip,
        "filter_alpha": cfg.action_filter_alpha,
        "target_lo": [float(x) if l else None for x, l in zip(m.actuator_ctrlrange[:, 0], lim)],
        "target_hi": [float(x) if l else None for x, l in zip(m.actuator_ctrlrange[:, 1], lim)],
        "formula": [
            "a = clip(action, -clip, clip)",
            "target_raw = nominal + scale * a",
            "target = filter_alpha * target_raw + (1 - filter_alpha) * target_previous  (once per control step)",
            "target = clamp(target, target_lo, target_hi)",
            "the next observation's previous_action is a",
        ],
    }


def _pd_sidecar(env: LocomotionEnv) -> dict[str, Any]:
    """The servos as simulated: per-joint kp, kd and torque limits."""
    m = env.model
    force_lim = m.actuator_forcelimited.astype(bool)
    return {
        "kp": m.actuator_gainprm[:, 0].tolist(),
        "kd": (-m.actuator_biasprm[:, 2]).tolist(),
        "torque_limit": [float(max(abs(lo), abs(hi))) if fl else None
                         for (lo, hi), fl in zip(m.actuator_forcerange, force_lim)],
        "formula": "tau = clamp(kp * (target - q) - kd * qdot, -torque_limit, torque_limit), every physics step",
    }


def reference_sidecar(policy: LoadedPolicy, env: LocomotionEnv) -> dict[str, Any]:
    """MT: the reference clips a runner plays into the ``reference_joint_pos`` block, and how."""
    ds = env.reference.dataset
    per_skill = reference_clips(ds, env.joints)  # (R, A) joint positions of each skill's clips, dataset order
    clips = []
    for sid, qs in enumerate(per_skill):
        names = [str(n) for n, k in zip(ds.clip_names, ds.clip_skill) if int(k) == sid]
        clips += [{"name": n, "skill": policy.skill_names[sid], "frames": len(q), "joint_pos": np.round(q, 6).tolist()}
                  for n, q in zip(names, qs)]
    return {
        "dataset": str(ds.path) if ds.path else ds.name,
        "fps": float(ds.fps),
        "cycles": bool(ds.cycles),
        "joint_names": list(env.joints),
        "rule": ["at the episode's start pick a clip of the commanded skill; k = 0 (its first frame)",
                 "every observation's reference_joint_pos = clip.joint_pos[(k + 1) mod clip.frames] - action.nominal",
                 "after every control step k = k + 1 (the clip loops at its end)",
                 "when the commanded skill changes: a clip of the new skill, k = 0"],
        "clips": clips,
    }


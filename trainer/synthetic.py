"""Tiny synthetic AMP datasets for tests and benchmarks (not for training real policies).

:func:`synthetic_dataset` writes a file in the packed-dataset schema
(``motionkit.dataset.write_dataset``) whose "clips" are kinematic sinusoids
around the robot's nominal pose, one clip per skill with its own frequency,
amplitude and forward speed; a foot is "in contact" while its body origin is
within 2 cm of the lower foot's. Features go through the one implementation in
:mod:`motionkit.features` (MuJoCo kinematics of the robot model), exactly as
the packer and the environment compute them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from motionkit.dataset import AmpDataset, write_dataset
from trainer.env import default_features
from motionkit.features import FeatureSpec, amp_observation, sequence_features, state_from_qpos
from motionkit.robot import RobotSpec


def synthetic_dataset(
    robot: RobotSpec | str,
    path: str | Path | None = None,
    *,
    skills: Sequence[str] = ("walk", "jog"),
    frames: int = 45,
    features: Sequence[str] | None = None,
    history: int = 3,
    seed: int = 0,
) -> AmpDataset:
    """A dataset of ``len(skills)`` clips of ``frames`` frames at the robot's control rate; written if ``path``."""
    rb = robot if isinstance(robot, RobotSpec) else RobotSpec.load(robot)
    feats = tuple(features) if features is not None else default_features(rb)
    fs = FeatureSpec.build(rb, feats)
    m = rb.model
    fps = rb.control_rate
    rng = np.random.default_rng(seed)
    q0 = rb.nominal_qpos(m)
    act_q = rb.qpos_indices(rb.actuated_joints)
    lo_hi = rb.joint_limits(rb.actuated_joints)
    rows, qposs, qvels, fclip, findex, wins, wframe, wclip, wskill = [], [], [], [], [], [], [], [], []
    contacts = []
    offset = 0
    for sid, _ in enumerate(skills):
        t = np.arange(frames) / fps
        freq, amp, speed = 1.0 + 0.5 * sid, 0.15 + 0.1 * sid, 0.6 + 0.4 * sid
        phase = rng.uniform(0, 2 * np.pi, len(act_q))
        qpos = np.tile(q0, (frames, 1))
        qpos[:, 0] = speed * t
        qpos[:, act_q] += amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
        qpos[:, act_q] = np.clip(qpos[:, act_q], lo_hi[:, 0], lo_hi[:, 1])
        sole = _sole_heights(rb, m, qpos)
        qpos[:, 2] -= sole.min(axis=1)  # the lower sole on the floor in every frame (gait measures need it)
        sole -= sole.min(axis=1, keepdims=True)
        qvel = np.zeros((frames, m.nv))
        for k in range(frames):
            a, b = max(k - 1, 0), min(k + 1, frames - 1)
            mujoco.mj_differentiatePos(m, qvel[k], (b - a) / fps, qpos[a], qpos[b])
        st = state_from_qpos(m, fs, qpos)
        contacts.append(sole <= 0.01)
        x = sequence_features(st, fs, 1.0 / fps)
        tt = np.arange(history, frames)  # windows end at t >= history: row 0 has no velocity of its own
        hist = x[tt[:, None] + np.arange(-history + 1, 1)[None, :]]
        wins.append(amp_observation(hist, sid, len(skills)).astype(np.float32))
        wframe.append(offset + tt)
        wclip.append(np.full(len(tt), sid))
        wskill.append(np.full(len(tt), sid))
        rows.append(x)
        qposs.append(qpos)
        qvels.append(qvel)
        fclip.append(np.full(frames, sid))
        findex.append(np.arange(frames))
        offset += frames
    features_all = np.concatenate(rows)
    count = np.full(len(skills), frames - history)
    S = len(skills)
    ds = AmpDataset(
        name=f"synthetic_{rb.name}", description="synthetic sinusoids for tests", robot=rb.name, fps=fps,
        history=history, skill_names=list(skills), one_hot=True,
        skills=[{"name": s, "source": "synthetic", "clips": [f"synthetic_{s}"]} for s in skills],
        layout=fs.layout, joints=list(fs.joints), feet_bodies=list(fs.feet_bodies), hand_bodies=list(fs.hand_bodies),
        features=features_all, qpos=np.concatenate(qposs), qvel=np.concatenate(qvels),
        frame_clip=np.concatenate(fclip), frame_index=np.concatenate(findex),
        clip_names=[f"synthetic_{s}" for s in skills], clip_offsets=np.arange(S) * frames,
        clip_frames=np.full(S, frames), clip_skill=np.arange(S), clip_files=["" for _ in skills],
        clip_sha256=["" for _ in skills], clip_source_sha256=["" for _ in skills],
        windows=np.concatenate(wins), window_frame=np.concatenate(wframe), window_clip=np.concatenate(wclip),
        window_skill=np.concatenate(wskill), skill_window_start=np.concatenate([[0], np.cumsum(count)[:-1]]),
        skill_window_count=count, feature_mean=features_all.mean(0), feature_std=features_all.std(0),
        noise_columns=np.zeros(fs.dim, dtype=bool), foot_contact=np.concatenate(contacts),
        model_joints=[[m.joint(j).name, mujoco.mjtJoint(m.jnt_type[j]).name.removeprefix("mjJNT_").lower(),
                       int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])] for j in range(m.njnt)],
    )
    ds.check()
    if path is not None:
        write_dataset(ds, path, force=True)
        ds.path = Path(path)
    return ds


def _sole_heights(rb: RobotSpec, m: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """(T, 2) lowest sole point of each foot for configurations ``qpos``."""
    from motionkit.retarget.pipeline import sole_heights

    d = mujoco.MjData(m)
    out = np.empty((len(qpos), 2))
    for k, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        out[k] = sole_heights(rb, m, d)
    return out

"""Rerun recordings of policy rollouts (``trainer rollout --rrd``, ``trainer eval --schedule --rrd``).

:class:`RolloutRecorder` samples one environment of a :class:`trainer.env.LocomotionEnv`
after the reset and after every control step: its qpos (mapped by joint name to
the robot model's layout), foot contacts, base xy velocity in the heading frame
and the target velocity. :meth:`RolloutRecorder.write` turns the trajectory into a
:class:`motionkit.clip.RobotClip` (:func:`motionkit.retarget.pipeline.clip_from_qpos`)
and writes it with :func:`motionkit.viz.write_rrd`: the robot under
``world/<label>``, contacts as green points, and the time series
``plots/<label>/base_velocity`` (vx, vy, target vx, target vy) and
``plots/<label>/feet_contact`` (left, right; 0/1) next to the joint plots.
Frames: one per recorded sample (``steps + 1`` with the initial state). A
reset of the recorded environment (fall or time-out) shows as a jump back
to the start pose.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from motionkit import rotations as R
from trainer.env import LocomotionEnv
from trainer.env.frames import heading_cos_sin, to_heading


def scene_to_model_qpos(env: LocomotionEnv) -> np.ndarray:
    """Indices into the env's qpos giving the robot model's qpos layout (joints matched by name)."""
    m, sm = env.robot.ik_model, env.model
    idx = np.full(m.nq, -1, dtype=np.int64)
    root_j = int(m.body_jntadr[m.body(env.robot.root_body).id])
    sizes = {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4}
    for j in range(m.njnt):
        sj = int(sm.body_jntadr[env.root_body]) if j == root_j else mujoco.mj_name2id(
            sm, mujoco.mjtObj.mjOBJ_JOINT, m.joint(j).name)
        if sj < 0:
            raise ValueError(f"joint '{m.joint(j).name}' is not in the scene model")
        n = sizes.get(int(m.jnt_type[j]), 1)
        idx[m.jnt_qposadr[j]:m.jnt_qposadr[j] + n] = np.arange(sm.jnt_qposadr[sj], sm.jnt_qposadr[sj] + n)
    return idx


class RolloutRecorder:
    """Trajectory of environment ``env_id``; call :meth:`sample` after the reset and after each step."""

    def __init__(self, env: LocomotionEnv, env_id: int = 0) -> None:
        self.env, self.i = env, int(env_id)
        self._qidx = scene_to_model_qpos(env)
        self.qpos: list[np.ndarray] = []
        self.contact: list[np.ndarray] = []
        self.base_vel: list[np.ndarray] = []
        self.target_vel: list[np.ndarray] = []
        self.scene_qpos: list[np.ndarray] = []  # the env model's own layout, for rendering

    def sample(self) -> None:
        env, i = self.env, self.i
        qpos = env._qpos[i]
        _, c, s = heading_cos_sin(R.normalize(qpos[env.root_qpos + 3:env.root_qpos + 7])[None])
        self.qpos.append(qpos[self._qidx].copy())
        self.scene_qpos.append(qpos.copy())
        self.contact.append(env.foot_contacts()[i])
        self.base_vel.append(to_heading(env._qvel[i:i + 1, env.root_dof:env.root_dof + 2], c, s)[0])
        self.target_vel.append(env.command()[1][i])

    @property
    def num_frames(self) -> int:
        return len(self.qpos)

    def clip(self, name: str = "rollout"):
        from motionkit.retarget.pipeline import clip_from_qpos

        return clip_from_qpos(self.env.robot, np.array(self.qpos), 1.0 / self.env.control_dt,
                              np.array(self.contact), clip_name=name)

    def write(self, path: str | Path, *, label: str = "", force: bool = False) -> Path:
        """Write the recording (atomic; an existing file needs ``force``)."""
        from motionkit.viz import ViewItem, write_rrd

        if not self.qpos:
            raise ValueError("nothing recorded")
        vel = np.concatenate([np.array(self.base_vel), np.array(self.target_vel)], axis=1)
        item = ViewItem(clip=self.clip(), spec=self.env.robot, label=label or f"{self.env.robot.name}_rollout",
                        scalars={"base_velocity": (["vx", "vy", "target vx", "target vy"], vel),
                                 "feet_contact": (["left", "right"], np.array(self.contact, dtype=float))})
        return write_rrd([item], path, force=force)

    def write_png(self, path: str | Path, *, every: int = 10, cols: int = 6, title: str = "",
                  force: bool = False) -> Path:
        """Contact sheet of the recording (:func:`trainer.evaluation.render.write_contact_sheet`): frames, stance, velocity."""
        from trainer.evaluation.render import write_contact_sheet

        if not self.qpos:
            raise ValueError("nothing recorded")
        vel, target = np.array(self.base_vel), np.array(self.target_vel)
        return write_contact_sheet(
            path, self.env.model, np.array(self.scene_qpos), self.env.root_body, self.env.control_dt,
            contacts=np.array(self.contact), foot_names=tuple(self.env.robot.feet), velocity=vel[:, 0],
            target_velocity=target[:, 0], every=every, cols=cols, title=title or f"{self.env.robot.name} rollout", force=force)

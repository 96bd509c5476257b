"""Motion tracking (the MT baseline, SPEC 7): a phase-indexed reference clip per environment, its anchor in the
world, and the tracking errors of :data:`trainer.rewards.terms.TRACKING_TERMS`.

Each env tracks one clip of its skill, one dataset frame per control step, looped at the clip's end; the
clip's root trajectory is anchored (an SE(2) map) at the env's pose when tracking starts, and a looped clip
continues where its last loop ended. Written against the array API: the per-frame tables live in the
physics backend's namespace (numpy on the host for ``mujoco``, torch on the device for ``warp``), so MT
runs on both backends with the same code.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from motionkit import array_ops as X
from motionkit.errors import ConfigError
from trainer.env.frames import heading_quat
from trainer.rewards.kernels import contact_force_error, support_share


class MotionTracker:
    """The reference tables of a dataset and the tracking state of ``num_envs`` environments.

    ``qpos``/``qvel``: the dataset's frames in the environment model's layout (host numpy); ``act_qpos``,
    ``act_dof``, ``root_qpos``, ``root_dof``: the model's addresses; ``lower``: per actuated joint, whether
    it is a leg joint (the ``q_lower`` term); ``asarray``: host array -> backend array.
    """

    def __init__(self, ds: Any, qpos: np.ndarray, qvel: np.ndarray, *, act_qpos: np.ndarray, act_dof: np.ndarray,
                 root_qpos: int, root_dof: int, lower: np.ndarray, num_skills: int, num_envs: int, asarray: Any,
                 xp: Any, device: Any) -> None:
        if getattr(ds, "foot_contact", None) is None:
            raise ConfigError("the MT contact-force term needs the dataset's foot_contact (packed before it existed: "
                              "pack the spec again)", ds.path)
        self.xp, self.root_qpos, self.root_dof = xp, root_qpos, root_dof
        a, v = root_qpos, root_dof
        quat = X.normalize(qpos[:, a + 3:a + 7])
        ref_xy, ref_yaw = qpos[:, a:a + 2].copy(), X.yaw_of_quat(quat)
        starts, frames = np.asarray(ds.clip_offsets, dtype=np.int64), np.asarray(ds.clip_frames, dtype=np.int64)
        loop = _clip_loops(ds, starts, frames, ref_xy, ref_yaw, qvel[:, v:v + 2])
        self.clips_of_skill = [np.flatnonzero(np.asarray(ds.clip_skill) == k) for k in range(num_skills)]
        self.clip_offsets = starts
        x = asarray
        self.q, self.qd = x(qpos[:, act_qpos]), x(qvel[:, act_dof])
        self.quat_heading = x(heading_quat(quat))
        self.ang = x(qvel[:, v + 3:v + 6])
        self.xy, self.yaw = x(ref_xy), x(ref_yaw)
        self.support = x(support_share(np.asarray(ds.foot_contact, dtype=bool)))
        self.clip_start = x(np.repeat(starts, frames))  # per dataset frame: its clip's first frame and length
        self.clip_len = x(np.repeat(frames, frames))
        self.frame_clip = x(np.repeat(np.arange(len(starts)), frames))
        self.clip_loop = x(loop)
        self.lower = x(lower)
        self.frame = xp.zeros(num_envs, dtype=xp.int64, device=device)  # dataset frame each env tracks now
        self.anchor = x(np.zeros((num_envs, 3)))  # (x, y, yaw) placing the tracked clip loop's frame in the world

    # ------------------------------------------------------------------ phase
    def next_frame(self, frame: Any = None) -> Any:
        """The next frame of each env's clip (of ``frame``, default the tracked ones), looping at the clip's end."""
        frame = self.frame if frame is None else frame
        st = self.clip_start[frame]
        return st + (frame - st + 1) % self.clip_len[frame]

    def observation(self, q_nominal: Any) -> Any:
        """``(N, A)``: the next reference frame's actuated joints minus nominal (the end of the observations)."""
        return self.q[self.next_frame()] - q_nominal

    def start(self, ids: Any, skills: Any, rsi: Any, rsi_frames: Any, rng: Any) -> None:
        """Envs ``ids`` (skills ``skills``) track from a random clip's first frame, or (``rsi``) from their
        reference state's frame (``rsi_frames``, one per RSI env)."""
        xp = self.xp
        for k in xp.nonzero(~rsi)[0]:
            self.frame[ids[k]] = int(self.clip_offsets[rng.choice(self.clips_of_skill[int(skills[k])])])
        if rsi_frames is not None:
            self.frame[ids[xp.nonzero(rsi)[0]]] = rsi_frames

    def align(self, ids: Any, qpos: Any) -> None:
        """Anchor the tracked clip of envs ``ids`` at their state ``qpos`` (rows of ``ids``): the SE(2) map that
        takes the reference frame's root xy and yaw onto the env's root xy and yaw."""
        xp, f, a = self.xp, self.frame[ids], self.root_qpos
        th = X.yaw_of_quat(X.normalize(qpos[:, a + 3:a + 7])) - self.yaw[f]
        c, s = xp.cos(th), xp.sin(th)
        p = self.xy[f]
        self.anchor[ids, 0] = qpos[:, a] - (c * p[:, 0] - s * p[:, 1])
        self.anchor[ids, 1] = qpos[:, a + 1] - (s * p[:, 0] + c * p[:, 1])
        self.anchor[ids, 2] = th

    def advance(self) -> None:
        """One reference frame on; an env whose clip loops composes its anchor with the clip's loop map."""
        xp, f = self.xp, self.frame
        nxt = self.next_frame(f)
        w = xp.nonzero(nxt <= f)[0]
        if len(w):
            lp = self.clip_loop[self.frame_clip[f[w]]]
            th = self.anchor[w, 2]
            c, s = xp.cos(th), xp.sin(th)
            self.anchor[w, 0] += c * lp[:, 0] - s * lp[:, 1]
            self.anchor[w, 1] += s * lp[:, 0] + c * lp[:, 1]
            self.anchor[w, 2] = th + lp[:, 2]
        self.frame = nxt

    def restart(self, ids: Any, skills: Any, qpos: Any, rng: Any) -> None:
        """Track a random clip of each env's skill from its first frame, anchored at the env's pose ``qpos``."""
        for i, k in enumerate(ids):
            self.frame[k] = int(self.clip_offsets[rng.choice(self.clips_of_skill[int(skills[i])])])
        self.align(ids, qpos)

    # ------------------------------------------------------------------ errors
    def reference_position(self) -> Any:
        """``(N, 2)`` world xy of the reference root at the tracked frame (the anchored, looped clip trajectory)."""
        xp = self.xp
        p, t = self.xy[self.frame], self.anchor
        c, s = xp.cos(t[:, 2]), xp.sin(t[:, 2])
        return xp.stack([t[:, 0] + c * p[:, 0] - s * p[:, 1], t[:, 1] + s * p[:, 0] + c * p[:, 1]], axis=1)

    def errors(self, *, q: Any, qd: Any, quat: Any, ang: Any, xy: Any, v_error_xy: Any, torque: Any,
               foot_force: Any) -> dict[str, Any]:
        """Squared errors ``(N,)`` of the tracking terms at the current state vs the tracked frame.

        ``q``, ``qd``: actuated joints; ``quat``: root orientation; ``ang``: root angular velocity; ``xy``: root
        position; ``v_error_xy``: target minus base velocity (heading frame); ``torque``: actuator forces;
        ``foot_force``: vertical contact force per foot over the robot's weight. ``position`` is against
        :meth:`reference_position` (m^2); ``contact_force`` is :func:`trainer.rewards.kernels.contact_force_error`
        against the frame's support shares.
        """
        xp, f = self.xp, self.frame
        dq = q - self.q[f]
        dot = xp.clip(xp.abs(xp.sum(heading_quat(quat) * self.quat_heading[f], axis=1)), None, 1.0)
        return {
            "q_lower": xp.sum(dq[:, self.lower] ** 2, axis=1),
            "q_upper": xp.sum(dq[:, ~self.lower] ** 2, axis=1),
            "qdot": xp.sum((qd - self.qd[f]) ** 2, axis=1),
            "position": xp.sum((xy - self.reference_position()) ** 2, axis=1),
            "velocity": xp.sum(v_error_xy ** 2, axis=1),
            "orientation": (2.0 * xp.acos(dot)) ** 2,  # roll/pitch angle between root and reference (yaw-free)
            "angular_velocity": xp.sum((ang - self.ang[f]) ** 2, axis=1),
            "torque": xp.sum(torque ** 2, axis=1),
            "contact_force": contact_force_error(foot_force, self.support[f]),
        }

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict[str, Any]:
        copy = (lambda a: a.copy() if isinstance(a, np.ndarray) else a.clone())
        return {"ref_frame": copy(self.frame), "_ref_anchor": copy(self.anchor)}


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _clip_loops(ds: Any, starts: np.ndarray, frames: np.ndarray, xy: np.ndarray, yaw: np.ndarray,
                vxy: np.ndarray) -> np.ndarray:
    """Per clip, the SE(2) map ``x -> R(dyaw) x + c`` (``(c_x, c_y, dyaw)``) taking the clip's first frame to the
    state after its last one: from the dataset's ``cycles`` record (a ``[cycles]`` pack: the exact pose of frame
    ``stop``) or, for an uncut clip, the last frame moved on by one step of its root velocity and yaw rate."""
    cuts = {c["clip"]: c for c in (ds.cycles or {}).get("clips", [])}
    dt = 1.0 / float(ds.fps)
    loop = np.zeros((len(starts), 3))
    for c, (st, n) in enumerate(zip(starts, frames)):
        p0, y0, last = xy[st], yaw[st], st + n - 1
        cut = cuts.get(str(ds.clip_names[c]))
        if cut is not None:
            dx, dy = cut["loop_displacement"]
            pb = p0 + np.array([np.cos(y0) * dx - np.sin(y0) * dy, np.sin(y0) * dx + np.cos(y0) * dy])
            dyaw = float(cut["loop_yaw"])
        else:
            pb = xy[last] + dt * vxy[last]
            rate = _wrap(yaw[last] - yaw[last - 1]) if n > 1 else 0.0
            dyaw = float(_wrap(yaw[last] + rate - y0))
        cs, sn = np.cos(dyaw), np.sin(dyaw)
        loop[c] = (pb[0] - (cs * p0[0] - sn * p0[1]), pb[1] - (sn * p0[0] + cs * p0[1]), dyaw)
    return loop

"""The ``mujoco`` physics backend: MuJoCo C in one persistent :class:`mujoco.batch.Batch` (numpy views, float64,
host)."""

from __future__ import annotations

from typing import Any, Sequence

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from trainer.backends.base import DR_FIELDS, PhysicsError

_VEL = int(mujoco.mjtStage.mjSTAGE_VEL.value)
_NONE = int(mujoco.mjtStage.mjSTAGE_NONE.value)
_BAD_WARNINGS = (
    int(mujoco.mjtWarning.mjWARN_BADQPOS), int(mujoco.mjtWarning.mjWARN_BADQVEL),
    int(mujoco.mjtWarning.mjWARN_BADQACC), int(mujoco.mjtWarning.mjWARN_BADCTRL),
)
_WARNING_NAMES = ("BADQPOS", "BADQVEL", "BADQACC", "BADCTRL")


class MujocoBatchPhysics:
    """MuJoCo C: one persistent :class:`mujoco.batch.Batch` stepped on ``threads`` C threads.

    A control step of ``nstep`` substeps is one C call that also leaves
    positions, velocities and sensors current at the new state
    (``mjSTAGE_VEL``), which the next step reuses at no cost.
    """

    xp = np
    device = "cpu"
    dtype = np.float64

    def __init__(self, model: mujoco.MjModel, num_envs: int, threads: int = 2, velocities: bool = True,
                 randomized: bool = False) -> None:
        self.model = model
        self.num_envs = int(num_envs)
        self.sim = mjbatch.Batch(model, self.num_envs, nthread=threads, persistent=True)
        s = self.sim
        self.qpos, self.qvel, self.ctrl = s.bind("qpos"), s.bind("qvel"), s.bind("ctrl")
        self.xpos = s.bind("xpos")
        self.xquat = s.bind("xquat")
        self.cvel = s.bind("cvel") if velocities else None
        self.subtree_com = s.bind("subtree_com") if velocities else None
        self.sensordata = s.bind("sensordata")
        self.actuator_force = s.bind("actuator_force")
        self.warn_count = np.zeros((self.num_envs, len(_BAD_WARNINGS)), dtype=np.int64)
        self._fields = {k: s.expand(k) for k in DR_FIELDS} if randomized else {}

    def _call(self, fn) -> None:
        try:
            fn()
        except mjbatch.SimulationError as e:
            raise PhysicsError(f"MuJoCo error in environments {list(e.ids)[:8]}: {e}", e.ids) from None

    def step(self, nstep: int, finish: bool = True) -> None:
        self._call(lambda: self.sim.step(nstep=nstep, stage=_VEL if finish else _NONE))

    def forward(self, ids: Any = None, rebaseline: bool = False) -> None:
        self._call(lambda: self.sim.forward(ids, stage=_VEL))
        if rebaseline:
            self.warn_count[ids] = self.sim.warning[ids][:, _BAD_WARNINGS, 1]

    def reset(self, ids: Any) -> None:
        self.sim.reset(ids, stage=_NONE)

    def model_field(self, name: str) -> np.ndarray:
        if name not in self._fields:
            raise KeyError(f"model field {name} is not per-env (randomized=False or not in DR_FIELDS)")
        return self._fields[name]

    def set_const(self, ids: Any = None) -> None:
        self._call(lambda: self.sim.set_const(ids))

    def check(self, total_steps: int) -> None:
        qpos, qvel = self.qpos, self.qvel
        counts = self.sim.warning[:, _BAD_WARNINGS, 1].astype(np.int64)
        bad = (counts > self.warn_count).any(axis=1)
        bad |= ~np.isfinite(qpos).all(axis=1) | ~np.isfinite(qvel).all(axis=1)
        self.warn_count = counts
        if bad.any():
            ids = np.flatnonzero(bad)
            names = [w for w, i in zip(_WARNING_NAMES, _BAD_WARNINGS) if (self.sim.warning[ids, i, 1] > 0).any()]
            raise PhysicsError(
                f"physics diverged in {len(ids)} environment(s) {ids[:8].tolist()} at env step {total_steps}"
                f" (MuJoCo warnings: {', '.join(names) or 'none'}; non-finite state: "
                f"{bool((~np.isfinite(qpos[ids])).any() or (~np.isfinite(qvel[ids])).any())})", ids)

    def get_state(self) -> np.ndarray:
        return self.sim.state.copy()

    def set_state(self, state: Any) -> None:
        self.sim.state[:] = state
        if self._fields:
            self.set_const()
        self.forward()

"""Physics backends of the locomotion environment: batched MuJoCo state behind one small interface.

:class:`trainer.env.LocomotionEnv` holds every observation, reward,
termination, reset, RSI and domain-randomization rule once, written against
the Python array API; a backend only owns the simulations:

* ``mujoco`` (:class:`MujocoBatchPhysics`, the default): MuJoCo C in one
  persistent :class:`mujoco.batch.Batch`; its arrays are numpy views
  (float64, host), so the environment logic runs on numpy.
* ``warp`` (:class:`trainer.physics_warp.WarpPhysics`): MuJoCo Warp on a
  Warp device (``cuda`` or ``cpu``); its arrays are zero-copy torch views of
  the Warp arrays (float32, on the device), so the environment logic runs on
  torch tensors there.

The state arrays (``qpos``, ``qvel``, ``ctrl``, ``xpos``, ``cvel``,
``subtree_com``, ``sensordata``, ``actuator_force``) are live views: writing
``qpos``/``qvel``/``ctrl`` changes the simulation, and after :meth:`step` or
:meth:`forward` they describe the current state (positions, velocities,
position-stage sensors such as the contact sensors; ``actuator_force`` is the
force of the last substep).
"""

from __future__ import annotations

from typing import Any, Protocol, Sequence

import mujoco
import numpy as np
from mujoco import batch as mjbatch

_VEL = int(mujoco.mjtStage.mjSTAGE_VEL.value)
_NONE = int(mujoco.mjtStage.mjSTAGE_NONE.value)
_BAD_WARNINGS = (
    int(mujoco.mjtWarning.mjWARN_BADQPOS), int(mujoco.mjtWarning.mjWARN_BADQVEL),
    int(mujoco.mjtWarning.mjWARN_BADQACC), int(mujoco.mjtWarning.mjWARN_BADCTRL),
)
_WARNING_NAMES = ("BADQPOS", "BADQVEL", "BADQACC", "BADCTRL")

BACKENDS = ("mujoco", "warp")

# Model fields that domain randomization draws per simulation (all backends support these).
DR_FIELDS = ("body_mass", "body_inertia", "geom_friction", "dof_frictionloss", "dof_armature")


class PhysicsError(RuntimeError):
    """A simulation went non-finite or MuJoCo reported a bad state. ``ids``: the environments."""

    def __init__(self, message: str, ids: Sequence[int] = ()):
        super().__init__(message)
        self.ids = list(int(i) for i in ids)


class Physics(Protocol):
    """What the environment needs from a batch of ``num_envs`` simulations of one model."""

    model: mujoco.MjModel  # the host model (sizes, addresses, nominal parameters)
    num_envs: int
    xp: Any  # array namespace of the state arrays (numpy, or array_api_compat.torch)
    device: Any  # the arrays' device ("cpu" for numpy)
    dtype: Any  # the arrays' float dtype
    qpos: Any
    qvel: Any
    ctrl: Any
    xpos: Any
    cvel: Any
    subtree_com: Any
    sensordata: Any
    actuator_force: Any

    def step(self, nstep: int, finish: bool = True) -> None:
        """``nstep`` physics steps with the current ``ctrl``; ``finish``: make derived fields current after."""

    def forward(self, ids: Any = None, rebaseline: bool = False) -> None:
        """Recompute derived fields of envs ``ids`` (all if None) from their qpos/qvel."""

    def reset(self, ids: Any) -> None:
        """Clear the simulation state of envs ``ids`` (warm starts, time, warnings) before new qpos/qvel."""

    def model_field(self, name: str) -> Any:
        """A per-env writable array ``(num_envs, ...)`` of model field ``name`` (one of :data:`DR_FIELDS`)."""

    def set_const(self, ids: Any = None) -> None:
        """Recompute derived model constants after :meth:`model_field` writes."""

    def check(self, total_steps: int) -> None:
        """Raise :class:`PhysicsError` if some env diverged (non-finite state, MuJoCo bad-state warnings)."""

    def get_state(self) -> Any:
        """The full simulation state (for checkpoints)."""

    def set_state(self, state: Any) -> None:
        """Restore :meth:`get_state`; derived fields are recomputed."""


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


def make_physics(backend: str, model: mujoco.MjModel, num_envs: int, *, threads: int = 2, device: str = "cpu",
                 velocities: bool = True, randomized: bool = False) -> Physics:
    """The physics backend ``backend`` (:data:`BACKENDS`) for ``num_envs`` copies of ``model``.

    ``device`` is the Warp device of the ``warp`` backend (``cuda``, ``cuda:N``
    or ``cpu``); the ``mujoco`` backend always runs on the host.
    ``velocities``: keep ``cvel``/``subtree_com`` (foot velocity features);
    ``randomized``: make :data:`DR_FIELDS` per-env.
    """
    if backend == "mujoco":
        return MujocoBatchPhysics(model, num_envs, threads, velocities, randomized)
    if backend == "warp":
        from trainer.physics_warp import WarpPhysics

        return WarpPhysics(model, num_envs, device=device, randomized=randomized)
    raise ValueError(f"unknown physics backend {backend!r} (choose from {', '.join(BACKENDS)})")

"""What the environment needs from a physics backend: the :class:`Physics` interface, its error and the
model fields domain randomization may draw per simulation."""

from __future__ import annotations

from typing import Any, Protocol, Sequence

import mujoco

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

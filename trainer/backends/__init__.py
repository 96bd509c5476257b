"""Physics backends of the locomotion environment: batched MuJoCo state behind one small interface.

:class:`trainer.env.LocomotionEnv` holds every observation, reward,
termination, reset, RSI and domain-randomization rule once, written against
the Python array API; a backend only owns the simulations:

* ``mujoco`` (:class:`trainer.backends.mujoco_c.MujocoBatchPhysics`, the default): MuJoCo C in one
  persistent :class:`mujoco.batch.Batch`; its arrays are numpy views
  (float64, host), so the environment logic runs on numpy.
* ``warp`` (:class:`trainer.backends.warp.WarpPhysics`): MuJoCo Warp on a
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

import mujoco

from trainer.backends.base import BACKENDS, DR_FIELDS, Physics, PhysicsError  # noqa: F401


def make_physics(backend: str, model: mujoco.MjModel, num_envs: int, *, threads: int = 2, device: str = "cpu",
                 velocities: bool = True, randomized: bool = False) -> Physics:
    """The physics backend ``backend`` (:data:`BACKENDS`) for ``num_envs`` copies of ``model``.

    ``device`` is the Warp device of the ``warp`` backend (``cuda``, ``cuda:N``
    or ``cpu``); the ``mujoco`` backend always runs on the host.
    ``velocities``: keep ``cvel``/``subtree_com`` (foot velocity features);
    ``randomized``: make :data:`DR_FIELDS` per-env.
    """
    if backend == "mujoco":
        from trainer.backends.mujoco_c import MujocoBatchPhysics

        return MujocoBatchPhysics(model, num_envs, threads, velocities, randomized)
    if backend == "warp":
        from trainer.backends.warp import WarpPhysics

        return WarpPhysics(model, num_envs, device=device, randomized=randomized)
    raise ValueError(f"unknown physics backend {backend!r} (choose from {', '.join(BACKENDS)})")

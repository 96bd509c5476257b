"""MuJoCo Warp physics backend (``--backend warp``): the same model, batched on a Warp device.

The optional extra ``pip install -e '.[warp]'`` installs ``mujoco-warp`` and
``warp-lang``. Every state array is a zero-copy torch view of the Warp array
(:func:`warp.to_torch`, float32, on the device), so the environment logic
(:mod:`trainer.env`) reads and writes the simulation with torch, without host
copies. Warp's kernels run on torch's current CUDA stream.

Stepping mirrors the MuJoCo-C backend exactly: a physics step is
``step2`` (actuation, acceleration, constraint solve, integration, with the
current ``ctrl``) followed by ``step1`` (positions, collisions, velocities and
position/velocity sensors at the new state), so after every call the derived
fields are current and the next step continues from them, as
``mujoco.batch`` does with ``mjSTAGE_VEL``. On CUDA the substeps of a control
step are captured once as a CUDA graph and replayed.

Per-env model parameters for domain randomization are Warp's batched model
fields (:func:`mujoco_warp.put_model` ``batch_sizes``); ``set_const`` is
:func:`mujoco_warp.set_const` (all worlds). Kernels compile on first use
(about 40 s on a CPU for the first model, cached in ``~/.cache/warp``).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import torch

from trainer.backends.base import DR_FIELDS, PhysicsError

try:
    import mujoco_warp as mjw
    import warp as wp
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise ImportError(f"the warp backend needs the 'warp' extra (pip install -e '.[warp]'): {e}") from None

_STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time")


def warp_device(device: str) -> str:
    """Warp device name of a torch-style device string (``cuda`` -> ``cuda:0``); checks it exists."""
    name = "cuda:0" if device == "cuda" else device
    if name.startswith("cuda") and not wp.is_cuda_available():
        raise RuntimeError(f"--backend warp --device {device}: Warp finds no CUDA device (use --device cpu)")
    if name != "cpu" and not name.startswith("cuda"):
        raise RuntimeError(f"--backend warp: unknown device {device!r} (cpu, cuda or cuda:N)")
    return name


class WarpPhysics:
    """``num_envs`` worlds of ``model`` in one :class:`mujoco_warp.Data` on ``device``.

    Args:
        model: the host model (as built by :func:`trainer.env.build_model`).
        num_envs: worlds.
        device: ``cpu``, ``cuda`` or ``cuda:N``.
        randomized: make :data:`trainer.backends.DR_FIELDS` per-world.
        nconmax, njmax: contact and constraint capacity per world (default: twice Warp's estimate,
            at least 64 / 256); an overflow is a :class:`PhysicsError`.
    """

    xp: Any
    dtype = torch.float32

    def __init__(self, model: mujoco.MjModel, num_envs: int, device: str = "cpu", randomized: bool = False,
                 nconmax: int | None = None, njmax: int | None = None) -> None:
        import array_api_compat.torch as xp_torch

        wp.config.quiet = True
        wp.init()
        self.model = model
        self.num_envs = n = int(num_envs)
        self.wp_device = warp_device(device)
        self.device = torch.device("cpu" if self.wp_device == "cpu" else self.wp_device)
        self.xp = xp_torch
        self._stream = None
        if self.device.type == "cuda":
            self._stream = wp.stream_from_torch(torch.cuda.current_stream(self.device))
        with self._scope():
            self.m = mjw.put_model(model, batch_sizes={k: n for k in DR_FIELDS} if randomized else None)
            d0 = mujoco.MjData(model)
            mujoco.mj_forward(model, d0)
            ncon = nconmax if nconmax is not None else max(64, 2 * d0.ncon)
            nj = njmax if njmax is not None else max(256, 2 * d0.nefc + 4 * ncon)
            self.d = mjw.make_data(model, nworld=n, nconmax=ncon, njmax=nj)
        d = self.d
        self.qpos, self.qvel, self.ctrl = wp.to_torch(d.qpos), wp.to_torch(d.qvel), wp.to_torch(d.ctrl)
        self.xpos = wp.to_torch(d.xpos)
        self.xquat = wp.to_torch(d.xquat)
        self.cvel = wp.to_torch(d.cvel)
        self.subtree_com = wp.to_torch(d.subtree_com)
        self.sensordata = wp.to_torch(d.sensordata)
        self.actuator_force = wp.to_torch(d.actuator_force)
        self.warn_count = np.zeros((n, 0), dtype=np.int64)  # MuJoCo Warp has no per-world warnings
        self._overflow = wp.to_torch(d.overflow)
        self._fields = {k: wp.to_torch(getattr(self.m, k)) for k in DR_FIELDS} if randomized else {}
        self._reset_mask = torch.zeros(n, dtype=torch.bool, device=self.device)
        self._graphs: dict[int, Any] = {}
        self._warm: set[int] = set()
        self.forward()

    def _scope(self):
        if self._stream is not None:
            return wp.ScopedStream(self._stream)
        return wp.ScopedDevice(self.wp_device)

    def _substeps(self, nstep: int) -> None:
        for _ in range(nstep):
            mjw.step2(self.m, self.d)
            mjw.step1(self.m, self.d)

    def step(self, nstep: int, finish: bool = True) -> None:
        """``nstep`` physics steps; derived fields are always left current (``finish`` costs nothing extra)."""
        with self._scope():
            if self.device.type != "cuda":
                self._substeps(nstep)
                return
            graph = self._graphs.get(nstep)
            if graph is None and nstep in self._warm:
                with wp.ScopedCapture(device=self.wp_device, stream=self._stream) as cap:
                    self._substeps(nstep)
                graph = self._graphs[nstep] = cap.graph
            if graph is None:
                self._warm.add(nstep)  # the first call compiles and loads the kernels outside a capture
                self._substeps(nstep)
            else:
                wp.capture_launch(graph, stream=self._stream)

    def forward(self, ids: Any = None, rebaseline: bool = False) -> None:
        """Recompute positions, collisions, velocities and sensors of every world (others are unchanged)."""
        with self._scope():
            mjw.step1(self.m, self.d)

    def reset(self, ids: Any) -> None:
        self._reset_mask.zero_()
        self._reset_mask[ids] = True
        with self._scope():
            mjw.reset_data(self.m, self.d, reset=wp.from_torch(self._reset_mask))

    def model_field(self, name: str) -> torch.Tensor:
        if name not in self._fields:
            raise KeyError(f"model field {name} is not per-world (randomized=False or not in DR_FIELDS)")
        return self._fields[name]

    def set_const(self, ids: Any = None) -> None:
        with self._scope():
            mjw.set_const(self.m, self.d)

    def check(self, total_steps: int) -> None:
        finite = torch.isfinite(self.qpos).all(1) & torch.isfinite(self.qvel).all(1)
        bad = ~finite | (self._overflow != 0)
        if bool(bad.any()):
            ids = torch.nonzero(bad).flatten().cpu().numpy()
            over = bool((self._overflow[bad] != 0).any())
            raise PhysicsError(
                f"physics diverged in {len(ids)} environment(s) {ids[:8].tolist()} at env step {total_steps}"
                f" (MuJoCo Warp: non-finite state {bool((~finite).any())}, contact/constraint buffer overflow "
                f"{over})", ids)

    def get_state(self) -> dict[str, torch.Tensor]:
        return {k: wp.to_torch(getattr(self.d, k)).clone() for k in _STATE_FIELDS}

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        for k in _STATE_FIELDS:
            wp.to_torch(getattr(self.d, k))[...] = torch.as_tensor(state[k], device=self.device)
        if self._fields:
            self.set_const()
        self.forward()

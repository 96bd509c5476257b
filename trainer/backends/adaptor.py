"""The one conversion layer between a physics backend's arrays and the rest of the trainer.

The environment's logic runs in the backend's namespace (numpy float64 on the host for ``mujoco``, torch
float32 on the device for ``warp``); the trainer sees float32 torch tensors on its device, tools see host
numpy copies. :class:`ArrayAdaptor` does every crossing, so no other module converts arrays itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


class ArrayAdaptor:
    """Conversions for one backend (``physics``: its ``xp``, ``device``, ``dtype``) and one output ``device``."""

    def __init__(self, physics: Any, device: torch.device) -> None:
        self.xp, self.physics_device, self.dtype = physics.xp, physics.device, physics.dtype
        self.device = torch.device(device)
        self.numpy = self.xp is np

    def asarray(self, a: Any, dtype: Any = None) -> Any:
        """A host array as a backend array (itself on the mujoco backend; float arrays in the backend's float
        dtype on the others)."""
        if self.numpy:
            return a if dtype is None else np.asarray(a, dtype=dtype)
        a = np.asarray(a)
        if dtype is None:
            dtype = self.dtype if np.issubdtype(a.dtype, np.floating) else None
        return self.xp.asarray(a, dtype=dtype, device=self.physics_device)

    def like(self, a: Any, dtype: Any = None) -> Any:
        """A host or device array as a backend array; ``dtype=float``: the backend's float dtype."""
        if self.numpy:
            return np.asarray(a, dtype=dtype)
        t = torch.as_tensor(a, device=self.physics_device)
        return t.to(self.dtype) if dtype is float else t

    @staticmethod
    def host(a: Any) -> np.ndarray:
        """A backend array as a host numpy copy (episode statistics, logs, tools)."""
        return a.copy() if isinstance(a, np.ndarray) else a.detach().cpu().numpy()

    def torch(self, x: Any) -> torch.Tensor:
        """A float32 tensor on ``device`` (numpy: one host copy; a device tensor of the warp backend: as is)."""
        if isinstance(x, np.ndarray):
            return self._dev(torch.from_numpy(x.astype(np.float32)))
        return x.to(self.device, torch.float32)

    def tensor(self, x: Any, copy: bool = False) -> torch.Tensor:
        """A backend array as a tensor on ``device``, dtype kept."""
        if isinstance(x, np.ndarray):
            return self._dev(torch.from_numpy(x.copy() if copy else x))
        return (x.clone() if copy else x).to(self.device)

    def actions(self, actions: torch.Tensor | np.ndarray) -> Any:
        """Policy actions as a backend array: float64 numpy (mujoco) or float32 on the physics device (warp)."""
        if self.numpy:
            if isinstance(actions, torch.Tensor):
                return actions.detach().to("cpu", torch.float64).numpy()
            return np.asarray(actions, dtype=np.float64)
        return torch.as_tensor(actions).detach().to(self.physics_device, self.dtype)

    def _dev(self, t: torch.Tensor) -> torch.Tensor:
        return t if self.device.type == "cpu" else t.to(self.device)

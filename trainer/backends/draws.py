"""Random draws on a torch device with the part of numpy's ``Generator`` API the environment uses.

The MuJoCo-C backend draws with a :class:`numpy.random.Generator` on the host;
the MuJoCo Warp backend with :class:`TorchDraws`, so its draws stay on the
device. Both are seeded from one integer; the streams differ, so the two
backends agree on everything but the random numbers themselves.
"""

from __future__ import annotations

from typing import Any

import torch


class TorchDraws:
    """``random``, ``uniform``, ``integers`` as tensors on ``device``; ``bit_generator.state`` checkpoints it."""

    def __init__(self, seed: int, device: torch.device, dtype: torch.dtype = torch.float32) -> None:
        self.device = torch.device(device)
        self.dtype = dtype
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(int(seed))

    @staticmethod
    def _shape(size: int | tuple[int, ...]) -> tuple[int, ...]:
        return (int(size),) if not isinstance(size, tuple) else tuple(int(s) for s in size)

    def random(self, size: int | tuple[int, ...]) -> torch.Tensor:
        """U[0, 1) of shape ``size``."""
        return torch.rand(self._shape(size), generator=self.generator, device=self.device, dtype=self.dtype)

    def uniform(self, low: float, high: float, size: int | tuple[int, ...]) -> torch.Tensor:
        """U[low, high) of shape ``size``."""
        return low + (high - low) * self.random(size)

    def integers(self, low: int, high: int, size: int) -> torch.Tensor:
        """Integers in [low, high) of shape ``(size,)``."""
        return torch.randint(int(low), int(high), (int(size),), generator=self.generator, device=self.device)

    def choice(self, a: Any) -> Any:
        """One element of the host sequence ``a``, uniformly."""
        return a[int(self.integers(0, len(a), 1)[0])]

    @property
    def bit_generator(self) -> "TorchDraws":
        return self

    @property
    def state(self) -> torch.Tensor:
        return self.generator.get_state()

    @state.setter
    def state(self, value: torch.Tensor) -> None:
        self.generator.set_state(value)

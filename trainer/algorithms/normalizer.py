"""Running mean / variance of a stream of observations, used to normalise inputs.

The statistics are merged batch by batch with the parallel form of Welford's
algorithm (Chan et al.), so a stream of batches gives the same mean and
(population) variance as one pass over all samples, without storing them.

One instance normalises the policy observation, one the value observation, and
one the discriminator input; the discriminator's is shared by reference and
policy samples so that both are mapped by the same affine transform.
"""

from __future__ import annotations

import torch
from torch import nn


class RunningMeanStd(nn.Module):
    """Per-feature running mean and variance with ``normalize`` = clip((x - mean) / sqrt(var + eps)).

    The statistics are kept as float64 buffers (so they move with ``.to(device)``
    and are part of ``state_dict``); ``normalize`` returns the input's dtype.

    Args:
        shape: feature shape (an int for flat vectors).
        eps: added to the variance under the square root; keeps constant
            features finite (they map to 0).
        clip: normalised values are clamped to ``[-clip, clip]``; ``None`` disables.
        device: where the buffers live.
    """

    def __init__(
        self,
        shape: int | tuple[int, ...],
        eps: float = 1e-8,
        clip: float | None = 10.0,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.shape: tuple[int, ...] = (shape,) if isinstance(shape, int) else tuple(shape)
        self.eps = float(eps)
        self.clip = None if clip is None else float(clip)
        self.register_buffer("mean", torch.zeros(self.shape, dtype=torch.float64, device=device))
        self.register_buffer("var", torch.ones(self.shape, dtype=torch.float64, device=device))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64, device=device))

    @property
    def std(self) -> torch.Tensor:
        """sqrt(var + eps), float64."""
        return torch.sqrt(self.var + self.eps)

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge a batch ``x`` of shape ``(..., *shape)`` into the statistics."""
        self.merge_moments(*self.batch_moments(x))

    @torch.no_grad()
    def batch_moments(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int]:
        """``(mean, population variance, count)`` of a batch ``x`` of shape ``(..., *shape)``, float64.

        An empty batch gives zeros and count 0.
        """
        x = x.detach().reshape(-1, *self.shape).to(dtype=torch.float64, device=self.mean.device)
        n = x.shape[0]
        if n == 0:
            return torch.zeros_like(self.mean), torch.zeros_like(self.var), 0
        return x.mean(dim=0), x.var(dim=0, unbiased=False), n

    @torch.no_grad()
    def merge_moments(self, batch_mean: torch.Tensor, batch_var: torch.Tensor, n: int) -> None:
        """Merge a batch given by its moments (:meth:`batch_moments`) into the statistics."""
        if n == 0:
            return
        total = self.count + n
        delta = batch_mean - self.mean
        # Sum of squared deviations of both parts plus the between-group term.
        m2 = self.var * self.count + batch_var * n + delta.square() * self.count * n / total
        self.mean.add_(delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """(x - mean) / sqrt(var + eps), clamped to [-clip, clip]; differentiable in ``x``."""
        mean = self.mean.to(x.dtype)
        std = self.std.to(x.dtype)
        y = (x - mean) / std
        if self.clip is not None:
            y = y.clamp(-self.clip, self.clip)
        return y

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`normalize` (never updates the statistics)."""
        return self.normalize(x)

    def extra_repr(self) -> str:
        return f"shape={self.shape}, eps={self.eps}, clip={self.clip}"

"""Data-parallel training with ``torch.distributed``: one process per GPU (or CPU worker).

Started by ``torchrun``, which sets ``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK``
(and the rendezvous ``MASTER_ADDR`` / ``MASTER_PORT``)::

    torchrun --nproc_per_node 4 -m trainer.cli fit DATA.h5 --robot g1 --device cuda --out runs/g1

Every process (rank) runs its own environments (``env.num_envs`` each) with its
own random streams and the same networks. They stay the same because every
rank applies the same update:

* initial parameters and buffers are broadcast from rank 0
  (:func:`broadcast_module`);
* gradients of the actor-critic and of the discriminator are averaged over the
  ranks before clipping and the optimiser step (:func:`all_reduce_gradients`),
  so the step is the one of the mean loss over all ranks' samples;
* running normaliser statistics are merged from every rank's batch moments, in
  rank order, so every rank holds the same mean/variance/count
  (:func:`update_normalizer`: equal to one process updating with the ranks'
  batches one after the other);
* the PPO KL that drives the adaptive learning rate is averaged
  (:func:`all_reduce_mean`), so all ranks keep the same learning rate;
  advantages are normalised with the mean and standard deviation of all ranks'
  rollouts (:func:`mean_std`).

This module keeps no state of its own: :func:`init` returns a
:class:`DistContext` that the trainer passes to PPO, the AMP trainer and the
loop; torch.distributed's process group is the only global. With one process
(no ``torchrun``, or ``--nproc_per_node 1``) the context has ``world_size = 1``,
no process group exists and every helper returns its input unchanged, so a
single-process run performs exactly the operations it did without this module.
"""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np
import torch
import torch.distributed as dist

from motionkit.errors import ConfigError
from trainer.algorithms.normalizer import RunningMeanStd

# rank r draws its random numbers from seed + SEED_STRIDE * r (and the fixed offsets the trainer adds to
# that base for its separate streams), so no two ranks share a stream; rank 0 keeps the single-process seeds
SEED_STRIDE = 1000


@dataclass(frozen=True)
class DistContext:
    """Where this process stands in a data-parallel job.

    Attributes:
        rank: global rank (0 .. world_size - 1); rank 0 writes logs and checkpoints.
        world_size: number of processes; 1 means no process group.
        local_rank: rank on this node (selects the GPU: ``cuda:local_rank``).
        device: the torch device of this process.
        backend: ``"nccl"`` (CUDA) or ``"gloo"`` (CPU); ``None`` with one process.
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    backend: str | None = None

    @property
    def enabled(self) -> bool:
        """True when there is more than one process (collectives are needed)."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """True on rank 0, the process that writes logs, TensorBoard, checkpoints and the console."""
        return self.rank == 0


def _active(ctx: DistContext | None) -> bool:
    return ctx is not None and ctx.enabled


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    if value is None or value == "":
        return default
    try:
        return int(value)
    except ValueError:
        raise ConfigError(f"environment variable {name}={value!r} is not an integer") from None


def init(device: str | torch.device = "cpu", timeout_s: float = 1800.0) -> DistContext:
    """Detect a ``torchrun`` environment and join its process group.

    Without ``WORLD_SIZE`` (or with ``WORLD_SIZE=1``) this is a single-process
    run: no process group, ``DistContext(device=device)``. Otherwise the
    backend is ``nccl`` for a CUDA ``device`` (this process uses
    ``cuda:LOCAL_RANK``) and ``gloo`` for the CPU. ``timeout_s`` bounds how long
    a collective waits for a rank that has stopped.
    """
    device = torch.device(device)
    world_size = _env_int("WORLD_SIZE", 1)
    if world_size <= 1:
        return DistContext(device=device)
    rank, local_rank = _env_int("RANK", 0), _env_int("LOCAL_RANK", 0)
    if not 0 <= rank < world_size:
        raise ConfigError(f"RANK={rank} is outside WORLD_SIZE={world_size}")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("--device cuda: this torch build has no CUDA device")
        if local_rank >= torch.cuda.device_count():
            raise ConfigError(f"LOCAL_RANK={local_rank} but this node has {torch.cuda.device_count()} CUDA "
                              "device(s); start at most that many processes per node")
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
        backend = "nccl"
    elif device.type == "cpu":
        backend = "gloo"
    else:
        raise ConfigError(f"data-parallel training supports cpu and cuda devices, not {device.type}")
    if not dist.is_initialized():
        kwargs: dict[str, Any] = {"device_id": device} if backend == "nccl" else {}
        dist.init_process_group(backend, rank=rank, world_size=world_size,
                                timeout=datetime.timedelta(seconds=timeout_s), **kwargs)
    return DistContext(rank=rank, world_size=world_size, local_rank=local_rank, device=device, backend=backend)


def shutdown(ctx: DistContext | None) -> None:
    """Leave the process group (if this context joined one)."""
    if _active(ctx) and dist.is_initialized():
        dist.destroy_process_group()


def rank_seed(seed: int, rank: int) -> int:
    """The base seed of ``rank``: ``seed + SEED_STRIDE * rank`` (rank 0: ``seed``)."""
    return int(seed) + SEED_STRIDE * int(rank)


def resume_seed(seed: int, rank: int, iteration: int) -> int:
    """A base seed for a rank > 0 that resumes at ``iteration`` (its streams are not in the checkpoint)."""
    return int(np.random.SeedSequence([int(seed), int(rank), int(iteration)]).generate_state(1)[0])


# --------------------------------------------------------------------------- collectives


@torch.no_grad()
def broadcast_module(module: torch.nn.Module, ctx: DistContext | None, src: int = 0) -> None:
    """Overwrite every parameter and buffer of ``module`` with rank ``src``'s values."""
    if not _active(ctx):
        return
    for tensor in [*module.parameters(), *module.buffers()]:
        dist.broadcast(tensor.data, src)


def broadcast_object(obj: Any, ctx: DistContext | None, src: int = 0) -> Any:
    """Rank ``src``'s picklable ``obj`` on every rank."""
    if not _active(ctx):
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src)
    return box[0]


@torch.no_grad()
def all_reduce_gradients(parameters: Iterable[torch.nn.Parameter], ctx: DistContext | None) -> None:
    """Replace every parameter's ``.grad`` by its mean over the ranks (one flat all-reduce).

    Parameters without a gradient are skipped; every rank must have gradients
    for the same parameters (the same model and loss terms), as in the trainer.
    """
    if not _active(ctx):
        return
    grads = [p.grad for p in parameters if p.grad is not None]
    if not grads:
        return
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    flat /= ctx.world_size
    offset = 0
    for g in grads:
        n = g.numel()
        g.copy_(flat[offset:offset + n].view_as(g))
        offset += n


@torch.no_grad()
def all_reduce_mean(x: torch.Tensor, ctx: DistContext | None) -> torch.Tensor:
    """The mean of ``x`` over the ranks (a new tensor); ``x`` itself with one process."""
    if not _active(ctx):
        return x
    y = x.detach().clone()
    dist.all_reduce(y, op=dist.ReduceOp.SUM)
    return y / ctx.world_size


@torch.no_grad()
def mean_std(x: torch.Tensor, ctx: DistContext | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and (unbiased) standard deviation of all elements of ``x`` over all ranks.

    Two passes (sum, then sum of squared deviations from the global mean), in
    float64 for the sums. With one process: ``(x.mean(), x.std())``.
    """
    if not _active(ctx):
        return x.mean(), x.std()
    s = torch.stack([x.sum(dtype=torch.float64), torch.tensor(float(x.numel()), dtype=torch.float64,
                                                              device=x.device)])
    dist.all_reduce(s, op=dist.ReduceOp.SUM)
    total, n = s[0], s[1]
    mean = total / n
    sq = (x.double() - mean).square().sum().reshape(1)
    dist.all_reduce(sq, op=dist.ReduceOp.SUM)
    std = torch.sqrt(sq[0] / (n - 1.0))
    return mean.to(x.dtype), std.to(x.dtype)


@torch.no_grad()
def update_normalizer(normalizer: RunningMeanStd, x: torch.Tensor, ctx: DistContext | None) -> None:
    """Merge every rank's batch ``x`` into ``normalizer``; afterwards all ranks hold the same statistics.

    The ranks' batch moments (count, mean, population variance; float64) are
    all-gathered and merged in rank order, which gives exactly what one process
    computes when it updates with the ranks' batches one after the other. With
    one process: ``normalizer.update(x)``.
    """
    if not _active(ctx):
        normalizer.update(x)
        return
    mean, var, n = normalizer.batch_moments(x)
    local = torch.cat([torch.tensor([float(n)], dtype=torch.float64, device=mean.device),
                       mean.reshape(-1), var.reshape(-1)])
    gathered = [torch.empty_like(local) for _ in range(ctx.world_size)]
    dist.all_gather(gathered, local)
    d = mean.numel()
    for row in gathered:
        count = int(row[0].item())
        normalizer.merge_moments(row[1:1 + d].view(normalizer.shape), row[1 + d:].view(normalizer.shape), count)


def reduce_scalars(means: dict[str, float], sums: dict[str, float], ctx: DistContext | None
                   ) -> tuple[dict[str, float], dict[str, float]]:
    """``means`` averaged and ``sums`` summed over the ranks, in one all-reduce (float64).

    A NaN on any rank makes that mean NaN everywhere (so every rank sees a
    non-finite loss at the same iteration). With one process: the inputs.
    """
    if not _active(ctx):
        return means, sums
    keys_m, keys_s = list(means), list(sums)
    t = torch.tensor([float(means[k]) for k in keys_m] + [float(sums[k]) for k in keys_s],
                     dtype=torch.float64, device=ctx.device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    values = t.tolist()
    reduced_means = {k: values[i] / ctx.world_size for i, k in enumerate(keys_m)}
    reduced_sums = {k: values[len(keys_m) + i] for i, k in enumerate(keys_s)}
    return reduced_means, reduced_sums


def any_rank(flag: bool, ctx: DistContext | None) -> bool:
    """True on every rank when ``flag`` is true on at least one (for collective decisions such as stopping)."""
    if not _active(ctx):
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=ctx.device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)

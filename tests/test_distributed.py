"""Data-parallel training (trainer.algorithms.distributed) on the CPU: 2 processes, gloo backend.

* the collectives against their single-process definitions (gradient mean,
  normaliser merge, advantage mean/std, scalar reduction, broadcast);
* a 2-rank Trainer run (torch.multiprocessing): identical networks, normalisers
  and learning rate on both ranks, different environments, only rank 0 writes;
* ``torchrun -m trainer.cli fit`` with 2 processes, then ``--resume``.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from trainer import checkpoint
from trainer.config import resolve
from trainer.synthetic import synthetic_dataset

torch.set_num_threads(1)

WORLD = 2
TINY_SET = [
    "ppo.num_steps_per_env=8", "policy.actor_hidden=[32]", "policy.critic_hidden=[32]", "amp.hidden=[32]",
    "train.disc_batch_size=64", "train.disc_updates=2", "env.rsi_prob=0.5", "env.threads=1",
    "amp.replay_capacity=1000", "env.num_envs=4", "train.torch_threads=1",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _join(rank: int, port: int):
    """Join a 2-rank gloo group through the torchrun environment variables (what torchrun sets)."""
    from trainer.algorithms import distributed

    torch.set_num_threads(1)
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(WORLD), RANK=str(rank),
                      LOCAL_RANK=str(rank))
    return distributed.init("cpu", timeout_s=60)


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("dist")
    synthetic_dataset("bhl", d / "bhl.h5", features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    return d


# --------------------------------------------------------------------------- collectives


def _tiny_net() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.ELU(), torch.nn.Linear(7, 2))


def _batch(rank: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(100 + rank)
    return torch.randn(16 + 8 * rank, 5, generator=g), torch.randn(16 + 8 * rank, 2, generator=g)


def _grads(net: torch.nn.Module, rank: int) -> list[torch.Tensor]:
    x, y = _batch(rank)
    net.zero_grad()
    (net(x) - y).square().mean().backward()
    return [p.grad.clone() for p in net.parameters()]


def _collectives_worker(rank: int, port: int, out: str) -> None:
    from trainer.algorithms import distributed
    from trainer.algorithms.normalizer import RunningMeanStd

    ctx = _join(rank, port)
    try:
        net = _tiny_net()
        if rank == 1:  # broadcast_module must undo this
            with torch.no_grad():
                net[0].weight.add_(1.0)
        distributed.broadcast_module(net, ctx)
        _grads(net, rank)
        distributed.all_reduce_gradients(net.parameters(), ctx)
        x, _ = _batch(rank)
        norm = RunningMeanStd(5)
        distributed.update_normalizer(norm, x, ctx)
        distributed.update_normalizer(norm, x[:3] * 2.0, ctx)
        mean, std = distributed.mean_std(x, ctx)
        means, sums = distributed.reduce_scalars({"a": float(rank), "nan": float("nan") if rank else 0.0},
                                                 {"n": 10.0 * (rank + 1)}, ctx)
        torch.save({"params": [p.detach() for p in net.parameters()], "grads": [p.grad for p in net.parameters()],
                    "norm": norm.state_dict(), "mean": mean, "std": std, "means": means, "sums": sums,
                    "any": (distributed.any_rank(rank == 1, ctx), distributed.any_rank(False, ctx))},
                   f"{out}/rank{rank}.pt")
    finally:
        distributed.shutdown(ctx)


def test_collectives_equal_their_single_process_definitions(tmp_path):
    from trainer.algorithms.normalizer import RunningMeanStd

    mp.spawn(_collectives_worker, args=(_free_port(), str(tmp_path)), nprocs=WORLD, join=True)
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt") for r in range(WORLD))
    # every rank ends with the same parameters (rank 0's), gradients, statistics
    for a, b in zip(r0["params"] + r0["grads"], r1["params"] + r1["grads"]):
        assert torch.equal(a, b)
    assert all(torch.equal(r0["norm"][k], r1["norm"][k]) for k in r0["norm"])
    # the gradient of 2 processes is the mean of the two single-process gradients on the same batches
    net = _tiny_net()
    g0, g1 = _grads(net, 0), _grads(net, 1)
    for p, a, b, g in zip(r0["params"], g0, g1, r0["grads"]):
        assert torch.equal(g, (a + b) / 2)
    assert torch.equal(r0["params"][0], _tiny_net()[0].weight)
    # the merged normaliser is one process's normaliser updated with the ranks' batches in rank order
    x0, x1 = _batch(0)[0], _batch(1)[0]
    ref = RunningMeanStd(5)
    for x in (x0, x1, x0[:3] * 2.0, x1[:3] * 2.0):
        ref.update(x)
    assert all(torch.equal(ref.state_dict()[k], r0["norm"][k]) for k in r0["norm"])
    # advantage normalisation statistics of all ranks' samples
    both = torch.cat([x0, x1])
    for r in (r0, r1):
        torch.testing.assert_close(r["mean"], both.mean(), rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(r["std"], both.std(), rtol=1e-6, atol=1e-6)
        assert r["means"]["a"] == 0.5 and r["sums"]["n"] == 30.0 and r["means"]["nan"] != r["means"]["nan"]
        assert r["any"] == (True, False)


# --------------------------------------------------------------------------- Trainer, 2 ranks


def _trainer_worker(rank: int, port: int, dataset: str, run: str, out: str) -> None:
    from trainer.algorithms import distributed
    from trainer.fit import Trainer

    ctx = _join(rank, port)
    try:
        cfg = resolve("small_cpu", "bhl", [*TINY_SET, "train.iterations=3", "train.checkpoint_every=2"])
        tr = Trainer(cfg, dataset, "bhl", Path(run) / f"rank{rank}", parallel=ctx)
        initial = {k: v.clone() for k, v in tr.actor_critic.state_dict().items()}
        stats = tr.run()
        torch.save({
            "initial": initial,
            "actor_critic": tr.actor_critic.state_dict(),
            "discriminator": tr.amp.discriminator.state_dict(),
            "amp_normalizer": tr.amp.normalizer.state_dict(),
            "lr": tr.ppo.learning_rate,
            "obs": tr.obs,
            "values": [s.values for s in stats],
            "last_checkpoint": tr.last_checkpoint,
        }, f"{out}/rank{rank}.pt")
    finally:
        distributed.shutdown(ctx)


def test_two_rank_training_keeps_ranks_identical_and_only_rank0_writes(data, tmp_path):
    run = tmp_path / "run"
    mp.spawn(_trainer_worker, args=(_free_port(), str(data / "bhl.h5"), str(run), str(tmp_path)),
             nprocs=WORLD, join=True)
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=False) for r in range(WORLD))
    # parameters and every normaliser statistic (policy obs, value obs in the actor-critic; AMP features)
    for key in ("actor_critic", "discriminator", "amp_normalizer"):
        assert r0[key].keys() == r1[key].keys()
        for k in r0[key]:
            assert torch.equal(r0[key][k], r1[key][k]), (key, k)
    assert r0["actor_critic"]["obs_normalizer.count"] == WORLD * 3 * 8 * 4  # both ranks' samples, 3 iterations
    assert r0["lr"] == r1["lr"]
    # training moved the parameters; the ranks ran different environments
    assert not torch.equal(r0["initial"]["actor.0.weight"], r0["actor_critic"]["actor.0.weight"])
    assert not torch.equal(r0["obs"], r1["obs"])
    # logged statistics are the same reduced values on every rank
    assert r0["values"] == r1["values"] or all(
        all(a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]) for k in a) for a, b in zip(r0["values"], r1["values"]))
    # rank 0 wrote log, config and checkpoints; rank 1 wrote nothing
    assert sorted(p.name for p in (run / "rank0").iterdir()) >= ["checkpoints", "config.toml", "latest.pt", "log.jsonl"]
    assert not (run / "rank1").exists()
    log = [json.loads(x) for x in (run / "rank0" / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in log] == [0, 1, 2] and log[-1]["samples"] == 3 * 8 * 4 * WORLD
    ck = checkpoint.load(run / "rank0")
    assert ck["iteration"] == 3 and ck["world_size"] == WORLD
    for k, v in ck["ppo"]["actor_critic"].items():
        assert torch.equal(v, r1["actor_critic"][k])
    assert r0["last_checkpoint"] == r1["last_checkpoint"] == run / "rank0" / "checkpoints" / "ckpt_0000003.pt"


# --------------------------------------------------------------------------- torchrun + CLI


def _torchrun(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(WORLD), "--master_port",
           str(_free_port()), "-m", "trainer.cli", "fit", *args]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_torchrun_fit_and_resume(data, tmp_path):
    out = tmp_path / "run"
    sets = [x for s in TINY_SET for x in ("--set", s)]
    base = [str(data / "bhl.h5"), "--robot", "bhl", "--out", str(out)]
    p = _torchrun([*base, "--config", "small_cpu", *sets, "--iterations", "2"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "data-parallel: 2 processes (gloo), 8 envs in all" in p.stdout
    assert p.stdout.count("it     1") == 1 and p.stdout.count("trainer fit") == 1  # rank 0 prints alone
    p = _torchrun([*base, "--resume", "--iterations", "3"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.count("resuming") == 1 and "it     2" in p.stdout
    log = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in log] == [0, 1, 2]
    ck = checkpoint.load(out)
    assert ck["iteration"] == 3 and ck["world_size"] == WORLD

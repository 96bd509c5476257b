"""Environment throughput of the physics backends with a policy in the loop.

``python -m benchmarks.bench_backends [--robot g1] [--backend mujoco warp] [--device cpu] [--envs 1 64 1024 4096]
[--policy small|big] [--seconds 3] [--json FILE]``

Env steps per second (environments x control steps / wall time) of
``LocomotionEnv.step`` plus one actor forward pass per step (a (256, 256) or
the paper's (1024, 1024, 512) ELU MLP, float32, on the env's device, no
gradients), after two warm-up steps (Warp compiles its kernels in the first;
that time is reported separately as ``first_step_s``). Actions are the
policy's mean; episodes end and reset as in training. Results of this machine
are in ``benchmarks/results/backends.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass

import torch

from trainer.config import EnvConfig
from trainer.env import LocomotionEnv

POLICIES = {"small": (256, 256), "big": (1024, 1024, 512)}


@dataclass
class Result:
    robot: str
    backend: str
    device: str
    envs: int
    policy: str
    steps: int
    seconds: float
    env_steps_per_s: float
    first_step_s: float
    build_s: float


def _mlp(n_in: int, n_out: int, hidden: tuple[int, ...], device: torch.device) -> torch.nn.Module:
    layers: list[torch.nn.Module] = []
    for h in hidden:
        layers += [torch.nn.Linear(n_in, h), torch.nn.ELU()]
        n_in = h
    layers.append(torch.nn.Linear(n_in, n_out))
    return torch.nn.Sequential(*layers).to(device)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure(robot: str, backend: str, device: str, envs: int, policy: str = "small", seconds: float = 3.0,
            max_steps: int = 200, threads: int = 2) -> Result:
    """One throughput figure (see the module docstring)."""
    t0 = time.perf_counter()
    env = LocomotionEnv(robot, EnvConfig(rsi_prob=0.0, threads=threads), envs, backend=backend, device=device)
    dev = env.device
    actor = _mlp(env.obs_dim, env.num_actions, POLICIES[policy], dev)
    obs, _ = env.reset()
    build = time.perf_counter() - t0
    t1 = time.perf_counter()
    with torch.inference_mode():
        for _ in range(2):
            obs = env.step(actor(obs))[0]
        _sync(dev)
        first = time.perf_counter() - t1
        steps, t2 = 0, time.perf_counter()
        while steps < max_steps and (time.perf_counter() - t2 < seconds or steps < 3):
            obs = env.step(actor(obs))[0]
            steps += 1
        _sync(dev)
        dt = time.perf_counter() - t2
    return Result(robot, backend, str(dev), envs, policy, steps, round(dt, 3), round(envs * steps / dt, 1),
                  round(first, 2), round(build, 2))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robot", nargs="+", default=["g1"])
    p.add_argument("--backend", nargs="+", default=["mujoco"], choices=["mujoco", "warp"])
    p.add_argument("--device", default="cpu", help="torch / Warp device of the warp backend (cpu, cuda)")
    p.add_argument("--envs", nargs="+", type=int, default=[1, 64, 1024, 4096])
    p.add_argument("--policy", default="small", choices=sorted(POLICIES))
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--max-steps", type=int, default=200)
    p.add_argument("--json", default=None, help="append results as JSON lines to this file")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    print("| robot | backend | device | envs | policy | env steps/s | steps timed | first 2 steps (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for robot in a.robot:
        for backend in a.backend:
            for n in a.envs:
                r = measure(robot, backend, "cpu" if backend == "mujoco" else a.device, n, a.policy, a.seconds,
                            a.max_steps)
                print(f"| {r.robot} | {r.backend} | {r.device} | {r.envs} | {r.policy} | {r.env_steps_per_s:.0f} "
                      f"| {r.steps} | {r.first_step_s} |", flush=True)
                if a.json:
                    with open(a.json, "a") as f:
                        f.write(json.dumps(asdict(r)) + "\n")


if __name__ == "__main__":
    main()

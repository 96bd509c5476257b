"""Environment throughput with the policy in the loop vs raw physics of the same model.

    .venv/bin/python -m benchmarks.bench_env [--robots bhl,g1,digit,cassie] [--envs 64] [--threads 2]
                                             [--rounds 5] [--seconds 1.0]

Per robot, all on the env's own compiled model (robot.toml PD servos, contact
sensors, timestep and substeps), N envs, T threads, control steps per second
(one control step of one env = ``substeps`` physics steps):

raw physics (no Python per env, no observations)
    ``batch``    mujoco.batch.Batch (persistent), ``step(nstep=substeps)``
    ``rollout``  mujoco.rollout.Rollout(nthread=T), state chained call to call
    ``pool``     ThreadPoolExecutor(T) over N MjData, ``mj_step(m, d, substeps)``
environment (observations, rewards, terminations, resets, AMP windows)
    ``env``      LocomotionEnv, one batch on T threads; the policy runs between steps
policies (actor inference, ``ActorCritic.act_inference``): none, small (256, 256),
    big (1024, 1024, 512) in float32, and big in bfloat16 (a bf16 copy of the actor).

The machine is noisy (2 vCPUs, other jobs): every configuration runs for
``seconds`` in each of ``rounds`` interleaved rounds and the median counts.
The ratio of a configuration is the median over rounds of its rate divided by
the raw ``batch`` rate measured just before it (paired, so slow load drift
cancels); ``rollout`` and ``pool`` are paired with ``batch`` the same way.
Results: stdout (markdown) and benchmarks/results/env.md.
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from mujoco import batch as mjbatch  # noqa: E402
from mujoco import rollout as mjrollout  # noqa: E402

from motionkit.robot import RobotSpec  # noqa: E402
from trainer.config import EnvConfig  # noqa: E402
from trainer.env import LocomotionEnv, build_model  # noqa: E402
from trainer.algorithms.networks import ActorCritic, ActorCriticConfig  # noqa: E402

POLICIES = {"none": None, "small": (256, 256), "big": (1024, 1024, 512), "big-bf16": (1024, 1024, 512)}


class Raw:
    """Raw physics runners on the env's model, ctrl = nominal targets + small noise each step."""

    def __init__(self, robot: RobotSpec, n: int, threads: int):
        self.m, _ = build_model(robot)
        m = self.m
        self.n, self.sub = n, robot.substeps
        self.q0 = robot.nominal_qpos(m)
        jids = [m.actuator_trnid[a, 0] for a in range(m.nu)]
        self.ctrl0 = self.q0[[m.jnt_qposadr[j] for j in jids]]
        self.rng = np.random.default_rng(0)
        # batch
        self.b = mjbatch.Batch(m, n, nthread=threads, persistent=True)
        self.bq, self.bv, self.bc = self.b.bind("qpos"), self.b.bind("qvel"), self.b.bind("ctrl")
        # pool
        self.datas = [mujoco.MjData(m) for _ in range(n)]
        self.pool = ThreadPoolExecutor(threads)
        self.chunks = np.array_split(np.arange(n), threads)
        # rollout
        self.ro = mjrollout.Rollout(nthread=threads)
        self.ro_datas = [mujoco.MjData(m) for _ in range(threads)]
        self.spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        d = mujoco.MjData(m)
        d.qpos[:] = self.q0
        mujoco.mj_forward(m, d)
        st = np.empty(mujoco.mj_stateSize(m, self.spec))
        mujoco.mj_getState(m, d, st, self.spec)
        self.state0 = np.tile(st, (n, 1))
        self.reset()

    def reset(self) -> None:
        self.bq[:] = self.q0
        self.bv[:] = 0
        self.b.forward()
        for d in self.datas:
            d.qpos[:] = self.q0
            d.qvel[:] = 0
            mujoco.mj_forward(self.m, d)
        self.ro_state = self.state0.copy()

    def ctrl(self) -> np.ndarray:
        return np.broadcast_to(self.ctrl0, (self.n, self.m.nu))

    def step_batch(self) -> None:
        self.bc[:] = self.ctrl()
        self.b.step(nstep=self.sub)

    def step_pool(self) -> None:
        c = self.ctrl()
        m, sub, datas = self.m, self.sub, self.datas

        def work(idx):
            for i in idx:
                datas[i].ctrl[:] = c[i]
                mujoco.mj_step(m, datas[i], sub)

        list(self.pool.map(work, self.chunks))

    def step_rollout(self) -> None:
        c = np.repeat(self.ctrl()[:, None], self.sub, axis=1)
        state, _ = self.ro.rollout(self.m, self.ro_datas, self.ro_state, c, nstep=self.sub)
        self.ro_state = state[:, -1].copy()


def make_policy(env, hidden, bf16: bool):
    if hidden is None:
        return None
    ac = ActorCritic(env.obs_dim, env.value_obs_dim, env.num_actions,
                     ActorCriticConfig(actor_hidden=hidden, critic_hidden=(8,)))
    ac.eval()
    if bf16:
        actor = copy.deepcopy(ac.actor).to(torch.bfloat16)
        norm = ac.obs_normalizer

        def act(obs):
            return actor(norm(obs).to(torch.bfloat16)).float()

        return act
    return ac.act_inference


def runner_env(env, policy):
    obs, _ = env.reset()
    state = {"obs": obs}
    zeros = torch.zeros(env.num_envs, env.num_actions)

    def step():
        with torch.inference_mode():
            a = zeros if policy is None else policy(state["obs"])
        state["obs"] = env.step(a)[0]

    return step


def measure(step, seconds: float, n: int) -> float:
    for _ in range(3):
        step()
    count, t0 = 0, time.perf_counter()
    while True:
        step()
        count += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return count * n / dt


def bench_robot(name: str, n: int, threads: int, rounds: int, seconds: float, log) -> dict:
    robot = RobotSpec.load(name)
    raw = Raw(robot, n, threads)
    cfg = EnvConfig(num_envs=n, threads=threads, rsi_prob=0.0)
    env1 = LocomotionEnv(robot, cfg)
    runners: dict[str, callable] = {"raw batch": raw.step_batch, "raw rollout": raw.step_rollout,
                                    "raw pool": raw.step_pool}
    for pname, hidden in POLICIES.items():
        bf16 = pname.endswith("bf16")
        runners[f"env {pname}"] = runner_env(env1, make_policy(env1, hidden, bf16))
    results: dict[str, list[float]] = {k: [] for k in runners}
    ratios: dict[str, list[float]] = {k: [] for k in runners if not k.startswith("raw")}
    for r in range(rounds):
        # raw batch is measured right before every other configuration: each ratio is a pair taken
        # within ~2 x seconds, which cancels most of the machine's slow load drift
        for k, fn in runners.items():
            if k == "raw batch":
                continue
            raw.reset()
            base = measure(raw.step_batch, seconds, n)
            results["raw batch"].append(base)
            if k.startswith("raw"):
                raw.reset()
            val = measure(fn, seconds, n)
            results[k].append(val)
            if k in ratios:
                ratios[k].append(val / base)
        log(f"  {name} round {r + 1}/{rounds}: " + ", ".join(f"{k} {v[-1]:.0f}" for k, v in results.items()))
    med = {k: statistics.median(v) for k, v in results.items()}
    rat = {k: statistics.median(v) for k, v in ratios.items()}
    return {"robot": name, "timestep": robot.timestep, "substeps": robot.substeps, "median": med,
            "obs_dim": env1.obs_dim, "ratio": rat}


def table(rows: list[dict], n: int, threads: int) -> str:
    out = [f"Control steps/s (one env, one 30 Hz step = substeps physics steps), {n} envs, {threads} threads, "
           "median of interleaved rounds. (Ratio) = median over rounds of the configuration / raw batch physics of the "
           "same model measured right before it.", "",
           "| robot | dt x substeps | raw batch | raw rollout | raw pool | env (no policy) | env + small | env + big "
           "| env + big bf16 |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        m, rat = r["median"], r["ratio"]

        def c(k: str) -> str:
            return f"{m[k]:.0f} ({rat[k]:.2f})"

        out.append(f"| {r['robot']} | {r['timestep'] * 1e3:.3g} ms x {r['substeps']} | {m['raw batch']:.0f} | "
                   f"{m['raw rollout']:.0f} | {m['raw pool']:.0f} | " + " | ".join(
                       c(f"env {p}") for p in POLICIES) + " |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="bhl,g1,digit,cassie")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seconds", type=float, default=1.0)
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "env.md"))
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = [bench_robot(r, a.envs, a.threads, a.rounds, a.seconds, print) for r in a.robots.split(",")]
    text = table(rows, a.envs, a.threads)
    print(text)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text("# Environment throughput (benchmarks/bench_env.py)\n\n" + text + "\n")


if __name__ == "__main__":
    main()

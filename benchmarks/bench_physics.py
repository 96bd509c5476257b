"""Cost of one physics step of a robot's training model on one core, by MuJoCo stage.

``python -m benchmarks.bench_physics [--robot bhl] [--steps 6000]``

Builds the environment's model (``trainer.env.model.build_model``: robot.toml PD servos, contact sensors,
timestep), starts from its first keyframe, and steps one MjData for ``--steps`` physics steps with new
random PD targets (nominal + N(0, 0.3) rad) every ``substeps`` steps, resetting when the root falls below
0.3 m. Prints the wall time per step (Python loop included), MuJoCo's own timers per stage, the mean
contact count and solver iterations, then the same with the solver limited to 4 iterations / 8 line-search
steps (a lever that keeps the physics). Run it with nothing else on the machine, pinned to one core
(``taskset -c 1``). Results: benchmarks/results/fit.md, session 8.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from motionkit.robot import RobotSpec  # noqa: E402
from trainer.env.model import build_model  # noqa: E402

STAGES = ("STEP", "FORWARD", "POSITION", "POS_KINEMATICS", "POS_INERTIA", "POS_COLLISION", "POS_MAKE",
          "VELOCITY", "ACTUATION", "CONSTRAINT", "ADVANCE")


def measure(model: mujoco.MjModel, substeps: int, steps: int, seed: int = 0) -> dict[str, float]:
    """Step one MjData ``steps`` times under random PD targets; wall us a step, MuJoCo's stage timers (us a
    call), mean contacts and solver iterations a step."""
    d = mujoco.MjData(model)
    reset = (lambda: mujoco.mj_resetDataKeyframe(model, d, 0)) if model.nkey else (lambda: mujoco.mj_resetData(model, d))
    reset()
    mujoco.mj_forward(model, d)
    nominal = d.ctrl.copy() if model.nkey == 0 else model.key_ctrl[0].copy()
    rng = np.random.default_rng(seed)
    contacts = iterations = 0
    t0 = time.perf_counter()
    for i in range(steps):
        if i % substeps == 0:
            d.ctrl[:] = nominal + 0.3 * rng.standard_normal(model.nu)
        mujoco.mj_step(model, d)
        contacts += d.ncon
        iterations += int(d.solver_niter[0])
        if d.qpos[2] < 0.3:
            reset()
    wall = (time.perf_counter() - t0) / steps * 1e6
    timers = {}
    for name in STAGES:
        t = d.timer[int(getattr(mujoco.mjtTimer, f"mjTIMER_{name}"))]
        if t.number:
            timers[name] = t.duration / t.number * 1e6
    return {"wall_us": wall, "contacts": contacts / steps, "solver_iterations": iterations / steps, **timers}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="bhl")
    ap.add_argument("--steps", type=int, default=6000)
    a = ap.parse_args(argv)
    spec = RobotSpec.load(a.robot)
    model, _ = build_model(spec)
    rows = [("as built", measure(model, int(spec.substeps), a.steps))]
    model.opt.iterations, model.opt.ls_iterations = 4, 8
    rows.append(("solver 4 / line search 8", measure(model, int(spec.substeps), a.steps)))
    print(f"{a.robot}: {spec.substeps} substeps of {spec.timestep * 1e3:.3g} ms, integrator "
          f"{mujoco.mjtIntegrator(model.opt.integrator).name}")
    for label, r in rows:
        stages = ", ".join(f"{k.lower()} {v:.2f}" for k, v in r.items() if k.isupper())
        print(f"- {label}: {r['wall_us']:.1f} us a step (Python loop included), {r['contacts']:.1f} contacts, "
              f"{r['solver_iterations']:.2f} solver iterations; MuJoCo timers [us]: {stages}")


if __name__ == "__main__":
    main()

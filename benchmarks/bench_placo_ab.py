"""placo solver A/B: another version of motionkit/retarget/placo_solver.py against this tree's, in one process.

    git show <commit>:motionkit/retarget/placo_solver.py > /tmp/placo_old.py
    .venv/bin/python -m benchmarks.bench_placo_ab /tmp/placo_old.py [--robot g1] [--rounds 8] [--refine]

Both solvers retarget the three clips of :mod:`benchmarks.bench_solvers` (first pass, ``solve(targets)``),
round by round, the order of the two alternating, pinned to one core. Per version:

* CPU time per frame (``time.process_time``; min and median over the rounds): the figure to compare on a
  loaded machine, where wall times mostly measure the scheduler;
* frames/s solve: frames / the sum over the clips of each clip's best wall time, as bench_solvers'
  column of that name;
* the largest joint difference between the two versions' outputs (first pass; with ``--refine`` also
  after the pipeline's second pass, :func:`motionkit.retarget.pipeline.refine`).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from benchmarks.bench_solvers import CLIPS  # noqa: E402
from motionkit.paths import raw_mocap_dir  # noqa: E402
from motionkit.retarget import placo_solver  # noqa: E402
from motionkit.retarget.pipeline import load_keypoints, refine  # noqa: E402
from motionkit.retarget.solver_common import SOLVERS  # noqa: E402
from motionkit.retarget.targets import RobotGeometry, build_targets, prepare_human  # noqa: E402
from motionkit.robot import RobotSpec  # noqa: E402


def load_baseline(path: Path):
    """The solver class of another placo_solver.py (its ``@register`` is undone: "placo" stays this tree's)."""
    spec = importlib.util.spec_from_file_location("placo_solver_baseline", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    SOLVERS["placo"] = placo_solver.PlacoSolver
    return module.PlacoSolver


def run(baseline: Path, robot: str, rounds: int, with_refine: bool) -> None:
    """Time both versions round by round and print the figures and the output differences."""
    spec = RobotSpec.load(robot)
    geom = RobotGeometry.measure(spec)
    clips = []
    for rel in CLIPS:
        kp, _ = load_keypoints(raw_mocap_dir() / rel, None)
        clips.append(build_targets(prepare_human(kp), spec, geom, spec.control_rate))
    frames = sum(c.num_frames for c in clips)
    solvers = {"baseline": load_baseline(baseline)(spec), "this tree": placo_solver.PlacoSolver(spec)}
    cpu = {k: [] for k in solvers}
    best = {k: [np.inf] * len(clips) for k in solvers}
    out: dict[str, list[np.ndarray]] = {}
    for r in range(rounds):
        for k in (list(solvers) if r % 2 == 0 else list(solvers)[::-1]):
            c0, qs = time.process_time(), []
            for i, targets in enumerate(clips):
                w0 = time.perf_counter()
                qs.append(solvers[k].solve(targets).qpos)
                best[k][i] = min(best[k][i], time.perf_counter() - w0)
            cpu[k].append(1e6 * (time.process_time() - c0) / frames)
            out[k] = qs
    for k in solvers:
        v = np.array(cpu[k])
        print(f"{k:10s} CPU us/frame min {v.min():6.1f} median {np.median(v):6.1f} | "
              f"frames/s solve (wall, best per clip) {frames / sum(best[k]):6.0f}")
    print(f"CPU time ratio (median) {np.median(cpu['baseline']) / np.median(cpu['this tree']):.2f}")
    for rel, a, b in zip(CLIPS, out["baseline"], out["this tree"]):
        print(f"{rel}: first pass max |dq| {np.abs(a - b).max():.1e}")
    if with_refine:
        for rel, targets in zip(CLIPS, clips):
            q = [refine(spec, s, targets, s.solve(targets)).qpos for s in solvers.values()]
            print(f"{rel}: after refine max |dq| {np.abs(q[0] - q[1]).max():.1e}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("baseline", type=Path, help="another version of motionkit/retarget/placo_solver.py")
    ap.add_argument("--robot", default="g1")
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--refine", action="store_true", help="also compare the outputs after the second pass")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    run(args.baseline, args.robot, args.rounds, args.refine)


if __name__ == "__main__":
    main()

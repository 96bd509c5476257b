"""Retargeting speed: output frames per second on one core, per robot and solver.

    .venv/bin/python -m benchmarks.bench_retarget [--robots g1,bhl,cassie] [--solvers mink] [--repeats 3]

Each clip is retargeted ``repeats`` times in this process (single thread); the
best time counts (the machine is noisy). Frames per second = output frames
(30 Hz) / wall time of both IK passes (solve + smoothing refine) and the
post-processing, exactly what `motionkit retarget` does; BVH parsing and target
building are reported separately. Results go to stdout as a markdown table and
to benchmarks/results/retarget.md.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from motionkit.paths import raw_mocap_dir  # noqa: E402
from motionkit.retarget.pipeline import finish_clip, load_keypoints, refine  # noqa: E402
from motionkit.retarget.solver import make_solver  # noqa: E402
from motionkit.retarget.targets import RobotGeometry, build_targets, prepare_human  # noqa: E402
from motionkit.robot import RobotSpec  # noqa: E402

CLIPS = ["sfu/0005_Walking001.bvh", "bandai/dataset-2_walk_normal_001.bvh", "bandai/dataset-2_run_normal_001.bvh"]


def bench(robot: str, solver: str, repeats: int) -> dict:
    spec = RobotSpec.load(robot)
    geom = RobotGeometry.measure(spec)
    frames = 0
    t_solve = 0.0
    t_prep = 0.0
    feet_err = []
    for rel in CLIPS:
        path = raw_mocap_dir() / rel
        t0 = time.perf_counter()
        kp, _ = load_keypoints(path, None)
        targets = build_targets(prepare_human(kp), spec, geom, spec.control_rate)
        t_prep += time.perf_counter() - t0
        best = np.inf
        for _ in range(repeats):
            backend = make_solver(solver, spec)
            t0 = time.perf_counter()
            res = refine(spec, backend, targets, backend.solve(targets))
            clip, _, _ = finish_clip(spec, res.qpos, targets, clip_name=path.stem, solver_settings=res.settings)
            best = min(best, time.perf_counter() - t0)
        frames += clip.num_frames
        t_solve += best
        feet = [clip.target_names.index(n) for n in ("left_foot", "right_foot")]
        feet_err.append(clip.ik_residual[:, feet].mean())
    return {"robot": robot, "solver": solver, "frames": frames, "frames_per_s": frames / t_solve,
            "prep_ms_per_clip": 1e3 * t_prep / len(CLIPS), "feet_err_mm": 1e3 * float(np.mean(feet_err))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", default="g1,bhl,cassie")
    ap.add_argument("--solvers", default="mink")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rows = [bench(r, s, args.repeats) for s in args.solvers.split(",") for r in args.robots.split(",")]
    lines = ["| robot | solver | output frames | frames/s (1 core) | mean foot error [mm] | load+targets [ms/clip] |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['robot']} | {r['solver']} | {r['frames']} | {r['frames_per_s']:.0f} | {r['feet_err_mm']:.1f} | "
                     f"{r['prep_ms_per_clip']:.1f} |")
    text = "\n".join(lines)
    print(text)
    out = Path(__file__).parent / "results" / "retarget.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(f"# Retargeting speed\n\nClips: {', '.join(CLIPS)}; 30 Hz output; "
                   f"best of {args.repeats}.\n\n{text}\n")


if __name__ == "__main__":
    main()

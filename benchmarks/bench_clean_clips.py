"""Issue 13 side by side: what must hold while the clips get clean, and the end-to-end cost.

    .venv/bin/python -m benchmarks.bench_clean_clips [--repeats 3] [--label after] [--out FILE]

Run it on two trees to compare them (``PYTHONPATH=/path/to/other/tree`` makes
that tree's ``motionkit`` the one imported; this file only uses APIs both have):

* per robot and solver (mink; placo with its self-collision constraint), the
  three benchmark clips of bench_retarget (SFU walk, Bandai walk, Bandai run)
  through :func:`motionkit.retarget.pipeline.retarget_clip`, exactly what
  `motionkit retarget` runs per clip: in-loop frames/s (output frames / the
  pipeline's timed section: both IK passes, any collision repair and the
  post-processing; best of ``repeats``), mean foot target error, worst foot
  penetration, worst closed-chain residual, joint-limit violations of the
  final clip;
* fixed cost of a process: wall time of ``motionkit retarget`` on the 68-frame
  SFU walk for G1 minus the in-loop time it reports, and the same for the
  batch of the 15 shipped clips for G1 with ``--workers 1`` (per clip, and the
  batch's frames/s against the in-loop frames/s).

The machine is shared: check ``uptime`` first and say so when it is loaded.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

CLIPS = ["sfu/0005_Walking001.bvh", "bandai/dataset-2_walk_normal_001.bvh", "bandai/dataset-2_run_normal_001.bvh"]


def quality(robot: str, solver: str, repeats: int) -> dict:
    from motionkit.paths import raw_mocap_dir
    from motionkit.retarget.pipeline import retarget_clip
    from motionkit.robot import RobotSpec

    spec = RobotSpec.load(robot)
    frames, seconds, feet, pen, cres, viol = 0, 0.0, [], 0.0, 0.0, 0
    lim = spec.joint_limits(spec.hinge_joints)
    for rel in CLIPS:
        best = np.inf
        for _ in range(repeats):
            clip, st = retarget_clip(raw_mocap_dir() / rel, spec, solver=solver)
            best = min(best, st.seconds)
        frames += clip.num_frames
        seconds += best
        k = [clip.target_names.index(n) for n in ("left_foot", "right_foot")]
        feet.append(float(clip.ik_residual[:, k].mean()))
        pen = max(pen, st.worst_penetration)
        cres = max(cres, st.worst_constraint)
        q = clip.joint_pos
        viol += int(((q < lim[:, 0] - 1e-9) | (q > lim[:, 1] + 1e-9)).sum())
    return {"robot": robot, "solver": solver, "frames": frames, "frames_per_s": frames / seconds,
            "foot_mm": 1e3 * float(np.mean(feet)), "pen_mm": 1e3 * pen, "cres": cres, "viol": viol}


def _run(cmd: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "COLUMNS": "200"})
    if p.returncode != 0:
        raise RuntimeError(p.stderr)
    return time.perf_counter() - t0, p.stdout


def fixed_cost() -> dict:
    from motionkit.paths import raw_mocap_dir

    exe = [sys.executable, "-m", "motionkit.cli", "retarget"]
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        wall, text = _run(exe + [str(raw_mocap_dir() / CLIPS[0]), "--robot", "g1", "--out", tmp, "--force"])
        m = re.search(r"(\d+) clips, (\d+) frames, (\d+) frames/s per worker", text)
        frames, rate = int(m.group(2)), float(m.group(3))  # throughput (frames/s), not a frame rate
        out["single_wall_s"], out["single_loop_s"] = wall, frames / rate
        wall, text = _run(exe + [str(raw_mocap_dir()), "--robot", "g1", "--out", tmp, "--force", "--workers", "1"])
        m = re.search(r"(\d+) clips, (\d+) frames, (\d+) frames/s per worker", text)
        n, frames, rate = int(m.group(1)), int(m.group(2)), float(m.group(3))
        out.update(batch_clips=n, batch_frames=frames, batch_wall_s=wall, batch_loop_s=frames / rate,
                   batch_loop_frames_per_s=rate, batch_frames_per_s=frames / wall)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", default="g1,bhl,cassie,digit")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--label", default="")
    ap.add_argument("--out", default=None, help="append the markdown here")
    args = ap.parse_args()
    import motionkit

    load = os.getloadavg()[0]
    rows = [quality(r, "mink", args.repeats) for r in args.robots.split(",")]
    rows.append(quality("g1", "placo", args.repeats))
    fc = fixed_cost()
    lines = [f"### {args.label or Path(motionkit.__file__).parent.parent} (load average {load:.1f} at the start)", "",
             "| robot | solver | frames | frames/s in loop | mean foot err [mm] | worst penetr. [mm] | "
             "worst constr. | limit violations |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['robot']} | {r['solver']} | {r['frames']} | {r['frames_per_s']:.0f} | {r['foot_mm']:.1f} | "
                     f"{r['pen_mm']:.1f} | {r['cres']:.1e} | {r['viol']} |")
    single_fixed = fc["single_wall_s"] - fc["single_loop_s"]
    per_clip = (fc["batch_wall_s"] - fc["batch_loop_s"] - single_fixed) / max(fc["batch_clips"] - 1, 1)
    lines += ["", f"- one process, G1, SFU walk ({CLIPS[0]}): {fc['single_wall_s']:.2f} s wall, "
                  f"{fc['single_loop_s']:.2f} s in loop: fixed cost {single_fixed:.2f} s",
              f"- batch, G1, {fc['batch_clips']} shipped clips, --workers 1: {fc['batch_wall_s']:.2f} s wall for "
              f"{fc['batch_frames']} frames = {fc['batch_frames_per_s']:.0f} frames/s end to end against "
              f"{fc['batch_loop_frames_per_s']:.0f} in loop ({100 * fc['batch_frames_per_s'] / fc['batch_loop_frames_per_s']:.0f} %); "
              f"per further clip {per_clip:.3f} s outside the loop", ""]
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "a") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()

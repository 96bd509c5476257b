"""Issue 13 side by side: what must hold while the clips get clean, and the end-to-end cost.

    .venv/bin/python -m benchmarks.bench_clean_clips [--repeats 3] [--label after] [--out FILE] [--startup-only]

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
* the end-to-end figures (issue 13 item 5), in CPU time (user+sys) and wall
  time, medians over ``repeats`` processes run under benchmarks/startup_probe.py
  (which splits a process's time into the pipeline's timed sections and the
  rest): the fixed cost of a ``motionkit retarget`` process on the 68-frame SFU
  walk for G1 (all it spends outside the timed section, interpreter start
  included; goal < 0.5 s), the cost per further clip of the batch of the 15
  shipped clips for G1 with ``--workers 1`` (goal < 0.1 s), and that batch's
  end-to-end frames/s against its in-loop frames/s (goal >= 60 %).
  ``--startup-only`` runs these alone.

The machine is shared: check ``uptime`` first and say so when it is loaded (the CPU figures move less
with the load than the wall ones). Byte-compile the tree first (``python -m compileall motionkit``) when
the environment sets PYTHONDONTWRITEBYTECODE: otherwise every process compiles motionkit from source.
"""

from __future__ import annotations

import argparse
import os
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


PROBE = Path(__file__).resolve().with_name("startup_probe.py")


def _probe(args: list[str]) -> dict:
    """One ``motionkit retarget`` process under benchmarks/startup_probe.py (its JSON: CPU and wall time in
    the pipeline's timed sections and outside them), with the ``motionkit`` this process imports."""
    import json

    import motionkit

    root = str(Path(motionkit.__file__).resolve().parent.parent)
    path = os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "COLUMNS": "200", "PYTHONPATH": path}
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        p = subprocess.Popen([sys.executable, str(PROBE), "--", "retarget", *args], stdout=out, stderr=err, env=env)
        _, status, usage = os.wait4(p.pid, 0)  # the child's own CPU time, its exit included
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        if p.returncode != 0:
            raise RuntimeError(err.read())
        res = json.loads(out.read().strip().splitlines()[-1])
    # the whole process as its parent sees it (start and exit included), not the probe's own totals
    res["cpu_total_s"], res["wall_total_s"] = usage.ru_utime + usage.ru_stime, wall
    for t in ("cpu", "wall"):
        res[f"{t}_outside_s"] = res[f"{t}_total_s"] - res[f"{t}_loop_s"]  # per process, before the median
    return res


def _median_run(args: list[str], repeats: int) -> dict:
    """Per figure, the median over ``repeats`` processes (and each figure's range, as ``<name>_range``)."""
    runs = [_probe(args) for _ in range(repeats)]
    out: dict = {}
    for k in runs[0]:
        v = [r[k] for r in runs]
        out[k] = float(np.median(v))
        out[k + "_range"] = (min(v), max(v))
    return out


def fixed_cost(repeats: int = 3) -> dict:
    """The goal's three end-to-end figures (issue 13 item 5), in CPU time (user+sys) and wall time: the fixed
    cost of one ``motionkit retarget`` process for G1 on the SFU walk (all it spends outside the pipeline's
    timed sections: start-up, imports, model loads, BVH parse and targets, writing, the table), the cost per
    further clip of the 15-clip batch with ``--workers 1`` outside those sections, and the batch's end-to-end
    frames/s against its in-loop frames/s. Medians over ``repeats`` processes each."""
    from motionkit.paths import raw_mocap_dir

    with tempfile.TemporaryDirectory() as tmp:
        single = _median_run([str(raw_mocap_dir() / CLIPS[0]), "--robot", "g1", "--out", tmp, "--force"], repeats)
        batch = _median_run([str(raw_mocap_dir()), "--robot", "g1", "--out", tmp, "--force", "--workers", "1"],
                            repeats)
    out = {"single": single, "batch": batch, "clips": int(batch["clips"]), "frames": int(batch["frames"])}
    for t in ("cpu", "wall"):
        fixed = single[f"{t}_outside_s"]
        out[f"{t}_fixed_s"] = fixed
        out[f"{t}_before_s"] = single[f"{t}_first_s"]
        out[f"{t}_per_clip_s"] = (batch[f"{t}_outside_s"] - fixed) / max(out["clips"] - 1, 1)
        out[f"{t}_batch_fps"] = out["frames"] / batch[f"{t}_total_s"]
        out[f"{t}_loop_fps"] = out["frames"] / batch[f"{t}_loop_s"]
    return out


def _fixed_cost_lines(fc: dict) -> list[str]:
    """The markdown lines of :func:`fixed_cost`'s figures, against the goal's (fixed < 0.5 s, per clip < 0.1 s,
    batch >= 60 % of in-loop)."""
    lines = []
    for t, what in (("cpu", "CPU (user+sys)"), ("wall", "wall")):
        rng = fc["single"][f"{t}_outside_s_range"]
        lines += [f"- {what}, one process, G1, SFU walk ({CLIPS[0]}): {fc['single'][f'{t}_total_s']:.2f} s, "
                  f"{fc['single'][f'{t}_loop_s']:.2f} s in loop: fixed cost {fc[f'{t}_fixed_s']:.2f} s "
                  f"({rng[0]:.2f}-{rng[1]:.2f}; goal < 0.5), of which {fc[f'{t}_before_s']:.2f} s before the "
                  "first solve",
                  f"- {what}, batch, G1, {fc['clips']} shipped clips, --workers 1: {fc['batch'][f'{t}_total_s']:.2f} s "
                  f"for {fc['frames']} frames = {fc[f'{t}_batch_fps']:.0f} frames/s end to end against "
                  f"{fc[f'{t}_loop_fps']:.0f} in loop ({100 * fc[f'{t}_batch_fps'] / fc[f'{t}_loop_fps']:.0f} %, goal "
                  f">= 60); per further clip {fc[f'{t}_per_clip_s']:.3f} s outside the loop (goal < 0.1)"]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", default="g1,bhl,cassie,digit")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--label", default="")
    ap.add_argument("--out", default=None, help="append the markdown here")
    ap.add_argument("--startup-only", action="store_true", help="only the end-to-end figures (no quality table)")
    args = ap.parse_args()
    import motionkit

    load = os.getloadavg()[0]
    lines = [f"### {args.label or Path(motionkit.__file__).parent.parent} (load average {load:.1f} at the start)", ""]
    if not args.startup_only:
        rows = [quality(r, "mink", args.repeats) for r in args.robots.split(",")]
        rows.append(quality("g1", "placo", args.repeats))
        lines += ["| robot | solver | frames | frames/s in loop | mean foot err [mm] | worst penetr. [mm] | "
                  "worst constr. | limit violations |", "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['robot']} | {r['solver']} | {r['frames']} | {r['frames_per_s']:.0f} | "
                         f"{r['foot_mm']:.1f} | {r['pen_mm']:.1f} | {r['cres']:.1e} | {r['viol']} |")
        lines.append("")
    lines += _fixed_cost_lines(fixed_cost(args.repeats)) + [""]
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "a") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()

"""IK solvers compared: speed on one core and quality, per robot.

    .venv/bin/python -m benchmarks.bench_solvers [--robots g1,bhl,cassie,digit]
        [--solvers mink,placo,pybullet] [--repeats 3]

For every robot and solver the three shipped clips (SFU walk, Bandai walk,
Bandai run) are retargeted at 30 Hz in this single process, pinned to one CPU.

* frames/s (solve): output frames / wall time of the solver's first pass, best
  of ``repeats`` (the machine is noisy). Model building (URDF export, placo and
  PyBullet loading) is not counted.
* frames/s (pipeline): the same for solve + the pipeline's second pass (when
  the pipeline has one and the solver supports it) + the common post-processing
  (``finish_clip``), i.e. what ``motionkit retarget`` does after parsing.
* Quality, on the final clips: mean and worst keypoint error of the foot and
  hand targets (hands are measured in the torso frame, as they are targeted),
  worst foot penetration below the floor, worst closed-chain residual, and the
  peak frame-to-frame joint speed. Joint-limit violations are counted on the
  solver's raw output (the pipeline clamps afterwards): joint-frames beyond a
  limit by more than 1e-6 rad, and the largest excess (PyBullet's solver clamps
  every step itself, so it shows none). Self-colliding frames: frames of the
  final clips where MuJoCo's collision detection finds two bodies of a pair in
  ``[ik] self_collision_pairs`` interpenetrating ("-": the robot lists none).

placo runs twice on robots with ``[ik] self_collision_pairs``: with the hard
self-collision constraint (the default) and without (``placo -coll``).
Results go to stdout and to benchmarks/results/solvers.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from motionkit.paths import raw_mocap_dir  # noqa: E402
from motionkit.retarget import pipeline  # noqa: E402
from motionkit.retarget.pipeline import finish_clip, load_keypoints  # noqa: E402
from motionkit.retarget.solver import make_solver  # noqa: E402
from motionkit.retarget.targets import RobotGeometry, build_targets, prepare_human  # noqa: E402
from motionkit.robot import RobotSpec  # noqa: E402

CLIPS = ["sfu/0005_Walking001.bvh", "bandai/dataset-2_walk_normal_001.bvh", "bandai/dataset-2_run_normal_001.bvh"]


def _variants(spec: RobotSpec, solvers: list[str]) -> list[tuple[str, str, dict]]:
    out = []
    for s in solvers:
        if s == "placo" and spec.ik is not None and spec.ik.self_collision_pairs:
            out.append(("placo", "placo", {}))
            out.append(("placo -coll", "placo", {"self_collision": False}))
        else:
            out.append((s, s, {}))
    return out


def _colliding_frames(spec: RobotSpec, qpos: np.ndarray) -> int | None:
    """Frames in which MuJoCo finds a penetrating contact between a configured
    ``[ik] self_collision_pairs`` pair (None for robots without pairs)."""
    import mujoco

    if spec.ik is None or not spec.ik.self_collision_pairs:
        return None
    m = spec.ik_model
    d = mujoco.MjData(m)
    pairs = {tuple(sorted(p)) for p in spec.ik.self_collision_pairs}
    n = 0
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        for i in range(d.ncon):
            c = d.contact[i]
            key = tuple(sorted((m.body(m.geom_bodyid[c.geom1]).name, m.body(m.geom_bodyid[c.geom2]).name)))
            if c.dist < 0 and key in pairs:
                n += 1
                break
    return n


def _second_pass(spec, backend, targets, first):
    refine = getattr(pipeline, "refine", None)
    return refine(spec, backend, targets, first) if refine is not None else first


def bench(robot: str, solvers: list[str], repeats: int) -> list[dict]:
    spec = RobotSpec.load(robot)
    geom = RobotGeometry.measure(spec)
    m = spec.ik_model
    hinge = spec.hinge_joints
    hidx = spec.qpos_indices(hinge, m)
    lim = spec.joint_limits(hinge)
    clips = []
    for rel in CLIPS:
        kp, _ = load_keypoints(raw_mocap_dir() / rel, None)
        clips.append((Path(rel).stem, build_targets(prepare_human(kp), spec, geom, spec.control_rate)))
    rows = []
    for label, solver, options in _variants(spec, solvers):
        backend = make_solver(solver, spec, **options)  # built once: loading is not timed
        frames, t_solve, t_pipe = 0, 0.0, 0.0
        feet_err, hand_err, feet_max, hand_max = [], [], 0.0, 0.0
        pen, cres, vpeak, nviol, maxviol, ncoll = 0.0, 0.0, 0.0, 0, 0.0, None
        for name, targets in clips:
            best_solve, best_pipe = np.inf, np.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                first = backend.solve(targets)
                t1 = time.perf_counter()
                result = _second_pass(spec, backend, targets, first)
                clip, p, c = finish_clip(spec, result.qpos, targets, clip_name=name, solver_settings=result.settings)
                t2 = time.perf_counter()
                best_solve, best_pipe = min(best_solve, t1 - t0), min(best_pipe, t2 - t0)
            frames += clip.num_frames
            t_solve += best_solve
            t_pipe += best_pipe
            feet = [clip.target_names.index(n) for n in ("left_foot", "right_foot")]
            hands = [clip.target_names.index(n) for n in ("left_hand", "right_hand") if n in clip.target_names]
            feet_err.append(clip.ik_residual[:, feet].ravel())
            feet_max = max(feet_max, float(clip.ik_residual[:, feet].max()))
            if hands:
                hand_err.append(clip.ik_residual[:, hands].ravel())
                hand_max = max(hand_max, float(clip.ik_residual[:, hands].max()))
            pen, cres = max(pen, p), max(cres, c)
            vpeak = max(vpeak, float(np.abs(np.diff(clip.joint_pos, axis=0)).max() * clip.fps))
            raw = first.qpos[:, hidx]
            excess = np.maximum(lim[:, 0] - raw, raw - lim[:, 1])
            nviol += int((excess > 1e-6).sum())
            nc = _colliding_frames(spec, clip.qpos)
            ncoll = None if nc is None else (ncoll or 0) + nc
            maxviol = max(maxviol, float(excess.max()))
        rows.append({
            "robot": robot, "solver": label, "frames": frames,
            "frames_per_s_solve": frames / t_solve, "frames_per_s_pipeline": frames / t_pipe,
            "feet_mean": 1e3 * float(np.concatenate(feet_err).mean()), "feet_max": 1e3 * feet_max,
            "hands_mean": 1e3 * float(np.concatenate(hand_err).mean()) if hand_err else None,
            "hands_max": 1e3 * hand_max if hand_err else None,
            "pen": 1e3 * pen, "viol": nviol, "maxviol": max(maxviol, 0.0), "cres": cres, "vpeak": vpeak, "coll": ncoll,
        })
        print(_row(rows[-1]), flush=True)
    return rows


HEADER = ("| robot | solver | frames | frames/s solve | frames/s pipeline | foot err mean / max [mm] | "
          "hand err mean / max [mm] | worst penetration [mm] | limit violations (raw) | "
          "worst constraint residual | peak joint speed [rad/s] | self-colliding frames |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|")


def _row(r: dict) -> str:
    hands = "-" if r["hands_mean"] is None else f"{r['hands_mean']:.1f} / {r['hands_max']:.1f}"
    viol = "0" if r["viol"] == 0 else f"{r['viol']} (max {r['maxviol']:.3f} rad)"
    return (f"| {r['robot']} | {r['solver']} | {r['frames']} | {r['frames_per_s_solve']:.0f} | {r['frames_per_s_pipeline']:.0f} | "
            f"{r['feet_mean']:.1f} / {r['feet_max']:.1f} | {hands} | {r['pen']:.1f} | {viol} | "
            f"{r['cres']:.1e} | {r['vpeak']:.1f} | {'-' if r['coll'] is None else r['coll']} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", default="g1,bhl,cassie,digit")
    ap.add_argument("--solvers", default="mink,placo,pybullet")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "solvers.md"))
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    print(HEADER)
    rows = []
    for robot in args.robots.split(","):
        rows += bench(robot, args.solvers.split(","), args.repeats)
    table = "\n".join([HEADER] + [_row(r) for r in rows])
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        "# IK solvers compared\n\n"
        f"Written by `python -m benchmarks.bench_solvers` on {platform.processor() or platform.machine()}, "
        f"one core, best of {args.repeats}. Clips: {', '.join(CLIPS)}; 30 Hz output. "
        "Columns: see the module docstring of benchmarks/bench_solvers.py. "
        "`placo -coll`: placo without its self-collision constraint.\n\n"
        f"{table}\n"
    )


if __name__ == "__main__":
    main()

"""``trainer eval`` and ``trainer export`` (wired into :mod:`trainer.cli`).

    trainer eval RUN_OR_CHECKPOINT [RUN_OR_CHECKPOINT ...] [--episodes N] [--dr] [--skills NAME ...]
                 [--dataset DATASET.h5] [--out DIR] [--seed S] [--steps N] [--pose-mode wrap|clamp]
                 [--pose-exclude-noise] [--force]
    trainer eval RUN_OR_CHECKPOINT --schedule FILE.toml [--dataset DATASET.h5] [--dr] [--seed S] [--out DIR]
                 [--rrd FILE] [--force]
    trainer export RUN_OR_CHECKPOINT --format onnx|torchscript [--dataset DATASET.h5] [--out FILE] [--force]

Errors are :class:`motionkit.errors.MotionkitError` (one line, exit status 2 from ``trainer.cli.main``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from motionkit.errors import MotionkitError


def add_eval_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    e = sub.add_parser("eval", help="paper metrics of trained checkpoints (pose error, energy, velocity RMSE, "
                                    "success rate, mode collapse)")
    e.add_argument("checkpoints", nargs="+", metavar="RUN_OR_CHECKPOINT",
                   help="checkpoint file(s) or run director(y/ies) (their latest.pt); several runs of one method "
                        "(e.g. seeds) give mean and std, several methods (Ours, NSCD, SS, EC, MT) a row each")
    e.add_argument("--episodes", type=int, default=10, help="episodes per skill and setting (default 10)")
    e.add_argument("--dr", action="store_true",
                   help="also evaluate with the config's domain randomization (Sim-DR, Table III)")
    e.add_argument("--skills", nargs="+", default=None, metavar="NAME",
                   help="skills to evaluate (default: every skill the policy was trained on)")
    e.add_argument("--dataset", default=None,
                   help="packed dataset with the reference motions (default: the one stored in the checkpoint); "
                        "with --schedule only needed by MT (motion tracking) policies")
    e.add_argument("--out", default=None,
                   help="output directory (default RUN/eval; required for several checkpoints)")
    e.add_argument("--seed", type=int, default=0, help="evaluation seed: target velocities, headings, DR draws")
    e.add_argument("--steps", type=int, default=None,
                   help="episode limit in control steps (default: the config's episode length, 600)")
    e.add_argument("--pose-mode", choices=["wrap", "clamp"], default="wrap",
                   help="reference index past the clip's end: wrap (periodic, default) or clamp")
    e.add_argument("--pose-exclude-noise", action="store_true",
                   help="leave the dataset's noise-substituted joints (G1 waist and wrists) out of the pose error")
    e.add_argument("--schedule", default=None, metavar="FILE",
                   help="instead of the metrics: run one episode following a (time, skill, target velocity) "
                        "schedule (TOML, see docs/eval.md) and plot gait, velocity and torques")
    e.add_argument("--onnx", default=None, metavar="MODEL",
                   help="with --schedule: take the actions from this ONNX export of the checkpoint (`trainer export`) "
                        "by onnxruntime instead of torch")
    e.add_argument("--rrd", default=None, metavar="FILE",
                   help="with --schedule: also write a rerun recording of the episode (robot, feet contacts, "
                        "base velocity vs target)")
    e.add_argument("--force", action="store_true", help="overwrite existing outputs")
    e.set_defaults(func=cmd_eval)
    return e


def cmd_eval(args: argparse.Namespace) -> int:
    from trainer.evaluation.summary import MetricSettings
    from trainer.evaluation.report import check_outputs, default_out_dir, render_markdown, write_outputs
    from trainer.evaluation.evaluate import evaluate
    if args.schedule is not None:
        return _cmd_schedule(args)
    if args.onnx is not None:
        raise MotionkitError("--onnx runs a --schedule episode with an exported model")
    if args.rrd is not None:
        raise MotionkitError("--rrd records a --schedule episode (for a policy rollout use `trainer rollout --rrd`)")
    if args.out is None and len(args.checkpoints) > 1:
        raise MotionkitError("several checkpoints: name the output directory with --out")
    if args.steps is not None and args.steps < 1:
        raise MotionkitError("--steps must be >= 1")
    out = Path(args.out) if args.out else default_out_dir(args.checkpoints[0])
    check_outputs(out, args.force)
    res = evaluate(args.checkpoints, args.dataset, episodes=args.episodes, skills=args.skills, dr=args.dr,
                   seed=args.seed, steps=args.steps, settings=MetricSettings(pose_mode=args.pose_mode,
                                                          pose_exclude_noise=args.pose_exclude_noise))
    paths = write_outputs(res, out, force=args.force)
    print(render_markdown(res))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _cmd_schedule(args: argparse.Namespace) -> int:
    from trainer.evaluation.report import default_out_dir
    from trainer.evaluation.schedule import schedule_outputs

    if len(args.checkpoints) > 1:
        raise MotionkitError("--schedule runs one checkpoint")
    out = Path(args.out) if args.out else default_out_dir(args.checkpoints[0])
    res, paths = schedule_outputs(args.checkpoints[0], args.schedule, out, dr=args.dr, seed=args.seed,
                                  force=args.force, rrd=args.rrd, dataset=args.dataset, onnx=args.onnx)
    s = res["series"]
    fell = f"fell at {res['fell_at_s']:.2f} s" if res["fell_at_s"] is not None else "no fall"
    print(f"schedule: {len(res['segments'])} segments, {res['duration_s']:g} s, {len(s['t'])} steps recorded, {fell}")
    for g in res["segment_summary"]:
        print(f"  {g['skill']:>10s} at {g['target_vx']:.2f} m/s: {g['steps']} steps, mean vx {g['mean_vx']:.2f} m/s, "
              f"cadence {g['cadence']:.0f}/min, stance {g['stance_s']:.2f} s, swing {g['swing_s']:.2f} s, "
              f"double support {g['double_support']:.2f}, flight {g['flight']:.2f}")
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def add_export_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    x = sub.add_parser("export", help="the policy (mean action, normalisation baked in) as ONNX or TorchScript "
                                      "with a JSON sidecar for robot-side runners")
    x.add_argument("checkpoint", metavar="RUN_OR_CHECKPOINT", help="checkpoint file or run directory (its latest.pt)")
    x.add_argument("--format", choices=["onnx", "torchscript"], default="onnx", help="model format (default onnx)")
    x.add_argument("--out", default=None,
                   help="model file (default RUN/export/policy.onnx or policy.torchscript.pt); the sidecar is "
                        "FILE.json")
    x.add_argument("--dataset", default=None,
                   help="MT (motion tracking) policies: the packed dataset whose reference clips go into the "
                        "sidecar (default: the one stored in the checkpoint)")
    x.add_argument("--force", action="store_true", help="overwrite existing files")
    x.set_defaults(func=cmd_export)
    return x


def cmd_export(args: argparse.Namespace) -> int:
    from trainer.export import export_policy

    model, side = export_policy(args.checkpoint, args.format, args.out, force=args.force, dataset=args.dataset)
    print(f"wrote {model} and {side}")
    return 0

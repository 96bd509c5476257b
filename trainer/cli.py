"""The ``trainer`` command line.

    trainer fit DATASET.h5 [--robot ROBOT] [--config FILE|NAME] [--set section.key=value ...]
                [--envs N] [--iterations N] [--device cpu|cuda] [--backend mujoco|warp] [--seed S]
                [--out runs/NAME] [--resume] [--force]
    trainer rollout RUN_OR_CHECKPOINT DATASET.h5 [--envs N] [--steps N] [--stochastic] [--rrd FILE]
                [--png FILE [--png-every N]] [--force]
    trainer eval RUN_OR_CHECKPOINT [...] [--episodes N] [--dr] [--skills NAME ...] [--dataset DATASET.h5] [--out DIR]
    trainer eval RUN_OR_CHECKPOINT --schedule FILE.toml [--dr] [--out DIR] [--rrd FILE]
    trainer export RUN_OR_CHECKPOINT --format onnx|torchscript [--out FILE] [--force]
    trainer plot RUN [RUN ...] --out FILE.png [--label NAME ...] [--smooth N] [--force]
    trainer diagnose RUN [--dataset DATASET.h5] [--top N] [--newest N]

Exit status: 0 done; 2 a user error (bad dataset, config, arguments), one line
on stderr; 3 training stopped on non-finite physics or losses or a diverged update (the last good
checkpoint is kept); 130 interrupted by Ctrl-C, SIGINT or SIGTERM (the last checkpoint is kept).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
from pathlib import Path

from typing import TYPE_CHECKING

from motionkit.errors import MotionkitError

if TYPE_CHECKING:  # torch is imported by the commands that need it, not by `trainer --help`
    from rich.console import Console

    from trainer.config import TrainConfig
    from trainer.algorithms.distributed import DistContext


def _fmt(v: float, spec: str = ".3f") -> str:
    return "nan" if not math.isfinite(v) else format(v, spec)


def _si(v: float) -> str:
    return f"{v / 1000:.1f}k" if v >= 1000 else f"{v:.0f}"


@contextlib.contextmanager
def _stop_on_signals():
    """SIGTERM (``kill PID``, a job scheduler) stops training as Ctrl-C does: exit 130, last checkpoint kept.

    So does a SIGINT that arrives ignored: a shell starts ``trainer fit ... &`` with SIGINT ignored, and
    ``kill -INT`` would otherwise do nothing. Only in the main thread (signal handlers live there).
    """
    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    import threading

    old: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        old[signal.SIGTERM] = signal.signal(signal.SIGTERM, stop)
        if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
            old[signal.SIGINT] = signal.signal(signal.SIGINT, stop)
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def cmd_fit(args: argparse.Namespace) -> int:
    """``trainer fit``: resolve the configuration, then train (as one rank when started by torchrun)."""
    from rich.console import Console

    from trainer import checkpoint
    from trainer.algorithms import distributed
    from trainer.config import resolve
    from trainer.fit import resume_config

    console = Console(highlight=False, soft_wrap=True)
    console.quiet = os.environ.get("RANK", "0") != "0"  # under torchrun only rank 0 prints
    overrides = list(args.set or [])
    if args.envs is not None:
        overrides.append(f"env.num_envs={args.envs}")
    if args.iterations is not None:
        overrides.append(f"train.iterations={args.iterations}")
    if args.device is not None:
        overrides.append(f'train.device="{args.device}"')
    if getattr(args, "backend", None) is not None:
        overrides.append(f'env.backend="{args.backend}"')
    if args.seed is not None:
        overrides.append(f"train.seed={args.seed}")

    dataset = Path(args.dataset)
    if args.robot is None:
        from motionkit.dataset import dataset_robot

        args.robot = dataset_robot(dataset)
        console.print(f"robot [cyan]{args.robot}[/] (recorded in the dataset; --robot to check it against another)")
    out = Path(args.out) if args.out else Path("runs") / f"{dataset.stem}_{args.robot}"
    ck = None
    if getattr(args, "fresh_discriminator", False) and args.init is None:
        raise MotionkitError("--fresh-discriminator goes with --init (which discriminator would it replace?)")
    if args.resume:
        if args.config is not None:
            raise MotionkitError("--resume continues with the run's stored config; drop --config "
                                 "(use --set train.iterations=N to extend the run)")
        if args.init is not None:
            raise MotionkitError("--init starts a new run from a checkpoint; --resume continues this one: use one")
        ck = checkpoint.load_resume(out)
        cfg = resume_config(ck["config"], overrides)
    else:
        if checkpoint.latest(out) is not None and not args.force:
            raise MotionkitError("a run with checkpoints exists here; use --resume to continue it, --force to start "
                                 "over, or another --out", out)
        config = args.config
        if config is None:
            config, extra, why = default_config(overrides)
            overrides = extra + overrides
            console.print(f"[bold]no --config given[/]: {why}")
        cfg = resolve(config, args.robot, overrides)

    # under torchrun: join the process group (nccl on cuda:LOCAL_RANK, gloo on the CPU); one process: no-op
    parallel = distributed.init(cfg.train.device)
    try:
        return _fit(args, cfg, ck, dataset, out, console, parallel)
    finally:
        distributed.shutdown(parallel)


# a first `trainer fit DATASET` without --config on a machine without CUDA: minutes, not the paper's GPU job
CPU_DEFAULT_CONFIG = "small_cpu"
CPU_DEFAULT_WALL_S = 300.0


def default_config(overrides: list[str]) -> tuple[str, list[str], str]:
    """The configuration ``trainer fit`` uses without ``--config``: ``(name, extra overrides, why)``.

    With a CUDA device: ``paper`` (4096 envs, 1024-1024-512 networks). Without
    one: ``small_cpu`` (64 envs, 256-256), stopped with a checkpoint after
    :data:`CPU_DEFAULT_WALL_S` seconds unless the user set ``train.max_wall_s``
    or ``train.iterations`` (``--iterations``) themselves.
    """
    import torch

    if torch.cuda.is_available():
        return "paper", [], "a CUDA device is present: the paper's settings (--config paper)"
    capped = not any(o.split("=", 1)[0].strip() in ("train.max_wall_s", "train.iterations") for o in overrides)
    extra = [f"train.max_wall_s={CPU_DEFAULT_WALL_S:g}"] if capped else []
    why = (f"no CUDA device: --config {CPU_DEFAULT_CONFIG} (64 envs, 256-256 networks; the paper's 4096-env job is "
           f"--config paper)" + (f", stopping after {CPU_DEFAULT_WALL_S / 60:g} min with a checkpoint "
                                 f"(--resume continues; --iterations N or --set train.max_wall_s=S to change)"
                                 if capped else ""))
    return CPU_DEFAULT_CONFIG, extra, why


def _fit(args: argparse.Namespace, cfg: TrainConfig, ck: dict | None, dataset: Path, out: Path, console: Console,
         parallel: DistContext) -> int:
    """The training run of ``trainer fit`` in this process (one rank of a data-parallel job, or the only one).

    Rank 0 writes the run directory and the console; every rank loads the
    checkpoint on ``--resume`` and reports its own errors.
    """
    import torch

    from trainer import checkpoint
    from trainer.fit import Trainer, TrainingError

    console.quiet = not parallel.is_main
    if ck is None and out.exists() and parallel.is_main:
        # a fresh start (--force, or a dead run that wrote no checkpoint): nothing of an earlier run's
        # log, events or checkpoints may carry over into this one's
        stale = [p for p in [out / "log.jsonl", *checkpoint.run_files(out)] if p.exists()]
        stale += sorted((out / "tb").glob("events.out.tfevents.*")) if (out / "tb").is_dir() else []
        if stale and not args.force:
            console.print(f"[yellow]starting over in {out}: removing log.jsonl and events of an earlier run that "
                          "wrote no checkpoint[/]")
        for p in stale:
            p.unlink(missing_ok=True)
    init = checkpoint.load(args.init) if getattr(args, "init", None) and ck is None else None
    trainer = Trainer(cfg, dataset, args.robot, out, log=lambda m: console.print(f"[yellow]{m}[/]"),
                      parallel=parallel)
    if init is not None:
        try:
            trainer.init_from(init, fresh_discriminator=getattr(args, "fresh_discriminator", False))
        except MotionkitError as e:
            raise MotionkitError(str(e.args[0]) if e.args else str(e), args.init) from None
        if parallel.is_main:
            _write_init_record(out, Path(args.init), trainer.iteration, getattr(args, "fresh_discriminator", False))
        console.print(f"starting from {args.init} (iteration {trainer.iteration}, {trainer.wall_s / 60:.1f} min); "
                      f"config: this run's")
    if ck is not None:
        trainer.load_payload(ck)
        trainer.last_checkpoint = checkpoint.latest(out)
        trainer._truncate_log()
        console.print(f"resuming {out} at iteration {trainer.iteration}")
    env = trainer.env
    ds = trainer.ds
    console.print(
        f"[bold]trainer fit[/] robot [cyan]{trainer.robot.name}[/] dataset [cyan]{ds.name}[/] "
        f"({ds.num_windows} windows, skills {', '.join(ds.skill_names)}) mode {cfg.train.mode}\n"
        f"  {env.num_envs} envs x {cfg.ppo.num_steps_per_env} steps, obs {env.obs_dim} / value {env.value_obs_dim} / "
        f"AMP {env.amp_obs_dim}, actions {env.num_actions}, control {1 / env.control_dt:g} Hz "
        f"({env.substeps} x {env.robot.timestep * 1e3:.3g} ms), policy {list(cfg.policy.actor_hidden)}, "
        f"D {list(cfg.amp.hidden)}, device {trainer.device}, torch threads {torch.get_num_threads()}\n"
        + (f"  data-parallel: {parallel.world_size} processes ({parallel.backend}), "
           f"{parallel.world_size * env.num_envs} envs in all\n" if parallel.enabled else "") +
        f"  run directory {out}")

    def show(st) -> None:
        if st.iteration % max(1, cfg.train.log_every) and st.iteration + 1 != cfg.train.iterations:
            return
        v = st.values
        console.print(
            f"it {st.iteration:5d} {_si(st.samples_per_s):>6}/s | ep len {_fmt(v['episode_length'], '6.1f')} | "
            f"task {_fmt(v['task_reward'])} style {_fmt(v['style_reward'])}"
            + (f" energy {_fmt(v['energy_reward'])}" if cfg.reward.energy.weight > 0 else "") + " | D acc ref "
            f"{_fmt(v['disc_acc_reference'], '.2f')} pol {_fmt(v['disc_acc_policy'], '.2f')} | "
            f"kl {_fmt(v['kl'], '.4f')} lr {v['lr']:.1e} std {_fmt(v['action_std'], '.2f')} | "
            f"{st.wall_s:7.1f} s")

    try:
        with _stop_on_signals():
            trainer.run(show)
    except TrainingError as e:
        where = f" (rank {parallel.rank})" if parallel.enabled else ""
        print(f"trainer: error{where}: {e}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        kept = f" (last checkpoint: {trainer.last_checkpoint})" if trainer.last_checkpoint else ""
        if parallel.is_main:
            print(f"trainer: interrupted at iteration {trainer.iteration}{kept}", file=sys.stderr)
        return 130
    console.print(f"done: {trainer.iteration} iterations, {trainer.wall_s:.1f} s; checkpoint {trainer.last_checkpoint}")
    return 0


def _write_init_record(out: Path, source: Path, iteration: int, fresh_discriminator: bool = False) -> None:
    """RUN/init.json: which checkpoint a ``--init`` run started from (path, sha256, iteration, and whether its
    discriminator was left behind)."""
    import hashlib
    import json

    from motionkit.fileio import atomic_output

    src = source / "latest.pt" if source.is_dir() else source
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    out.mkdir(parents=True, exist_ok=True)
    with atomic_output(out / "init.json", force=True) as tmp:
        tmp.write_text(json.dumps({"checkpoint": str(src), "sha256": digest, "iteration": iteration,
                                   "fresh_discriminator": fresh_discriminator}, indent=1) + "\n")


def cmd_rollout(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from trainer.fit import rollout_stats

    st = rollout_stats(args.checkpoint, args.dataset, num_envs=args.envs, steps=args.steps,
                       deterministic=not args.stochastic, seed=args.seed, rrd=args.rrd, png=args.png,
                       png_every=args.png_every, force=args.force, skill=args.skill)
    t = Table(title=f"policy rollout: iteration {st['iteration']}, {args.envs} envs x {args.steps} steps"
                    f" ({'stochastic' if args.stochastic else 'mean action'})")
    for col in ("skill", "episodes (ended+running)", "mean ep. length", "fall rate", "vx [m/s]", "vx target",
                "task r", "style r"):
        t.add_column(col, justify="left" if col == "skill" else "right")
    unused = []
    for name, s in [*st["skills"].items(), ("all", st["all"])]:
        if not s["episodes"] + s.get("running", 0):  # no env drew this skill: no numbers, not a row of nan
            unused.append(name)
            t.add_row(name, "0", *["-"] * 6)
            continue
        t.add_row(name, f"{s['episodes']}+{s.get('running', 0)}", f"{s['mean_episode_length']:.1f}",
                  f"{s['fall_rate']:.2f}", f"{s['vx']:.2f}", f"{s['vx_target']:.2f}", f"{s['task_reward']:.3f}",
                  f"{s['style_reward']:.3f}")
    Console(width=140).print(t)
    print(f"fall rate = falls / all episodes, the {args.envs} still running after {args.steps} steps counted as not "
          f"fallen; `trainer eval` success = episodes lasting their whole length (its own episodes, seeds and "
          f"commands, so the two measure different rollouts)"
          + (f"; no env drew skill(s) {', '.join(unused)} (use more --envs)" if unused and args.skill is None else ""))
    if "rrd" in st:
        print(f"wrote {st['rrd']} ({st['rrd_frames']} frames of env 0)")
    if "png" in st:
        print(f"wrote {st['png']} (contact sheet of env 0: frames, stance phases, forward velocity)")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from trainer.evaluation.plots import plot_runs

    out = plot_runs(args.runs, args.out, labels=args.label, smooth=args.smooth, force=args.force)
    print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="trainer", description="PPO + Adversarial Motion Priors for stylized bipedal walking")
    sub = p.add_subparsers(dest="command", required=True)
    f = sub.add_parser("fit", help="train a policy on a packed AMP dataset")
    f.add_argument("dataset", help="packed AMP dataset (.h5, from `motionkit pack`)")
    f.add_argument("--robot", default=None,
                   help="robot name (robots/<name>/robot.toml; default: the robot the dataset records)")
    f.add_argument("--config", default=None,
                   help="config file or name in trainer/configs (default: paper with a CUDA device, else small_cpu "
                        f"stopped after {CPU_DEFAULT_WALL_S / 60:g} min)")
    f.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a config value (TOML syntax), repeatable")
    f.add_argument("--envs", type=int, default=None, help="number of environments (env.num_envs)")
    f.add_argument("--iterations", type=int, default=None, help="total iterations (train.iterations)")
    f.add_argument("--device", choices=["cpu", "cuda"], default=None, help="torch device (train.device)")
    f.add_argument("--backend", choices=["mujoco", "warp"], default=None,
                   help="physics backend (env.backend): mujoco = MuJoCo C on the host, warp = MuJoCo Warp on --device")
    f.add_argument("--seed", type=int, default=None, help="random seed (train.seed)")
    f.add_argument("--out", default=None, help="run directory (default runs/<dataset>_<robot>)")
    f.add_argument("--init", metavar="CHECKPOINT", default=None,
                   help="start a new run from another run's checkpoint (a fine-tune): its networks, normalisers, "
                        "optimisers, learning rate, iteration count and wall time; this run's config (reward "
                        "terms may differ, network sizes not); recorded in RUN/init.json")
    f.add_argument("--fresh-discriminator", action="store_true",
                   help="with --init: take over the policy and value networks only; a new discriminator, "
                        "normaliser and replay buffer (e.g. a dataset with another AMP window)")
    f.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint "
                                                          "(RUN/resume.pt)")
    f.add_argument("--force", action="store_true", help="start over in an --out that has checkpoints")
    f.set_defaults(func=cmd_fit)
    r = sub.add_parser("rollout", help="run a checkpoint's policy and summarise episodes, velocity and rewards")
    r.add_argument("checkpoint", help="checkpoint file or run directory (its latest.pt)")
    r.add_argument("dataset", help="the dataset it was trained on (reference windows for the style reward)")
    r.add_argument("--envs", type=int, default=16)
    r.add_argument("--steps", type=int, default=600, help="control steps (600 = one full episode)")
    r.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    r.add_argument("--seed", type=int, default=123)
    r.add_argument("--skill", default=None, metavar="NAME", help="run every episode with this skill (default: drawn at random)")
    r.add_argument("--rrd", default=None, metavar="FILE",
                   help="also write a rerun recording of the first env's trajectory (open with `rerun FILE`)")
    r.add_argument("--png", default=None, metavar="FILE",
                   help="also write a PNG contact sheet of the first env (rendered frames, gait diagram, velocity)")
    r.add_argument("--png-every", type=int, default=10, metavar="N", help="a frame every N control steps (default 10)")
    r.add_argument("--force", action="store_true", help="overwrite an existing --rrd/--png file")
    r.set_defaults(func=cmd_rollout)

    pl = sub.add_parser("plot", help="learning curves (episode length, task/style reward, discriminator) over wall time")
    pl.add_argument("runs", nargs="+", help="run directories (or log.jsonl files)")
    pl.add_argument("--out", required=True, help="PNG file to write")
    pl.add_argument("--label", action="append", default=None, help="legend label per run (repeat, in order)")
    pl.add_argument("--smooth", type=int, default=20, help="moving average over N iterations (default 20)")
    pl.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    pl.set_defaults(func=cmd_plot)

    sh = sub.add_parser("ship", help="package a trained run for sharing: policy-only checkpoint, its dataset and "
                                     "hash, eval tables, learning curves, a contact sheet and a rollout recording")
    sh.add_argument("run", help="run directory (its latest.pt) or checkpoint file")
    sh.add_argument("--out", required=True, help="directory to write, e.g. models/bhl")
    sh.add_argument("--dataset", default=None, help="the dataset it was trained on (default: the checkpoint's)")
    sh.add_argument("--episodes", type=int, default=6, help="eval episodes per skill (default 6)")
    sh.add_argument("--schedule", default=None, metavar="FILE", help="also run this schedule (e.g. schedules/walk_20s.toml)")
    sh.add_argument("--force", action="store_true", help="replace the files of a non-empty --out")
    sh.set_defaults(func=cmd_ship)

    dg = sub.add_parser("diagnose", help="which discriminator features tell the policy apart from the references "
                                         "(posture offsets, vibration), per skill, from a run's replay buffer")
    dg.add_argument("run", help="run directory (its resume.pt) or a full checkpoint file")
    dg.add_argument("--dataset", default=None, help="the dataset it was trained on (default: the run's)")
    dg.add_argument("--top", type=int, default=8, help="features listed per skill (default 8)")
    dg.add_argument("--newest", type=int, default=60_000, help="newest replay-buffer windows compared (default 60000)")
    dg.set_defaults(func=cmd_diagnose)

    from trainer.commands_eval import add_eval_parser, add_export_parser

    add_eval_parser(sub)
    add_export_parser(sub)
    return p


def cmd_ship(args: argparse.Namespace) -> int:
    from trainer.export.ship import ship

    out = ship(args.run, args.out, dataset=args.dataset, episodes=args.episodes, schedule=args.schedule,
               force=args.force)
    print(f"wrote {out}: latest.pt, config.toml, dataset.h5/.json, curves.png, eval/, rollout.png, rollout.rrd")
    return 0


def cmd_diagnose(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from trainer.diagnose import diagnose_run

    res = diagnose_run(args.run, args.dataset, newest=args.newest)
    con = Console(width=140, highlight=False)
    for skill, gaps in res.gaps.items():
        n_ref, n_pol = res.samples[skill]
        t = Table(title=f"{skill}: iteration {res.iteration}, {n_ref} reference vs {n_pol} policy windows "
                        f"(newest frame)")
        for col in ("feature", "reference mean ± std", "policy mean ± std", "|Δmean|/std_ref", "std_pol/std_ref"):
            t.add_column(col, justify="left" if col == "feature" else "right")
        for g in gaps[: args.top]:
            t.add_row(g.name, f"{g.ref_mean:.3f} ± {g.ref_std:.3f}", f"{g.pol_mean:.3f} ± {g.pol_std:.3f}",
                      f"{g.smd:.2f}", f"{g.std_ratio:.2f}")
        vib = sorted(gaps, key=lambda g: -g.std_ratio)[:3]
        con.print(t)
        con.print("  most vibrating: " + ", ".join(f"{g.name} x{g.std_ratio:.1f}" for g in vib))
    missing = [s for s in res.samples if s not in res.gaps]
    if missing:
        con.print(f"no policy windows of {', '.join(missing)} in the newest {args.newest}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from motionkit.cli import run_command

    return run_command(build_parser().parse_args(argv), "trainer")


if __name__ == "__main__":
    sys.exit(main())

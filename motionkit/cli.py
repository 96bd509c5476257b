"""The ``motionkit`` command line: a thin layer over the library.

Every subcommand turns a :class:`~motionkit.errors.MotionkitError` into one
line on stderr and exit status 2; an interrupt exits 130 and leaves no partial
files (outputs are written atomically).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from motionkit import __version__
from motionkit.errors import MotionkitError


def _robots_arg(value: str) -> list[str]:
    from motionkit.robot import available

    known = available()
    if value == "all":
        return known
    names = [v.strip() for v in value.split(",") if v.strip()]
    for n in names:
        if n not in known:
            raise MotionkitError(f"unknown robot '{n}' (known: {', '.join(known)}, all)")
    return names


def _stdout_console():
    """A console for tables: the terminal's width, or 160 columns when piped."""
    from rich.console import Console

    probe = Console()
    return probe if probe.is_terminal else Console(width=160)


def _freeze_at_exit() -> None:
    """At the interpreter's exit, move every object to the garbage collector's permanent generation
    (``gc.freeze``) first: the collections of Python's shutdown then skip the objects of the imports (mujoco,
    mink, scipy, h5py: 0.05-0.1 s of CPU time, after the outputs are written and closed). Nothing is left to
    finalize that matters then; in a process that goes on (a test calling :func:`main`) nothing happens until
    it exits."""
    import atexit
    import gc

    atexit.unregister(gc.freeze)  # once, however often main runs in a process
    atexit.register(gc.freeze)


def cmd_retarget(args: argparse.Namespace) -> int:
    from motionkit import import_mujoco_headless

    import_mujoco_headless()  # retarget renders nothing: skip MuJoCo's OpenGL backend
    _freeze_at_exit()
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    from motionkit.manifest import Manifest
    from motionkit.retarget import batch

    console = Console(stderr=True)
    robots = _robots_arg(args.robot)
    manifest = Manifest.load(args.manifest)
    jobs = batch.plan(args.paths, robots, Path(args.out), manifest, skeleton=args.skeleton, skill=args.skill)
    options = {"self_collision": True} if args.self_collision else None
    results = batch.run(jobs, solver=args.solver, fps=args.fps, force=args.force, workers=args.workers,
                        console=console, options=options, validate=args.validate)
    failed = [r for r in results if r.status == "failed"]
    if failed and len(failed) == len(results):
        # Bad input and nothing else: the error lines alone (one per distinct problem), no table.
        for msg in dict.fromkeys(r.error for r in failed):
            print(f"motionkit: error: {msg}", file=sys.stderr)
        return 1
    if args.fps is not None:
        rate = f"{args.fps:g} Hz"
    else:  # each robot's control rate, from the specs the jobs loaded (not loaded again per clip)
        names = dict.fromkeys(r.job.robot for r in results)
        rate = "/".join(f"{x:g}" for x in sorted({batch.robot_spec(n).control_rate for n in names})) + " Hz"
    table = Table(title=f"retarget ({args.solver}, {rate})")
    columns = ["robot", "clip", "status", "frames", "frames/s", "worst IK res. [m]", "worst penetr. [m]",
               "worst constr."] + (["quality"] if args.validate else [])
    for col in columns:
        left = col in ("robot", "clip", "status", "quality")
        # Text, not a markup string: "[m]" would be read as a style tag and vanish.
        table.add_column(Text(col), justify="left" if left else "right", no_wrap=col == "clip")
    for r in results:
        if r.status == "ok":
            row = [r.job.robot, r.job.clip, "ok", str(r.frames), f"{r.fps:.0f}", f"{r.worst_residual:.4f}",
                   f"{r.worst_penetration:.4f}", f"{r.worst_constraint:.1e}"]
            table.add_row(*row, *([r.quality] if args.validate else []))
        else:
            table.add_row(r.job.robot, r.job.clip, r.status, *[""] * (len(columns) - 3))
    out = _stdout_console()
    out.print(table)
    ok = [r for r in results if r.status == "ok"]
    if ok:
        frames = sum(r.frames for r in ok)
        secs = sum(r.seconds for r in ok)
        out.print(f"{len(ok)} clips, {frames} frames, {frames / max(secs, 1e-9):.0f} frames/s per worker")
    skipped = [r for r in results if r.status == "skipped"]
    if skipped:
        out.print(f"{len(skipped)} outputs exist and were skipped (use --force to redo them)")
    redone = [r for r in results if r.status == "ok" and r.error]
    for r in redone:
        out.print(f"{r.job.out}: {r.error}", highlight=False, soft_wrap=True)
    for msg in dict.fromkeys(r.error for r in failed):
        print(f"motionkit: error: {msg}", file=sys.stderr)
    full = [r for r in results if r.status == "disk full"]
    if full:  # the last line: what filled up, and what is left to do
        untried = sum(r.status == "not tried" for r in results)
        print(f"motionkit: error: {full[0].error}; {len(ok)} clips written, {untried + len(full)} not written "
              "(rerun to resume)", file=sys.stderr)
        return 2
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="motionkit", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"motionkit {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    from motionkit.paths import robots_dir, skeletons_dir

    robots = sorted(p.parent.name for p in robots_dir().glob("*/robot.toml"))
    skeletons = sorted(p.stem for p in skeletons_dir().glob("*.toml"))
    r = sub.add_parser(
        "retarget", help="BVH clips -> robot joint trajectories (HDF5)",
        description="Retarget BVH motion capture to robot joint trajectories, one HDF5 clip per clip and robot "
                    f"(OUT/<robot>/<clip>.h5). Robots: {', '.join(robots)}. Skeleton maps: {', '.join(skeletons)} "
                    "(motionkit/skeletons/<name>.toml; docs/skeletons.md adds one).")
    r.add_argument("paths", nargs="+", help="BVH files or directories (walked for *.bvh)")
    r.add_argument("--robot", default="all",
                   help=f"robot name ({', '.join(robots)}), comma list, or 'all' (default)")
    r.add_argument("--solver", default="mink", help="IK backend: mink (default), placo, pybullet")
    r.add_argument("--out", default="processed",
                   help="output directory; clips go to OUT/<robot>/<clip>.h5 (default: ./processed, "
                        "relative to the working directory)")
    r.add_argument("--skeleton", default=None,
                   help=f"skeleton map ({', '.join(skeletons)}, or a .toml path) for files the manifest does not "
                        "list (default: detected from the joint names)")
    r.add_argument("--skill", default=None, help="skill label for files the manifest does not list")
    r.add_argument("--manifest", default=None, help="clip manifest (default raw_mocap/clips.toml)")
    r.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    r.add_argument("--fps", type=float, default=None,
                   help="output frame rate (default: the robot's control rate, robot.toml [sim] timestep x substeps; "
                        "motionkit pack takes clips at that rate only)")
    r.add_argument("--force", action="store_true", help="overwrite existing outputs")
    r.add_argument("--validate", action="store_true",
                   help="run the quality checks (motionkit validate) on each clip and show pass/fail")
    r.add_argument("--self-collision", action="store_true",
                   help="mink: avoid the robot.toml [ik] self_collision_pairs (slower; placo always does)")
    r.set_defaults(func=cmd_retarget)

    from motionkit.commands_qc import add_validate_parser, add_view_parser

    add_validate_parser(sub)
    add_view_parser(sub)

    from motionkit.commands_pack import add_inspect_parser, add_pack_parser

    add_pack_parser(sub)
    add_inspect_parser(sub)
    return p


def run_command(args: argparse.Namespace, prog: str) -> int:
    """Run ``args.func(args)`` with the project's error convention: a MotionkitError is one
    line on stderr and exit 2; an interrupt exits 130 (outputs are atomic, finished ones kept);
    a full disk is one line naming the file and exit 2."""
    try:
        return int(args.func(args) or 0)
    except MotionkitError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; finished outputs are kept, rerun to resume", file=sys.stderr)
        return 130
    except (OSError, RuntimeError) as e:  # a write that bypassed motionkit.fileio, on a full disk
        from motionkit.fileio import is_disk_full

        if not is_disk_full(e):
            raise
        where = f"{e.filename}: " if isinstance(e, OSError) and e.filename else ""
        print(f"{prog}: error: {where}no space left on device", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    return run_command(build_parser().parse_args(argv), "motionkit")


if __name__ == "__main__":
    sys.exit(main())

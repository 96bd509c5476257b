"""`motionkit validate` and `motionkit view`: quality reports and rerun recordings of robot clips.

``motionkit/cli.py`` registers them with :func:`add_validate_parser` and
:func:`add_view_parser`; its ``main`` turns a
:class:`~motionkit.errors.MotionkitError` into one line on stderr and exit 2.
:func:`main` does the same for running this module alone
(``python -m motionkit.commands_qc validate ...``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from motionkit.errors import MotionkitError


def _evaluate(paths: list[str], thresholds_file: str | None) -> tuple[Any, list[tuple[Path, Any, Any, Any]]]:
    """(thresholds, [(path, clip, spec, report)]) for every clip under ``paths``; reads all before any output."""
    from motionkit.clip import read_clip
    from motionkit.quality import Thresholds, evaluate_clip, find_clips
    from motionkit.robot import RobotSpec
    from motionkit.style import load_source

    thr = Thresholds.load(thresholds_file)
    files = find_clips(paths)
    if not files:
        raise MotionkitError("no motionkit clips (.h5 with schema motionkit.clip) found in the given paths")
    specs: dict[str, RobotSpec] = {}
    out = []
    for f in files:
        clip = read_clip(f)
        if clip.robot not in specs:
            specs[clip.robot] = RobotSpec.load(clip.robot)
        spec = specs[clip.robot]
        try:  # the style figures need the source BVH; a clip whose source is gone or unreadable has none
            source = load_source(clip)
        except MotionkitError:
            source = None
        out.append((f, clip, spec, evaluate_clip(clip, spec, thr, path=f, source=source)))
    return thr, out


def _refuse_existing(path: str | None, force: bool) -> None:
    if path is not None and Path(path).exists() and not force:
        raise MotionkitError("output exists; use --force to overwrite", path)


# --------------------------------------------------------------------------- validate


def add_validate_parser(sub: Any) -> argparse.ArgumentParser:
    v = sub.add_parser("validate", help="quality checks of robot clips (HDF5): metrics and pass/fail per clip")
    v.add_argument("paths", nargs="+", help="clip .h5 files or directories (walked for clip .h5 files)")
    v.add_argument("--report", default=None, help="write the machine-readable JSON report here")
    v.add_argument("--strict", action="store_true", help="exit 1 if any clip fails a check")
    v.add_argument("--plots", default=None, metavar="DIR",
                   help="write PNG plots per clip to DIR/<robot>/<clip>_{feet,joints}.png")
    v.add_argument("--thresholds", default=None, metavar="FILE",
                   help="TOML file overriding the default thresholds (motionkit/config/quality.toml)")
    v.add_argument("--force", action="store_true", help="overwrite an existing report and plots")
    v.set_defaults(func=cmd_validate)
    return v


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def _style_cells(style: dict) -> list[str]:
    """Table cells of the style figures: clearance ratio, torso pitch and knee range differences."""
    import math

    from motionkit.style import style_summary

    sm = style_summary(style)
    deg = lambda x: None if x is None else math.degrees(x)  # noqa: E731
    return [_fmt(sm["clearance_ratio"], ".2f"), _fmt(deg(sm["torso_pitch_diff"]), "+.1f"),
            _fmt(deg(sm["knee_range_diff"]), "+.1f")]


def cmd_validate(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table
    from rich.text import Text

    from motionkit.fileio import atomic_output
    from motionkit.quality import plot_report, report_document

    t0 = time.perf_counter()
    _refuse_existing(args.report, args.force)
    thr, results = _evaluate(args.paths, args.thresholds)
    t_eval = time.perf_counter() - t0

    table = Table(title="motionkit validate")
    cols = ["clip", "robot", "result", "frames", "penetr.\n[mm]", "skate p95\n[m/s]", "self-coll.\n[mm]",
            "limit\nviol.", "min margin\n[rad]", "peak vel.\n[rad/s]", "jerk\nspikes", "IK mean\n[m]",
            "constr.", "cadence\n[1/min]", "speed\n[m/s]", "clearance\nrobot/human", "torso pitch\n-human [deg]",
            "knee range\n-human [deg]"]
    for c in cols:
        table.add_column(Text(c), justify="left" if c in ("clip", "robot", "result") else "right")
    for _, clip, _, r in results:
        table.add_row(
            r.clip, r.robot, "[green]PASS[/green]" if r.passed else "[red]FAIL[/red]", str(r.frames),
            f"{r.penetration_max * 1e3:.1f}", f"{max(r.skating_p95.values()):.3f}",
            f"{r.self_collision_max_depth * 1e3:.1f}", str(r.joint_limit_violations),
            _fmt(r.joint_limit_min_margin, "+.3f"), f"{r.peak_joint_velocity:.1f}", str(len(r.jerk_spike_frames)),
            _fmt(max(r.ik_residual_mean.values()) if r.ik_residual_mean else None, ".3f"),
            f"{r.constraint_residual_max:.1e}", _fmt(r.cadence, ".0f"), f"{r.forward_speed:.2f}",
            *_style_cells(r.style),
        )
    console = Console()
    if not console.is_terminal:
        console = Console(width=260)  # logs and pipes: do not squeeze the table to 80 columns
    console.print(table)
    for _, _, _, r in results:
        for reason in r.reasons:
            console.print(f"[red]FAIL[/red] {escape(f'{r.robot}/{r.clip}: {reason}')}", highlight=False,
                          soft_wrap=True)
    for _, _, _, r in results:
        for note in r.notes:
            console.print(f"note {escape(f'{r.robot}/{r.clip}: {note}')}", highlight=False, soft_wrap=True)

    if args.plots is not None:
        for _, clip, spec, r in results:
            plot_report(r, clip, spec, args.plots, thr, force=args.force)
    if args.report is not None:
        doc = report_document([r for *_, r in results], thr)
        with atomic_output(args.report, force=args.force) as tmp:
            tmp.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    n_fail = sum(not r.passed for *_, r in results)
    frames = sum(r.frames for *_, r in results)
    console.print(
        f"{len(results)} clips, {len(results) - n_fail} passed, {n_fail} failed; "
        f"{frames} frames checked in {t_eval:.2f} s ({time.perf_counter() - t0:.2f} s in all)"
        + (f"; report: {args.report}" if args.report else "")
        + (f"; plots: {args.plots}" if args.plots else ""),
        highlight=False,
    )
    return 1 if args.strict and n_fail else 0


# --------------------------------------------------------------------------- view


def add_view_parser(sub: Any) -> argparse.ArgumentParser:
    w = sub.add_parser("view", help="rerun recording (.rrd) of clips: robot geometry, source skeleton, contacts, "
                                    "failed frames, curves")
    w.add_argument("clips", nargs="+", help="clip .h5 files (drawn side by side)")
    w.add_argument("--bvh", action="append", default=[], metavar="SOURCE.bvh",
                   help="source BVH of the k-th clip, drawn as a skeleton beside it (repeat per clip; "
                        "'auto' = the clip's recorded source_path)")
    out = w.add_mutually_exclusive_group()
    out.add_argument("--save", default=None, metavar="OUT.rrd",
                     help="write the recording here (default: ./<first clip>.rrd, see docs/quality.md)")
    out.add_argument("--spawn", action="store_true", help="stream to a spawned rerun viewer instead of a file")
    w.add_argument("--spacing", type=float, default=2.0, help="sideways distance between clips, m (default 2)")
    w.add_argument("--skeleton-offset", type=float, default=1.0,
                   help="sideways offset of the source skeleton from its robot, m (default 1, to the left)")
    w.add_argument("--thresholds", default=None, metavar="FILE", help="thresholds for the failed-frame markers")
    w.add_argument("--force", action="store_true", help="overwrite an existing .rrd")
    w.set_defaults(func=cmd_view)
    return w


def default_rrd_path(clips: list[str]) -> Path:
    """``./<stem>.rrd`` for one clip, ``./<stem>_and_<n>_more.rrd`` for several."""
    stem = Path(clips[0]).stem
    return Path.cwd() / (f"{stem}.rrd" if len(clips) == 1 else f"{stem}_and_{len(clips) - 1}_more.rrd")


def _source_path(recorded: str) -> Path:
    """The clip's recorded BVH path: as written, else relative to the project root."""
    from motionkit.paths import PROJECT_ROOT

    p = Path(recorded)
    if not p.is_file() and not p.is_absolute() and (PROJECT_ROOT / p).is_file():
        return PROJECT_ROOT / p
    return p


def cmd_view(args: argparse.Namespace) -> int:
    from motionkit.paths import tool_command
    from motionkit.viz import ViewItem, spawn_viewer, write_rrd

    t0 = time.perf_counter()
    for c in args.clips:
        if Path(c).is_dir():
            raise MotionkitError("view takes clip files, not directories", c)
    if len(args.bvh) > len(args.clips):
        raise MotionkitError(f"{len(args.bvh)} --bvh files for {len(args.clips)} clips")
    out = None if args.spawn else Path(args.save) if args.save else default_rrd_path(args.clips)
    if out is not None:
        _refuse_existing(str(out), args.force)
    _, results = _evaluate(args.clips, args.thresholds)
    items = []
    for k, (_, clip, spec, report) in enumerate(results):
        bvh = None
        if k < len(args.bvh):
            bvh = _source_path(clip.source_path) if args.bvh[k] == "auto" else Path(args.bvh[k])
            if not bvh.is_file():
                raise MotionkitError("source BVH not found" + (" (the clip's source_path)" if args.bvh[k] == "auto"
                                                               else ""), bvh)
        items.append(ViewItem(clip=clip, spec=spec, report=report, bvh=bvh))
    if out is None:
        spawn_viewer(items, spacing=args.spacing, skeleton_offset=args.skeleton_offset)
        print(f"streamed {len(items)} clips to a rerun viewer", file=sys.stderr)
        return 0
    write_rrd(items, out, force=args.force, spacing=args.spacing, skeleton_offset=args.skeleton_offset)
    frames = sum(i.clip.num_frames for i in items)
    print(f"wrote {out} ({len(items)} clips, {frames} frames, {time.perf_counter() - t0:.2f} s); "
          f"open it with: {tool_command('rerun')} {out}")
    return 0

"""`motionkit pack` and `motionkit inspect`: dataset specs -> AMP datasets, and what is in one.

``motionkit/cli.py`` registers them with :func:`add_pack_parser` and
:func:`add_inspect_parser`; its ``main`` turns a
:class:`~motionkit.errors.MotionkitError` into one line on stderr and exit 2.
:func:`main` does the same when this module runs alone
(``python -m motionkit.commands_pack pack datasets/g1_paper.toml``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from motionkit.errors import MotionkitError

# --------------------------------------------------------------------------- pack


def add_pack_parser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("pack", help="robot clips + dataset spec (TOML) -> AMP discriminator dataset (HDF5)")
    p.add_argument("specs", nargs="+", metavar="SPEC.toml", help="dataset spec(s), e.g. datasets/g1_paper.toml")
    p.add_argument("--out", default=None, metavar="OUT.h5",
                   help="output file (one spec only; default <clips dir>/<name>.h5 = processed/<robot>/<name>.h5)")
    clips = p.add_mutually_exclusive_group()
    clips.add_argument("--clips", default=None, metavar="DIR",
                       help="read clips from DIR instead of the spec's clips_dir (default processed/<robot>)")
    clips.add_argument("--clips-root", default=None, metavar="ROOT",
                       help="read each spec's clips from ROOT/<robot>/ (the layout `motionkit retarget --out ROOT` "
                            "writes); default outputs go there too")
    p.add_argument("--include-failed", action="store_true",
                   help="keep clips that fail the quality checks (overrides exclude_failed = true)")
    p.add_argument("--thresholds", default=None, metavar="FILE",
                   help="quality thresholds TOML (default: the spec's quality_thresholds, else motionkit's defaults)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--quiet", action="store_true", help="print only the output paths")
    p.set_defaults(func=cmd_pack)
    return p


def cmd_pack(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.markup import escape

    from motionkit.pack import DatasetSpec, default_output, pack

    if args.out is not None and len(args.specs) > 1:
        raise MotionkitError("--out needs exactly one spec")
    specs = [DatasetSpec.load(s) for s in args.specs]  # parse every spec before packing any

    def clips_dir(spec: DatasetSpec) -> Path | None:
        if args.clips_root is not None:
            return Path(args.clips_root) / spec.robot
        return Path(args.clips) if args.clips is not None else None

    outs = [Path(args.out) if args.out else default_output(s, clips_dir(s)) for s in specs]
    if not args.force:
        for o in outs:
            if o.exists():
                raise MotionkitError("output exists; use --force to overwrite", o)
    console = _console()
    err = Console(stderr=True)
    for spec, out in zip(specs, outs):
        with err.status(f"packing {spec.name}") as status:
            res = pack(spec, out, force=args.force, clips_dir=clips_dir(spec), include_failed=args.include_failed,
                       thresholds=args.thresholds, progress=lambda m: status.update(f"{spec.name}: {m}"))
        if args.quiet:
            print(res.path)
            continue
        ds = res.dataset
        console.print(f"[bold]{escape(spec.name)}[/bold] -> {escape(str(res.path))}: {ds.num_skills} skills, "
                      f"{ds.num_clips} clips, {ds.num_frames} frames, {ds.num_windows} windows of {ds.obs_dim} "
                      f"(features {ds.feature_dim} x history {ds.history} + one-hot {ds.one_hot_width}); "
                      f"{len(ds.excluded)} clips excluded; {res.seconds:.2f} s", highlight=False, soft_wrap=True)
        console.print(_skills_table(ds))
        for e in ds.excluded:
            console.print(f"[yellow]excluded[/yellow] {escape(e['clip'])} ({escape(e['skill'])}): "
                          f"{escape('; '.join(e['reasons']))}", highlight=False, soft_wrap=True)
        bad = ds.quality.get("failed_included", [])
        if bad:
            console.print(f"[red]warning[/red]: {len(bad)} of {ds.num_clips} clips fail the quality checks and were "
                          f"packed anyway ({'--include-failed' if spec.exclude_failed else 'exclude_failed = false'}): "
                          f"{escape(', '.join(e['clip'] for e in bad))}", highlight=False, soft_wrap=True)
    return 0


# --------------------------------------------------------------------------- inspect


def add_inspect_parser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("inspect", help="summary of an AMP dataset (HDF5): skills, feature layout, noise, provenance")
    p.add_argument("dataset", metavar="DATASET.h5")
    p.add_argument("--columns", action="store_true", help="list every feature column with its mean and std")
    p.add_argument("--spec", action="store_true", help="print the dataset spec the file was packed from")
    p.set_defaults(func=cmd_inspect)
    return p


def _console() -> Any:
    from rich.console import Console

    c = Console(soft_wrap=True)
    return c if c.is_terminal else Console(width=160, soft_wrap=True)


def _skills_table(ds: Any) -> Any:
    import numpy as np
    from rich.table import Table

    t = Table(title="skills")
    for col in ("id", "skill", "clips", "frames", "windows", "seconds", "from"):
        t.add_column(col, justify="right" if col in ("id", "clips", "frames", "windows", "seconds") else "left")
    frames = np.bincount(ds.clip_skill, weights=ds.clip_frames, minlength=ds.num_skills).astype(int)
    clips = np.bincount(ds.clip_skill, minlength=ds.num_skills)
    for s, name in enumerate(ds.skill_names):
        src = ds.skills[s]["source"] if s < len(ds.skills) else ""
        t.add_row(str(s), name, str(clips[s]), str(frames[s]), str(ds.skill_window_count[s]),
                  f"{frames[s] / ds.fps:.1f}", src)
    return t


def _print_summary(c: Any, ds: Any, path: Path) -> None:
    """The dataset's name, file, description, robot, observation layout and size, then the skills table."""
    from rich.markup import escape

    c.print(f"[bold]{escape(ds.name)}[/bold]  {escape(str(path))}  ({path.stat().st_size / 1e6:.2f} MB, "
            f"schema motionkit.amp_dataset v1)", highlight=False)
    if ds.description:
        c.print(escape(ds.description), highlight=False)
    c.print(f"robot [bold]{escape(ds.robot)}[/bold], {ds.fps:g} Hz, history {ds.history} (t-{ds.history - 1}..t), "
            f"feature dim {ds.feature_dim}, one-hot {ds.one_hot_width}, AMP observation dim {ds.obs_dim} = "
            f"{ds.history} x {ds.feature_dim} + {ds.one_hot_width}", highlight=False)
    c.print(f"{ds.num_clips} clips, {ds.num_frames} frames ({ds.num_frames / ds.fps:.1f} s), {ds.num_windows} windows; "
            f"reference states qpos {ds.qpos.shape[1]}, qvel {ds.qvel.shape[1]}", highlight=False)
    c.print(_skills_table(ds))


def _clips_table(ds: Any) -> Any:
    """One row per packed clip: skill, frames, windows, the start of its sha256."""
    import numpy as np
    from rich.table import Table

    clips = Table(title="clips")
    for col in ("#", "clip", "skill", "frames", "windows", "sha256"):
        clips.add_column(col, justify="right" if col in ("#", "frames", "windows") else "left")
    wcount = np.bincount(ds.window_clip, minlength=ds.num_clips)
    for k, name in enumerate(ds.clip_names):
        clips.add_row(str(k), name, ds.skill_names[ds.clip_skill[k]], str(ds.clip_frames[k]), str(wcount[k]),
                      ds.clip_sha256[k][:12])
    return clips


def _layout_table(ds: Any) -> Any:
    """One row per feature group of a history step (and the window's one-hot): columns, unit, noise, statistics."""
    from rich.table import Table

    lay = Table(title="feature layout (one history step; the window repeats it for t-2, t-1, t, then the one-hot)")
    for col in ("group", "columns", "width", "unit", "frame", "noise cols", "mean |mean|", "mean std"):
        lay.add_column(col, justify="right" if col in ("width", "noise cols", "mean |mean|", "mean std") else "left")
    for g in ds.layout.groups:
        sl = g.slice
        lay.add_row(g.name, f"[{g.start}, {g.stop})", str(g.width), g.unit, g.frame,
                    str(int(ds.noise_columns[sl].sum())), f"{abs(ds.feature_mean[sl]).mean():.3f}",
                    f"{ds.feature_std[sl].mean():.3f}")
    if ds.one_hot_width:
        hd = ds.history * ds.feature_dim
        lay.add_row("one-hot (window only)", f"[{hd}, {ds.obs_dim})", str(ds.one_hot_width), "1", "-", "0", "-", "-")
    return lay


def _print_noise(c: Any, ds: Any) -> None:
    """The noise substitution: groups, distribution, columns, and the measured statistics of its joints."""
    from rich.markup import escape

    if not ds.noise:
        c.print("noise substitution: none", highlight=False)
        return
    n = ds.noise
    c.print(f"[bold]noise substitution[/bold]: groups {', '.join(n['groups'])} -> N(0, {n['sigma']:g}^2) "
            f"positions, seed {n['seed']}, correlation {n.get('correlation_s', 0):g} s; velocities: "
            f"{n.get('velocity', '')}", highlight=False)
    c.print(f"  {len(n['columns'])} columns: {escape(', '.join(n['columns']))}", highlight=False, soft_wrap=True)
    cols = ds.layout.joint_columns(n["joints"])
    msg = "  measured over all frames:"
    for gname, idx in cols.items():
        msg += f" {gname} mean {ds.feature_mean[idx].mean():+.4f}, std {ds.feature_std[idx].mean():.4f};"
    c.print(msg.rstrip(";"), highlight=False)


def _print_cycles(c: Any, ds: Any) -> None:
    """The [cycles] cut (MT datasets): its settings and each clip's segment; nothing without one."""
    from rich.markup import escape

    if not ds.cycles:
        return
    cy = ds.cycles
    c.print(f"[bold]cycles[/bold] (MT): every clip cut to its most periodic segment (min {cy['min_s']:g} s, "
            f"max {cy['max_s']:g} s, tolerance {cy['tolerance']:g})", highlight=False)
    for k in cy["clips"]:
        c.print(f"  {escape(k['clip'])}: frames [{k['start']}, {k['stop']}) of {k['frames']} "
                f"({k['period_s']:.2f} s), score {k['score']:.3f}, loop moves the root "
                f"({k['loop_displacement'][0]:+.2f}, {k['loop_displacement'][1]:+.2f}) m, "
                f"{math.degrees(k['loop_yaw']):+.1f} deg", highlight=False, soft_wrap=True)


def _columns_table(ds: Any) -> Any:
    """One row per feature column (``--columns``): mean, std, whether noise replaces it."""
    from rich.table import Table

    t = Table(title="feature columns")
    for col in ("#", "column", "mean", "std", "noise"):
        t.add_column(col, justify="right" if col in ("#", "mean", "std") else "left")
    for i, name in enumerate(ds.layout.column_names):
        t.add_row(str(i), name, f"{ds.feature_mean[i]:+.4f}", f"{ds.feature_std[i]:.4f}",
                  "yes" if ds.noise_columns[i] else "")
    return t


def _print_quality(c: Any, ds: Any) -> None:
    """The quality gate: the exclude-failed setting, the excluded clips and the packed clips that fail."""
    from rich.markup import escape

    q = ds.quality
    bad = q.get("failed_included", [])
    c.print(f"quality: exclude failed clips = {q.get('exclude_failed')}; {len(ds.excluded)} excluded; "
            f"{len(bad)} packed clips fail the checks", highlight=False)
    for e in ds.excluded:
        c.print(f"  [yellow]excluded[/yellow] {escape(e['clip'])} ({escape(e['skill'])}): "
                f"{escape('; '.join(e['reasons']))}", highlight=False, soft_wrap=True)
    for e in bad:
        c.print(f"  [red]packed although failing[/red] {escape(e['clip'])} ({escape(e['skill'])}): "
                f"{escape('; '.join(e['reasons']))}", highlight=False, soft_wrap=True)


def cmd_inspect(args: argparse.Namespace) -> int:
    """`motionkit inspect`: the summary, clips, feature layout, joints, noise, cycles, (columns,) quality and
    provenance of an AMP dataset, (then its spec)."""
    from rich.markup import escape

    from motionkit.dataset import read_dataset

    path = Path(args.dataset)
    ds = read_dataset(path)
    c = _console()
    _print_summary(c, ds, path)
    c.print(_clips_table(ds))
    c.print(_layout_table(ds))
    c.print(f"joints (actuator order): {escape(', '.join(ds.joints))}", highlight=False, soft_wrap=True)
    c.print(f"feet: {escape(', '.join(ds.feet_bodies))}; hands: {escape(', '.join(ds.hand_bodies) or 'none')}",
            highlight=False)
    _print_noise(c, ds)
    _print_cycles(c, ds)
    if args.columns:
        c.print(_columns_table(ds))
    _print_quality(c, ds)
    c.print(f"provenance: motionkit {escape(ds.motionkit_version)}, spec {escape(ds.spec_path or '(text)')}, "
            f"{ds.num_clips} clip sha256s (see the clips table)", highlight=False)
    if args.spec:
        c.print(escape(ds.spec_text), highlight=False)
    return 0

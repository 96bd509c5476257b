"""Batch retargeting: walk inputs, plan (clip, robot) jobs, run them with progress.

Outputs go to ``OUT/<robot>/<clip>.h5`` via an atomic rename. An existing
readable output is skipped (so an interrupted run resumes where it stopped)
unless ``force`` is set; an unreadable one (truncated, damaged) is redone. An
output that another process (a concurrent retarget into the same ``OUT``)
writes while this one works on it is a skip too. A failing clip is reported on
one line and does not stop the others; a full disk stops the run (the rest
are "not tried"); the caller exits non-zero if any failed.
"""

from __future__ import annotations


import multiprocessing as mp
import re
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from motionkit.errors import MotionkitError
from motionkit.manifest import Manifest

if TYPE_CHECKING:
    from motionkit.robot import RobotSpec


@dataclass(frozen=True)
class Job:
    bvh: Path
    robot: str
    clip: str
    skeleton: str | None
    skill: str
    frames: tuple[int, int] | None
    out: Path


@dataclass
class JobResult:
    job: Job
    status: str  # "ok" | "skipped" | "failed" | "disk full" (the run stops) | "not tried" (after a full disk)
    frames: int = 0
    seconds: float = 0.0
    fps: float = 0.0
    worst_residual: float = 0.0
    worst_penetration: float = 0.0
    worst_constraint: float = 0.0
    error: str = ""
    quality: str = ""  # "pass" / "FAIL: failed checks" when validated


def _clip_name(path: Path) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", path.stem).lower()


def find_bvh(paths: Iterable[str | Path]) -> list[Path]:
    """Files as given, directories walked for ``*.bvh`` (sorted). Missing paths are an error."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(x for x in p.rglob("*") if x.suffix.lower() == ".bvh" and x.is_file()))
        elif p.is_file():
            out.append(p)
        else:
            raise MotionkitError("no such file or directory", p)
    return out


def plan(
    paths: Iterable[str | Path],
    robots: list[str],
    out_dir: Path,
    manifest: Manifest,
    skeleton: str | None = None,
    skill: str | None = None,
) -> list[Job]:
    jobs = []
    files = find_bvh(paths)
    if not files:
        raise MotionkitError("no .bvh files found in the given paths")
    seen: dict[str, Path] = {}
    for f in files:
        entry = manifest.by_file(f)
        name = entry.name if entry else _clip_name(f)
        if name in seen and seen[name] != f.resolve():
            raise MotionkitError(f"two inputs map to clip name '{name}': {seen[name]} and {f}")
        seen[name] = f.resolve()
        for robot in robots:
            jobs.append(
                Job(
                    bvh=f,
                    robot=robot,
                    clip=name,
                    skeleton=skeleton or (entry.skeleton if entry else None),
                    skill=skill or (entry.skill if entry else ""),
                    frames=entry.frames if entry else None,
                    out=out_dir / robot / f"{name}.h5",
                )
            )
    return jobs


_SPECS: dict[str, RobotSpec] = {}  # robot name -> RobotSpec, loaded once per process (see robot_spec)


def robot_spec(name: str) -> RobotSpec:
    """The :class:`~motionkit.robot.RobotSpec` of robot ``name``, loaded once per process (with its compiled
    models) and shared by every job for that robot."""
    from motionkit.robot import RobotSpec

    if name not in _SPECS:
        _SPECS[name] = RobotSpec.load(name)
    return _SPECS[name]


def run_job(job: Job, solver: str, fps: float | None, force: bool, options: dict | None = None, validate: bool = False,
            progress=None) -> JobResult:
    """Retarget one job and write its clip. Never raises for bad input: returns a failed result."""
    from motionkit.clip import read_clip, write_clip
    from motionkit.errors import DiskFullError, OutputExistsError, SchemaError
    from motionkit.retarget.pipeline import retarget_clip

    if job.out.exists() and not force:
        try:  # an output cut short (kill, full disk, copy) or damaged is redone, a good one kept
            read_clip(job.out)
            return JobResult(job, "skipped")
        except SchemaError as e:
            force, redone = True, f"redone: the existing output was unreadable ({e.message})"
    else:
        redone = ""
    try:
        spec = robot_spec(job.robot)  # one spec (and compiled model) per robot and process
        clip, stats = retarget_clip(
            job.bvh, spec, solver=solver, fps=fps, skeleton=job.skeleton, frames=job.frames,
            clip_name=job.clip, skill=job.skill, progress=progress, solver_options=options,
        )
        try:
            write_clip(clip, job.out, force=force)
        except OutputExistsError:  # another process (a concurrent retarget) wrote it meanwhile: its output stands
            return JobResult(job, "skipped", error="written meanwhile by another process")
        quality = ""
        if validate:
            from motionkit.quality import evaluate_clip

            report = evaluate_clip(clip, spec)
            failed = [name for name, ok in report.checks.items() if not ok]
            quality = "pass" if report.passed else "FAIL: " + ", ".join(failed)
    except DiskFullError as e:
        return JobResult(job, "disk full", error=str(e))
    except MotionkitError as e:
        msg = str(e)
        if e.path is None:
            msg = f"{job.bvh}: {msg}"
        return JobResult(job, "failed", error=msg)
    return JobResult(
        job, "ok", frames=stats.frames, seconds=stats.seconds, fps=stats.fps,
        worst_residual=stats.worst_residual, worst_penetration=stats.worst_penetration,
        worst_constraint=stats.worst_constraint, quality=quality, error=redone,
    )


def _worker(args: tuple[Job, str, float | None, bool, dict | None, bool]) -> JobResult:
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    job, solver, fps, force, options, validate = args
    try:
        return run_job(job, solver, fps, force, options, validate)
    except Exception as e:  # a bug, not bad input: still report it against the file
        return JobResult(job, "failed", error=f"{job.bvh}: internal error: {e.__class__.__name__}: {e}")


class _NoBar:
    """The progress bar :func:`run` uses off a terminal: the calls it makes, doing nothing."""

    def add_task(self, description: str, total: int) -> int:
        return 0

    def update(self, task: int, description: str) -> None:
        pass

    def advance(self, task: int) -> None:
        pass


@contextmanager
def _progress_bar(console) -> Iterator:
    """A rich progress bar on ``console``, transient, and only on a terminal: the bar shows while clips run
    and leaves nothing behind, so that a bad input ends in its one error line. Off a terminal a
    :class:`_NoBar` (rich.progress is not imported for nothing)."""
    if not console.is_terminal:
        yield _NoBar()
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, console=console, transient=True) as bar:
        yield bar


def run(jobs: list[Job], solver: str = "mink", fps: float | None = None, force: bool = False, workers: int = 1,
        console=None, options: dict | None = None, validate: bool = False) -> list[JobResult]:
    """Run jobs with a rich progress bar; returns one result per job in order. ``fps`` None: each robot's
    control rate (see :func:`motionkit.retarget.pipeline.retarget_clip`)."""
    results: list[JobResult] = []
    if console is None:
        from rich.console import Console

        console = Console(stderr=True)
    with _progress_bar(console) as bar:
        task = bar.add_task("retarget", total=len(jobs))
        if workers <= 1:
            for job in jobs:
                bar.update(task, description=f"{job.robot}/{job.clip}")
                results.append(_worker((job, solver, fps, force, options, validate)))
                bar.advance(task)
                if results[-1].status == "disk full":  # every further clip would fail the same way
                    break
        else:
            from motionkit import import_mujoco_headless

            ctx = mp.get_context("spawn")
            with ctx.Pool(workers, initializer=import_mujoco_headless) as pool:
                for res in pool.imap(_worker, [(j, solver, fps, force, options, validate) for j in jobs]):
                    results.append(res)
                    bar.update(task, description=f"{res.job.robot}/{res.job.clip}")
                    bar.advance(task)
                    if res.status == "disk full":
                        pool.terminate()
                        break
    # both paths deliver results in job order (imap keeps it) and stop only early: the rest were not tried.
    # (The pool's results carry unpickled copies of the jobs, so the caller's own Job objects go back in.)
    results = [replace(r, job=j) for r, j in zip(results, jobs)]
    return results + [JobResult(j, "not tried") for j in jobs[len(results):]]

"""Run ``motionkit`` in this process and split its CPU and wall time into in-loop and the rest.

    python benchmarks/startup_probe.py [--profile FILE] [--json FILE] -- retarget CLIP --robot g1 --out DIR --force

The in-loop section is the one :func:`motionkit.retarget.pipeline.retarget_clip` times (both IK passes,
any collision repair, the post-processing). The probe sees its two ``time.perf_counter()`` calls through a
stand-in for the pipeline's ``time`` module and records the process CPU time (user+sys) at each. Nothing
else changes: the stand-in is put in place when ``batch.run_job`` is first called (the probe wraps it), so
the command imports what it imports in the order it does (``motionkit.retarget.batch`` is the one module
imported here first; the command imports it too).

Reported (one JSON object on stdout, or into ``--json``): ``cpu_total_s`` (the whole process, interpreter
start included, from ``resource.getrusage``), ``cpu_loop_s`` (summed over clips), ``cpu_first_s`` (before
the first clip's in-loop section: the fixed cost of a process), ``cpu_between_s`` (outside the loop after
the first clip's section, i.e. the later clips' own costs and the end of the run), the same in wall time
(``wall_*``, from the interpreter start as the kernel reports it), ``clips`` (timed sections) and ``frames``
(from the command's summary line; its table is not printed). The totals stop before the interpreter's
exit: benchmarks/bench_clean_clips.py takes them from outside (``os.wait4``). ``--profile`` writes a
cProfile (CPU-time clock) of everything before the first in-loop section (pstats format). Exits with the
command's status.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
import types

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _now() -> float:
    """Seconds since boot (the clock /proc/PID/stat counts a process's start in)."""
    return time.clock_gettime(time.CLOCK_BOOTTIME)


def _process_start() -> float:
    """When this process started, in :func:`_now` seconds (so the interpreter's start up counts; 10 ms ticks)."""
    with open(f"/proc/{os.getpid()}/stat") as f:
        ticks = int(f.read().rsplit(")", 1)[1].split()[19])
    return ticks / os.sysconf("SC_CLK_TCK")


class _Clock:
    """Stands in for the ``time`` module in motionkit.retarget.pipeline: records (wall, cpu) at every
    ``perf_counter()`` call, which the pipeline makes at the start and at the end of its timed section."""

    def __init__(self, profiler=None) -> None:
        self.marks: list[tuple[float, float]] = []
        self.profiler = profiler

    def perf_counter(self) -> float:
        if self.profiler is not None and not self.marks:
            self.profiler.disable()
        self.marks.append((_now(), _cpu()))
        return time.perf_counter()

    def __getattr__(self, name: str):
        return getattr(time, name)


def _with_clock(run_job, clock: _Clock):
    """``batch.run_job`` that first puts ``clock`` in the pipeline's place of ``time`` (run_job imports the
    pipeline itself, after the command has imported what it imports before its first clip)."""

    def run(*args, **kwargs):
        from motionkit.retarget import pipeline

        pipeline.time = types.SimpleNamespace(perf_counter=clock.perf_counter)
        return run_job(*args, **kwargs)

    return run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default=None, help="write a cProfile (pstats) of the part before the first solve")
    ap.add_argument("--json", default=None)
    ap.add_argument("argv", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    argv = args.argv[1:] if args.argv[:1] == ["--"] else args.argv
    t_start = _process_start()
    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile(time.process_time)  # CPU time: the machine is shared
        prof.enable()
    from motionkit import cli
    from motionkit.retarget import batch

    clock = _Clock(prof)
    batch.run_job = _with_clock(batch.run_job, clock)
    import contextlib
    import io
    import re

    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        rc = cli.main(argv)
    end_wall, end_cpu = _now(), _cpu()
    if prof is not None:
        prof.dump_stats(args.profile)
    m = clock.marks
    loops = [(m[i + 1][0] - m[i][0], m[i + 1][1] - m[i][1]) for i in range(0, len(m) - 1, 2)]
    first_wall, first_cpu = (m[0] if m else (end_wall, end_cpu))
    done = re.search(r"(\d+) clips, (\d+) frames", text.getvalue())  # the command's summary line
    out = {
        "rc": rc, "clips": len(loops), "frames": int(done.group(2)) if done else 0,
        "cpu_total_s": end_cpu, "cpu_loop_s": sum(c for _, c in loops), "cpu_first_s": first_cpu,
        "wall_total_s": end_wall - t_start, "wall_loop_s": sum(w for w, _ in loops),
        "wall_first_s": first_wall - t_start,
    }
    out["cpu_between_s"] = out["cpu_total_s"] - out["cpu_loop_s"] - out["cpu_first_s"]
    out["wall_between_s"] = out["wall_total_s"] - out["wall_loop_s"] - out["wall_first_s"]
    text = json.dumps(out)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    print(text, file=sys.__stdout__)
    sys.exit(rc)


if __name__ == "__main__":
    main()

"""BVH parse speed: a 10 000-frame file (the shipped SFU walk's 270 frames repeated) on one core.

    .venv/bin/python -m benchmarks.bench_bvh [--repeats 5]

Reports the median wall time of ``read_bvh`` over the repeats and frames per second, to stdout and to
benchmarks/results/bvh.md. Run it with nothing else heavy on the machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from motionkit.bvh import read_bvh  # noqa: E402
from motionkit.paths import raw_mocap_dir  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "bvh.md"


def long_file(directory: Path, frames: int = 10_000) -> Path:
    """The SFU walk's motion lines repeated to ``frames`` frames, under its own header."""
    text = (raw_mocap_dir() / "sfu" / "0005_Walking001.bvh").read_text()
    header, motion = text.split("MOTION")
    lines = [ln for ln in motion.splitlines()[3:] if ln.strip()]
    body = "\n".join((lines * (frames // len(lines) + 1))[:frames])
    p = directory / "long.bvh"
    p.write_text(f"{header}MOTION\nFrames: {frames}\nFrame Time: 0.008333\n{body}\n")
    return p


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        p = long_file(Path(d))
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            m = read_bvh(p, scale=0.0254, check_motion=False)
            times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    table = ("| frames | median parse s | frames/s |\n|---:|---:|---:|\n"
             f"| {m.num_frames} | {med:.3f} | {m.num_frames / med:,.0f} |\n")
    print(table)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("# BVH parse speed (benchmarks/bench_bvh.py, one core)\n\n" + table)


if __name__ == "__main__":
    main()

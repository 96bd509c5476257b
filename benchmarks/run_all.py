"""`make bench`: every benchmark in turn (each also writes benchmarks/results/*.md)."""

import sys

from benchmarks import bench_bvh, bench_env, bench_fit, bench_loader, bench_retarget, bench_solvers

if __name__ == "__main__":
    for bench in (bench_bvh, bench_retarget, bench_solvers, bench_loader, bench_env, bench_fit):
        print(f"\n== {bench.__name__}", flush=True)
        sys.argv = [bench.__name__]
        bench.main()

#!/usr/bin/env bash
# One-call GPU check of the MuJoCo Warp backend (issue 8), for a session lent a GPU machine; < 8 min.
#   bash benchmarks/gpu_check.sh            (repository root; PYTHON defaults to .venv/bin/python, else python3)
# Writes to $OUT (default runs/gpu_check): install.txt, throughput.md/.jsonl (G1, 1024 and 4096 envs, cuda,
# small and paper-size actor, C backend at 4096 for comparison), fit.log + fit/ (paper config on G1:
# 4096 envs x 32 steps, as many iterations as fit in 180 s).
# The machine reaches no package index: torch with CUDA, warp-lang 1.19 and mujoco-warp 4.0.0 must already be
# importable by $PYTHON (install.txt says which are missing); nothing is installed by this script.
set -u
OUT=${OUT:-runs/gpu_check}
mkdir -p "$OUT"
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
export OMP_NUM_THREADS=1
{
  date -u; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>&1
  "$PY" - <<'PY'
import importlib
for m in ("torch", "warp", "mujoco_warp", "mujoco", "array_api_compat"):
    try:
        mod = importlib.import_module(m); print(m, getattr(mod, "__version__", "?"))
    except Exception as e:
        print(m, "MISSING", e)
import torch
print("torch cuda", torch.cuda.is_available(), torch.version.cuda)
import warp as wp
wp.init(); print("warp cuda", wp.is_cuda_available())
PY
} > "$OUT/install.txt" 2>&1
cat "$OUT/install.txt"
# throughput: first call compiles the CUDA kernels (reported as first_step_s)
timeout 240 "$PY" -m benchmarks.bench_backends --robot g1 --backend warp --device cuda --envs 1024 4096 \
  --policy small --seconds 5 --max-steps 400 --json "$OUT/throughput.jsonl" | tee "$OUT/throughput.md"
timeout 90 "$PY" -m benchmarks.bench_backends --robot g1 --backend warp --device cuda --envs 4096 \
  --policy big --seconds 5 --max-steps 400 --json "$OUT/throughput.jsonl" | tee -a "$OUT/throughput.md"
timeout 60 "$PY" -m benchmarks.bench_backends --robot g1 --backend mujoco --envs 4096 --policy small \
  --seconds 5 --max-steps 20 --json "$OUT/throughput.jsonl" | tee -a "$OUT/throughput.md"
# a short paper-config training run on the GPU (stops itself after 180 s with a checkpoint)
timeout 240 "$PY" -m trainer.cli fit processed/g1/g1_paper.h5 --robot g1 --backend warp --device cuda \
  --set train.max_wall_s=180 --set train.log_every=1 --out "$OUT/fit" --force 2>&1 | tail -n 60 > "$OUT/fit.log"
cat "$OUT/fit.log"

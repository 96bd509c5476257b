"""The shipped checkpoint (models/bhl, an old-format config: positional reward-weight tuples) loads, evaluates,
runs a schedule and a policy check, and exports exactly as recorded: a regression reference for the
evaluation path.

First recorded at commit a4bf1bd (trainer code as at 1b77484, before the trainer redesign of issue 14) for
the session-3 policy; the redesign passed it unchanged at the merge (14fd08d). models/bhl was then replaced
by the session-4 policy (iteration 2400 of runs/s4_long, same old-format config) and the reference recorded
again, with the merged code, by ``PYTHONPATH=. python -m tests.test_reference_shipped --record``. Compared exactly (floats round-trip
through JSON); paths (which depend on the checkout) are left out. Same caveat as
tests/test_reference_log.py: another torch build or CPU may round differently.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

from motionkit.paths import PROJECT_ROOT

MODEL = PROJECT_ROOT / "models" / "bhl"
REFERENCE = Path(__file__).resolve().parent / "data" / "reference_shipped.json"
PATH_KEYS = {"checkpoint", "dataset", "file", "sha256", "rrd", "png"}


def _clean(x):
    """JSON-comparable: no paths, NaN as None, tuples as lists, numpy scalars as Python numbers."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items() if k not in PATH_KEYS}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, np.generic):
        return _clean(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else str(x)
    return x


def shipped_results(tmp: Path) -> dict:
    from trainer.evaluation.evaluate import evaluate_checkpoint
    from trainer.evaluation.policy import load_policy
    from trainer.export import export_policy
    from trainer.fit import rollout_stats
    from trainer.evaluation.schedule import Segment, run_schedule

    torch.set_num_threads(1)
    out = {"eval": evaluate_checkpoint(MODEL, episodes=2, steps=60, dr=True, seed=3)}
    out["rollout_stats"] = rollout_stats(MODEL / "latest.pt", MODEL / "dataset.h5", num_envs=4, steps=60, seed=5)
    policy = load_policy(MODEL)
    segs = [Segment(time_s=0.0, skill="walk", vx=0.6, vy=0.0), Segment(time_s=1.5, skill="jog", vx=1.0, vy=0.1)]
    out["schedule"] = run_schedule(policy, segs, 3.0, seed=2)
    model, side = export_policy(MODEL, "onnx", tmp / "policy.onnx")
    out["sidecar"] = json.loads(side.read_text())
    import onnxruntime as ort

    g = torch.Generator().manual_seed(0)
    x = torch.randn(16, policy.obs_dim, generator=g)
    sess = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    out["onnx_actions"] = sess.run(None, {sess.get_inputs()[0].name: x.numpy()})[0].astype(float)
    with torch.no_grad():
        out["torch_actions"] = policy.actor_critic.act_inference(x).double().numpy()
    return _clean(out)


def test_shipped_model_results_equal_reference(tmp_path):
    ref = json.loads(REFERENCE.read_text())
    got = json.loads(json.dumps(shipped_results(tmp_path)))
    for key in ref["results"]:
        assert got[key] == ref["results"][key], key
    assert got.keys() == ref["results"].keys()


def record() -> None:
    import subprocess
    import tempfile

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    with tempfile.TemporaryDirectory() as d:
        res = shipped_results(Path(d))
    REFERENCE.parent.mkdir(exist_ok=True)
    REFERENCE.write_text(json.dumps({"commit": commit, "results": res}) + "\n")


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python -m tests.test_reference_shipped --record")
    record()

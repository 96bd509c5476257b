"""`make demo`: the main job on the shipped data, stage by stage.

1. retarget every shipped clip (raw_mocap/, see clips.toml) to every robot -> processed/<robot>/*.h5
2. validate every clip: table, JSON report and PNG plots -> processed/reports/
3. view: one rerun recording with the paper's walk clip on every robot -> processed/reports/demo.rrd
4. pack the shipped dataset specs (datasets/*.toml) -> processed/<robot>/<name>.h5, and inspect each
5. a short CPU training run (trainer fit, small config) on the BHL dataset, its learning curves
   (trainer plot), and a rollout summary with a rerun recording and a PNG contact sheet
6. trainer eval of that run: the paper's metrics table and the mode-collapse matrix
7. trainer export of the policy to ONNX, checked against torch with onnxruntime -> runs/demo_bhl/policy.onnx

It lives in the trainer package (which builds on motionkit) because the data toolkit must not import
the trainer. Each stage is the command a user would type. The demo owns processed/ and
runs/demo_bhl/: it redoes their contents on every run.
"""

from __future__ import annotations

import shutil
import sys

from motionkit import cli
from trainer import cli as trainer_cli
from motionkit.paths import PROJECT_ROOT, processed_dir, raw_mocap_dir


def _stage(title: str, argv: list[str], allow_fail: bool = False) -> int:
    print(f"\n== {title}\n$ motionkit {' '.join(argv)}", flush=True)
    rc = cli.main(argv)
    if rc != 0 and not allow_fail:
        print(f"demo: stage '{title}' failed (exit {rc})", file=sys.stderr)
        sys.exit(rc)
    return rc


def _trainer(title: str, argv: list[str]) -> None:

    print(f"\n== {title}\n$ trainer {' '.join(argv)}", flush=True)
    rc = trainer_cli.main(argv)
    if rc != 0:
        print(f"demo: stage '{title}' failed (exit {rc})", file=sys.stderr)
        sys.exit(rc)


def main() -> None:
    out = processed_dir()
    reports = out / "reports"
    _stage("1. retarget every shipped clip to every robot",
           ["retarget", str(raw_mocap_dir()), "--robot", "all", "--out", str(out), "--workers", "2", "--force"])

    if reports.exists():
        shutil.rmtree(reports)
    _stage("2. validate every retargeted clip (fails are reported, not fatal here)",
           ["validate", str(out), "--report", str(reports / "quality.json"), "--plots", str(reports / "plots")],
           allow_fail=True)

    from motionkit.robot import available

    clips = [str(out / robot / "sfu_0005_walking001.h5") for robot in available()]
    _stage("3. one rerun recording: the SFU walk on every robot, source skeleton beside each",
           ["view", *clips, *sum((["--bvh", "auto"] for _ in clips), []), "--save", str(reports / "demo.rrd")])

    specs = sorted(str(p) for p in (PROJECT_ROOT / "datasets").glob("*.toml"))
    # All 60 shipped clips pass the default quality gate (README; 57 before the re-plant pass); a clip
    # that fails is left out of its dataset (and a skill left with no clip stops the demo here).
    _stage("4. pack the shipped dataset specs (clips that fail validation are excluded)",
           ["pack", *specs, "--force"])
    from motionkit.pack import DatasetSpec

    for spec in specs:
        ds = DatasetSpec.load(spec)
        _stage(f"   inspect {ds.name}", ["inspect", str(out / ds.robot / f"{ds.name}.h5")])

    run = PROJECT_ROOT / "runs" / "demo_bhl"
    dataset = out / "bhl" / "bhl_paper.h5"
    _trainer("5. a short CPU training run on the BHL dataset (small config, ~2 min)",
             ["fit", str(dataset), "--robot", "bhl", "--config", "small_cpu", "--iterations", "150",
              "--out", str(run), "--force"])
    _trainer("   its learning curves over wall time",
             ["plot", str(run), "--out", str(run / "curves.png"), "--force"])
    _trainer("   roll out the trained policy (rerun recording and PNG contact sheet of the first env)",
             ["rollout", str(run), str(dataset), "--envs", "8", "--steps", "300", "--rrd", str(run / "rollout.rrd"),
              "--png", str(run / "rollout.png"), "--png-every", "15", "--force"])
    _trainer("6. evaluate it: the paper's metrics (Table II / III layout) and the mode-collapse matrix",
             ["eval", str(run), "--dataset", str(dataset), "--episodes", "2", "--steps", "300",
              "--out", str(run / "eval"), "--force"])

    _trainer("7. export the policy to ONNX (with its JSON sidecar)",
             ["export", str(run), "--format", "onnx", "--out", str(run / "policy.onnx"), "--force"])
    from trainer.export import check_onnx

    chk = check_onnx(run, run / "policy.onnx")
    print(f"   onnxruntime vs torch on {chk['samples']:.0f} observations of a rollout: max |action difference| "
          f"{chk['max_abs_diff']:.1e} (actions up to {chk['max_abs_action']:.2f})", flush=True)
    if not chk["max_abs_diff"] <= 1e-4 * max(1.0, chk["max_abs_action"]):
        print("demo: the ONNX policy does not reproduce the torch policy", file=sys.stderr)
        sys.exit(1)

    shipped = PROJECT_ROOT / "models" / "bhl"
    shown = PROJECT_ROOT / "runs" / "demo_shipped_bhl"
    _trainer("8. the shipped BHL policy (models/bhl, trained with --config cpu) walking: recording and contact sheet",
             ["rollout", str(shipped), str(shipped / "dataset.h5"), "--skill", "walk", "--envs", "1", "--steps", "300",
              "--rrd", str(shown / "walk.rrd"), "--png", str(shown / "walk.png"), "--png-every", "15", "--force"])

    from motionkit.paths import tool_command

    print(f"\ndemo: clips in {out}/<robot>/, reports in {reports}/ "
          f"(quality.json, plots/, demo.rrd: open with `{tool_command('rerun')} {reports / 'demo.rrd'}`); "
          f"training run in {run}/ (latest.pt, resume.pt, log.jsonl, tb/, curves.png, rollout.rrd, rollout.png, eval/); "
          f"exported policy {run / 'policy.onnx'} (+ policy.onnx.json sidecar); the shipped policy walking: "
          f"{shown / 'walk.png'}, `{tool_command('rerun')} {shown / 'walk.rrd'}`")


if __name__ == "__main__":
    main()

"""``trainer export``: a checkpoint's policy as a self-contained ONNX or TorchScript file plus a JSON sidecar.

The exported network maps the *raw* policy observation ``(B, obs_dim)`` float32
to the deterministic action (the Gaussian's mean) ``(B, A)``: the running
observation normalisation of the checkpoint is baked in,
``clamp((obs - mean) / sqrt(var + eps), -clip, clip)`` with the statistics as
float32 constants (the same arithmetic as ``ActorCritic.act_inference``), then
the actor MLP. Input ``obs``, output ``action``.

The sidecar (``<model file>.json`` beside the model, e.g. ``policy.onnx.json``; also embedded, as the
ONNX metadata entry ``trainer.policy`` and the TorchScript extra file
``policy.json``) has what a robot-side runner needs besides the network:

* ``observation``: frame layout (orientation, ``q - q_nominal``, ``qdot``,
  previous action; start/stop columns), history length and order (oldest
  first, current step last; after a reset the first frame repeated with
  previous action 0), absolute slices of every history step, the target
  velocity and skill one-hot blocks (skill names in one-hot order);
* ``action``: actuator-order joint names, nominal pose, scale, clip, the
  low-pass filter constant, PD target limits and the formulas;
* ``pd``: per-joint ``kp``, ``kd`` and torque limits of the servos as simulated;
* ``control``: rate (30 Hz), physics timestep and substeps;
* ``reference`` (MT, motion-tracking policies only): the policy observation ends
  with the next reference frame's joint positions minus nominal (block
  ``reference_joint_pos``), so the sidecar carries the reference clips (actuated
  joint positions per frame, actuator order, of the packed dataset: the cut
  cycles of a ``[cycles]`` pack) and the rule to play them: from a clip's first
  frame at the episode's start, one frame per control step, looping.

Modules: ``network`` (the deployed module and its ONNX graph), ``sidecar`` (the JSON sidecar); this
package's functions write the files and check an ONNX export against torch.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

import numpy as np
import torch

from motionkit.errors import MotionkitError
from motionkit.fileio import atomic_output
from trainer.env import LocomotionEnv
from trainer.evaluation.policy import LoadedPolicy, load_eval_dataset, load_policy, make_env
from trainer.evaluation.report import default_out_dir
from trainer.export.network import DeployedPolicy, deployed_module, onnx_model  # noqa: F401
from trainer.export.sidecar import EXPORT_FORMAT, EXPORT_VERSION, policy_sidecar, reference_sidecar  # noqa: F401

FORMATS = ("onnx", "torchscript")


def export_env(policy: LoadedPolicy, dataset: str | Path | None = None) -> LocomotionEnv:
    """A one-simulation environment of the checkpoint's configuration (for layout, gains, nominal pose); an MT
    policy's with its reference clips, a reference-speed policy's with its skills' reference speeds (both from
    ``dataset`` or the checkpoint's)."""
    needs = policy.cfg.env.reference_tracking or policy.cfg.env.target_vx_mode == "reference"
    ds = load_eval_dataset(policy, dataset) if needs else None
    return make_env(policy, ds, 1, dr=False, seed=0, skills=policy.trained_skills)


def default_export_path(checkpoint_path: str | Path, fmt: str) -> Path:
    name = "policy.onnx" if fmt == "onnx" else "policy.torchscript.pt"
    return default_out_dir(checkpoint_path).parent / "export" / name


def sidecar_path(model_path: str | Path) -> Path:
    """``<model file>.json`` (``policy.onnx`` -> ``policy.onnx.json``)."""
    p = Path(model_path)
    return p.with_name(p.name + ".json")


def export_policy(checkpoint_path: str | Path, fmt: str = "onnx", out: str | Path | None = None,
                  force: bool = False, dataset: str | Path | None = None) -> tuple[Path, Path]:
    """Write the model (``fmt`` onnx | torchscript) and its JSON sidecar; returns both paths. ``dataset``: an MT
    policy's reference clips (default: the checkpoint's dataset)."""
    if fmt not in FORMATS:
        raise MotionkitError(f"--format must be one of {', '.join(FORMATS)}, not '{fmt}'")
    policy = load_policy(checkpoint_path)
    model_path = Path(out) if out is not None else default_export_path(checkpoint_path, fmt)
    side_path = sidecar_path(model_path)
    for p in (model_path, side_path):
        if p.exists() and not force:
            raise MotionkitError("output exists; use --force to overwrite", p)
    env = export_env(policy, dataset)
    module = deployed_module(policy)
    side = policy_sidecar(policy, env)
    side["network"]["file"] = model_path.name
    side["network"]["format"] = fmt
    text = json.dumps(side, indent=1, allow_nan=False)
    with atomic_output(model_path, force=force) as tmp:
        if fmt == "onnx":
            tmp.write_bytes(onnx_model(module, {"trainer.policy": text}).SerializeToString())
        else:
            with warnings.catch_warnings():  # torch.jit is deprecated upstream; TorchScript is still what libtorch loads
                warnings.simplefilter("ignore", DeprecationWarning)
                torch.jit.save(torch.jit.script(module), str(tmp), _extra_files={"policy.json": text})
    side["network"]["sha256"] = hashlib.sha256(model_path.read_bytes()).hexdigest()
    with atomic_output(side_path, force=force) as tmp:
        tmp.write_text(json.dumps(side, indent=1, allow_nan=False) + "\n")
    return model_path, side_path


@torch.no_grad()
def check_onnx(checkpoint_path: str | Path, model_path: str | Path, *, steps: int = 50, num_envs: int = 4,
               seed: int = 0) -> dict[str, float]:
    """Run the exported ONNX model with onnxruntime on observations of a rollout of the checkpoint's own
    policy and compare its actions with torch's (``act_inference``). Returns ``{"samples", "max_abs_diff",
    "max_abs_action"}``; the caller decides the tolerance."""
    import onnxruntime as ort

    policy = load_policy(checkpoint_path)
    env = make_env(policy, load_eval_dataset(policy, None), num_envs, dr=False, seed=seed,
                   skills=policy.trained_skills)
    obs, _ = env.reset()
    rows = []
    for _ in range(steps):
        rows.append(obs.clone())
        obs, *_ = env.step(policy.actor_critic.act_inference(obs))
    x = torch.cat(rows).float()
    ref = policy.actor_critic.act_inference(x).numpy()
    sess = ort.InferenceSession(str(model_path), providers=["CPUExecutionProvider"])
    got = sess.run(None, {sess.get_inputs()[0].name: x.numpy()})[0]
    return {"samples": float(x.shape[0]), "max_abs_diff": float(np.abs(got - ref).max()),
            "max_abs_action": float(np.abs(ref).max())}


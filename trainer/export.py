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
"""

from __future__ import annotations

import copy
import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from motionkit.errors import MotionkitError
from motionkit.fileio import atomic_output
from trainer.env import LocomotionEnv
from trainer.evaluation.policy import LoadedPolicy, load_eval_dataset, load_policy, make_env
from trainer.evaluation.report import default_out_dir
from trainer.evaluation.summary import reference_clips
from trainer.algorithms.normalizer import RunningMeanStd

EXPORT_FORMAT = "trainer.policy_export"
EXPORT_VERSION = 1
FORMATS = ("onnx", "torchscript")
ONNX_OPSET = 17
ORIENTATION_TEXT = {
    "quat_heading": "root quaternion wxyz with the heading (yaw) removed, sign chosen so that w >= 0",
    "quat_world": "root quaternion wxyz in the world frame, sign chosen so that w >= 0",
    "gravity": "unit gravity direction (0, 0, -1) expressed in the root body frame",
}


class DeployedPolicy(nn.Module):
    """``actor(clamp((obs - mean) / std, -clip, clip))``: the deterministic policy with its normalisation."""

    def __init__(self, actor: nn.Sequential, mean: torch.Tensor, std: torch.Tensor, clip: float | None):
        super().__init__()
        self.actor = actor
        self.register_buffer("obs_mean", mean.to(torch.float32).clone())
        self.register_buffer("obs_std", std.to(torch.float32).clone())
        self.clip = float(clip) if clip is not None else float("inf")

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = (obs - self.obs_mean) / self.obs_std
        x = torch.clamp(x, -self.clip, self.clip)
        return self.actor(x)


def deployed_module(policy: LoadedPolicy) -> DeployedPolicy:
    """The checkpoint's actor with its observation normaliser folded in (float32, CPU, eval mode)."""
    ac = policy.actor_critic
    norm = ac.obs_normalizer
    if isinstance(norm, RunningMeanStd):
        mean, std, clip = norm.mean.to(torch.float32), norm.std.to(torch.float32), norm.clip
    else:
        mean, std, clip = torch.zeros(ac.obs_dim), torch.ones(ac.obs_dim), None
    m = DeployedPolicy(copy.deepcopy(ac.actor).float(), mean, std, clip)
    return m.eval()


# --------------------------------------------------------------------------- ONNX (built from the weights)


def onnx_model(module: DeployedPolicy, metadata: dict[str, str] | None = None):
    """An ONNX graph of ``module`` built node by node (Sub, Div, Clip, Gemm and the activations)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    inits, nodes = [], []

    def const(name: str, value: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, dtype=np.float32), name))
        return name

    obs_dim = int(module.obs_mean.numel())
    nodes.append(helper.make_node("Sub", ["obs", const("obs_mean", module.obs_mean.numpy())], ["centered"]))
    nodes.append(helper.make_node("Div", ["centered", const("obs_std", module.obs_std.numpy())], ["normalized"]))
    x = "normalized"
    if np.isfinite(module.clip):
        nodes.append(helper.make_node("Clip", [x, const("clip_lo", np.array(-module.clip)),
                                               const("clip_hi", np.array(module.clip))], ["clipped"]))
        x = "clipped"
    layers = list(module.actor)
    out_dim = None
    for i, layer in enumerate(layers):
        y = "action" if i == len(layers) - 1 else f"h{i}"
        if isinstance(layer, nn.Linear):
            w, b = const(f"W{i}", layer.weight.detach().numpy()), const(f"b{i}", layer.bias.detach().numpy())
            nodes.append(helper.make_node("Gemm", [x, w, b], [y], transB=1))
            out_dim = layer.out_features
        elif isinstance(layer, nn.ELU):
            nodes.append(helper.make_node("Elu", [x], [y], alpha=float(layer.alpha)))
        elif isinstance(layer, nn.ReLU):
            nodes.append(helper.make_node("Relu", [x], [y]))
        elif isinstance(layer, nn.Tanh):
            nodes.append(helper.make_node("Tanh", [x], [y]))
        elif isinstance(layer, nn.SiLU):
            nodes.append(helper.make_node("Sigmoid", [x], [f"sig{i}"]))
            nodes.append(helper.make_node("Mul", [x, f"sig{i}"], [y]))
        else:
            raise MotionkitError(f"cannot export layer {layer.__class__.__name__} to ONNX")
        x = y
    if x != "action" or out_dim is None:
        raise MotionkitError("the actor must end with a linear layer")
    graph = helper.make_graph(
        nodes, "trainer_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", obs_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", out_dim])],
        initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
                              producer_name="motionkit-trainer")
    model.ir_version = min(model.ir_version, 9)  # readable by onnxruntime builds of the last years
    for k, v in (metadata or {}).items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.checker.check_model(model)
    return model


# --------------------------------------------------------------------------- sidecar


def _slice(name: str, start: int, width: int, **extra: Any) -> dict[str, Any]:
    return {"name": name, "start": int(start), "stop": int(start + width), **extra}


def policy_sidecar(policy: LoadedPolicy, env: LocomotionEnv) -> dict[str, Any]:
    """The runner-side description of the policy's interface (see the module docstring)."""
    cfg, lay, m = policy.cfg.env, env.layout, env.model
    A, H, pf = lay.num_actions, lay.history, lay.policy_frame
    ori = lay.orientation
    frame = [
        _slice("orientation", 0, ori, description=ORIENTATION_TEXT[cfg.base_orientation],
               mode=cfg.base_orientation),
        _slice("joint_pos", ori, A, description="q - q_nominal of the actuated joints (rad), actuator order"),
        _slice("joint_vel", ori + A, A, description="qdot of the actuated joints (rad/s), actuator order"),
        _slice("previous_action", ori + 2 * A, A,
               description="the previous step's raw action clipped to +-action.clip (0 after a reset)"),
    ]
    blocks = [_slice("history", 0, H * pf, description=f"{H} frames, oldest first, current step last")]
    blocks.append(_slice("target_velocity", H * pf, 2, columns=["vx", "vy"],
                         description="commanded base xy velocity in the heading (robot yaw) frame, m/s"))
    if lay.num_skills_obs:
        blocks.append(_slice("skill_one_hot", H * pf + 2, lay.num_skills_obs, columns=list(policy.skill_names),
                             description="1 at the commanded skill, 0 elsewhere"))
    if policy.cfg.env.reference_tracking:
        blocks.append(_slice("reference_joint_pos", H * pf + 2 + lay.num_skills_obs, A, columns=list(env.joints),
                             description="MT: joint positions of the tracked reference clip's next frame minus "
                                         "action.nominal (rad), actuator order; see `reference`"))
    lim = m.actuator_ctrllimited.astype(bool)
    force_lim = m.actuator_forcelimited.astype(bool)
    dt = env.control_dt
    return {
        "format": EXPORT_FORMAT,
        "version": EXPORT_VERSION,
        "robot": policy.robot.name,
        "checkpoint": str(policy.path),
        "iteration": policy.iteration,
        "mode": policy.cfg.train.mode,
        "skill_names": list(policy.skill_names),
        "trained_skills": [policy.skill_names[i] for i in policy.trained_skills],
        "network": {
            "input": {"name": "obs", "shape": ["batch", env.obs_dim], "dtype": "float32",
                      "note": "raw observation: the normalisation is part of the network"},
            "output": {"name": "action", "shape": ["batch", A], "dtype": "float32",
                       "note": "deterministic action (policy mean), before clipping"},
        },
        "control": {"rate_hz": 1.0 / dt, "dt_s": dt, "physics_timestep_s": policy.robot.timestep,
                    "substeps": int(policy.robot.substeps)},
        "observation": {
            "dim": env.obs_dim,
            "history": H,
            "history_order": "oldest first, current step last",
            "on_reset": "every history frame is the first frame (previous action 0); the filtered target "
                        "starts at the nominal pose",
            "frame_dim": pf,
            "frame": frame,
            "frames": [{"step": k - (H - 1), "start": k * pf, "stop": (k + 1) * pf} for k in range(H)],
            "blocks": blocks,
        },
        "action": {
            "dim": A,
            "joint_names": list(env.joints),
            "nominal": env.q_nominal.tolist(),
            "scale": cfg.action_scale,
            "clip": cfg.action_clip,
            "filter_alpha": cfg.action_filter_alpha,
            "target_lo": [float(x) if l else None for x, l in zip(m.actuator_ctrlrange[:, 0], lim)],
            "target_hi": [float(x) if l else None for x, l in zip(m.actuator_ctrlrange[:, 1], lim)],
            "formula": [
                "a = clip(action, -clip, clip)",
                "target_raw = nominal + scale * a",
                "target = filter_alpha * target_raw + (1 - filter_alpha) * target_previous  (once per control step)",
                "target = clamp(target, target_lo, target_hi)",
                "the next observation's previous_action is a",
            ],
        },
        "pd": {
            "kp": m.actuator_gainprm[:, 0].tolist(),
            "kd": (-m.actuator_biasprm[:, 2]).tolist(),
            "torque_limit": [float(max(abs(lo), abs(hi))) if fl else None
                             for (lo, hi), fl in zip(m.actuator_forcerange, force_lim)],
            "formula": "tau = clamp(kp * (target - q) - kd * qdot, -torque_limit, torque_limit), every physics step",
        },
        "normalization": {"baked_in": True, "clip": policy.cfg.policy.obs_clip if policy.cfg.policy.normalize_obs
                          else None},
        **({"reference": reference_sidecar(policy, env)} if policy.cfg.env.reference_tracking else {}),
    }


def reference_sidecar(policy: LoadedPolicy, env: LocomotionEnv) -> dict[str, Any]:
    """MT: the reference clips a runner plays into the ``reference_joint_pos`` block, and how."""
    ds = env.reference.dataset
    per_skill = reference_clips(ds, env.joints)  # (R, A) joint positions of each skill's clips, dataset order
    clips = []
    for sid, qs in enumerate(per_skill):
        names = [str(n) for n, k in zip(ds.clip_names, ds.clip_skill) if int(k) == sid]
        clips += [{"name": n, "skill": policy.skill_names[sid], "frames": len(q), "joint_pos": np.round(q, 6).tolist()}
                  for n, q in zip(names, qs)]
    return {
        "dataset": str(ds.path) if ds.path else ds.name,
        "fps": float(ds.fps),
        "cycles": bool(ds.cycles),
        "joint_names": list(env.joints),
        "rule": ["at the episode's start pick a clip of the commanded skill; k = 0 (its first frame)",
                 "every observation's reference_joint_pos = clip.joint_pos[(k + 1) mod clip.frames] - action.nominal",
                 "after every control step k = k + 1 (the clip loops at its end)",
                 "when the commanded skill changes: a clip of the new skill, k = 0"],
        "clips": clips,
    }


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

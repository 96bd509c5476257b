"""The exported network: the checkpoint's observation normaliser baked into the actor MLP, as a torch module
and as an ONNX graph."""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from motionkit.errors import MotionkitError
from trainer.algorithms.normalizer import RunningMeanStd
from trainer.evaluation.policy import LoadedPolicy

ONNX_OPSET = 17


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


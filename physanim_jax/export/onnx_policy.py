"""The deterministic policy as an ONNX graph: normaliser, MLP and action clip, nothing else.

Built node by node with `onnx.helper` from the trained arrays (no tracing, no converter), with
only operators every engine runtime has: Sub, Div, Clip, Gemm, Elu/Tanh/Relu/Sigmoid, Mul and
Identity. Opset 15 and IR version 8, so Unity Sentis / Inference Engine and Unreal NNE load it.

Flavours:
- "mlagents": Unity ML-Agents' contract. Input `obs_0` [batch, N_obs]; outputs
  `version_number` [1] = 3, `memory_size` [1] = 0, `continuous_actions` [batch, N_act],
  `continuous_action_output_shape` [1] = N_act and `deterministic_continuous_actions`
  [batch, N_act]. Both action outputs are the deterministic action (the clipped mean): the
  controller is meant to run without exploration noise.
- "plain": one input `obs` [batch, N_obs], one output `actions` [batch, N_act] (Unreal NNE binds
  every output, so it wants exactly one).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from physanim_jax.train import normalizer as norm_lib
from physanim_jax.train.config import PPOConfig

OPSET = 15
IR_VERSION = 8
FLAVOURS = ("mlagents", "plain")
ML_AGENTS_API_VERSION = 3.0


def _dense_layers(mlp_params: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """(kernel [in, out], bias [out]) per layer of `networks.MLP`, in order."""
    p = mlp_params["params"]
    names = sorted((k for k in p if k.startswith("hidden_")), key=lambda k: int(k.split("_")[1])) + ["out"]
    return [(np.asarray(p[n]["kernel"], np.float32), np.asarray(p[n]["bias"], np.float32)) for n in names]


def policy_to_onnx(
    params: Any, normalizer: norm_lib.NormalizerState, config: PPOConfig, flavour: str = "mlagents", name: str = "policy"
) -> onnx.ModelProto:
    """The deterministic policy `clip(MLP(clip((obs - mean) / std, -c, c)), -1, 1)` as ONNX.

    params: `networks.Params` (or anything with `.policy.mlp` holding the flax variables);
    normalizer: its `NormalizerState`; config: the run's `PPOConfig` (activation, normaliser).
    """
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")
    layers = _dense_layers(params.policy.mlp)
    n_obs, n_act = layers[0][0].shape[0], layers[-1][0].shape[1]
    inits: list[onnx.TensorProto] = []
    nodes: list[onnx.NodeProto] = []

    def const(key: str, value) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, np.float32), key))
        return key

    x_in = "obs_0" if flavour == "mlagents" else "obs"
    x = x_in
    if config.normalize_observations:
        mean = np.asarray(normalizer.mean, np.float32)
        std = np.asarray(norm_lib.std(normalizer), np.float32)
        nodes += [
            helper.make_node("Sub", [x, const("obs_mean", mean)], ["obs_centred"]),
            helper.make_node("Div", ["obs_centred", const("obs_std", std)], ["obs_scaled"]),
            helper.make_node(
                "Clip",
                ["obs_scaled", const("obs_low", -config.observation_clip), const("obs_high", config.observation_clip)],
                ["obs_normalised"],
            ),
        ]
        x = "obs_normalised"
    for i, (w, b) in enumerate(layers):
        out = f"layer{i}"
        nodes.append(helper.make_node("Gemm", [x, const(f"W{i}", w), const(f"b{i}", b)], [out]))
        x = out
        if i < len(layers) - 1:
            x = _activation(nodes, config.activation, x, f"act{i}")
    action = "deterministic_continuous_actions" if flavour == "mlagents" else "actions"
    nodes.append(helper.make_node("Clip", [x, const("action_low", -1.0), const("action_high", 1.0)], [action]))

    batch = "batch"
    outputs = [helper.make_tensor_value_info(action, TensorProto.FLOAT, [batch, n_act])]
    if flavour == "mlagents":
        nodes.append(helper.make_node("Identity", [action], ["continuous_actions"]))
        for key, value in (
            ("version_number", ML_AGENTS_API_VERSION),
            ("memory_size", 0.0),
            ("continuous_action_output_shape", float(n_act)),
        ):
            nodes.append(helper.make_node("Identity", [const(f"{key}_value", [value])], [key]))
        outputs = [
            helper.make_tensor_value_info("version_number", TensorProto.FLOAT, [1]),
            helper.make_tensor_value_info("memory_size", TensorProto.FLOAT, [1]),
            helper.make_tensor_value_info("continuous_actions", TensorProto.FLOAT, [batch, n_act]),
            helper.make_tensor_value_info("continuous_action_output_shape", TensorProto.FLOAT, [1]),
            outputs[0],
        ]
    graph = helper.make_graph(
        nodes, name, [helper.make_tensor_value_info(x_in, TensorProto.FLOAT, [batch, n_obs])], outputs, initializer=inits
    )
    model = helper.make_model(graph, producer_name="physanim-jax", opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model, full_check=True)
    return model


def _activation(nodes: list, name: str, x: str, out: str) -> str:
    if name == "elu":
        nodes.append(helper.make_node("Elu", [x], [out], alpha=1.0))
    elif name == "tanh":
        nodes.append(helper.make_node("Tanh", [x], [out]))
    elif name == "relu":
        nodes.append(helper.make_node("Relu", [x], [out]))
    elif name == "swish":  # x * sigmoid(x): opset 15 has no Swish
        nodes += [helper.make_node("Sigmoid", [x], [f"{out}_gate"]), helper.make_node("Mul", [x, f"{out}_gate"], [out])]
    else:
        raise ValueError(f"no ONNX mapping for activation {name!r}")
    return out

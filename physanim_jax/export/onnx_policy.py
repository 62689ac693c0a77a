"""The deterministic policy as an ONNX graph: normaliser, MLP and action clip, nothing else.

Built node by node with `onnx.helper` from the trained arrays (no tracing, no converter), with
only operators every engine runtime has: Sub, Div, Clip, Gemm, Elu/Tanh/Relu/Sigmoid, Mul and
Identity. Opset 15 and IR version 8, so Unity Sentis / Inference Engine and Unreal NNE load it.

Flavours (their input and output names are `GRAPH_IO`'s, which the sidecar reads too):
- "mlagents": Unity ML-Agents' contract. Input `obs_0` [batch, N_obs]; outputs
  `version_number` [1] = 3, `memory_size` [1] = 0, `continuous_actions` [batch, N_act],
  `continuous_action_output_shape` [1] = N_act and `deterministic_continuous_actions`
  [batch, N_act]. Both action outputs are the deterministic action (the clipped mean): the
  controller is meant to run without exploration noise.
- "plain": one input `obs` [batch, N_obs], one output `actions` [batch, N_act] (Unreal NNE binds
  every output, so it wants exactly one).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from physanim_jax.train import normalizer as norm_lib
from physanim_jax.train.activations import ACTIVATIONS
from physanim_jax.train.config import PPOConfig

OPSET = 15
IR_VERSION = 8
ML_AGENTS_API_VERSION = 3.0


class Output(NamedTuple):
    """One graph output. constant: None for the action [batch, N_act], else its value [1] as a
    function of N_act."""

    name: str
    constant: Callable[[int], float] | None = None


class GraphIO(NamedTuple):
    """A flavour's names, read by the graph writer and the sidecar: input [batch, N_obs]; outputs
    in the graph's order; action: the output the clipped mean is written to (the other action
    outputs are copies of it)."""

    input: str
    outputs: tuple[Output, ...]
    action: str


GRAPH_IO = {
    "mlagents": GraphIO(
        "obs_0",
        (
            Output("version_number", lambda n_act: ML_AGENTS_API_VERSION),
            Output("memory_size", lambda n_act: 0.0),
            Output("continuous_actions"),
            Output("continuous_action_output_shape", float),
            Output("deterministic_continuous_actions"),
        ),
        "deterministic_continuous_actions",
    ),
    "plain": GraphIO("obs", (Output("actions"),), "actions"),
}
FLAVOURS = tuple(GRAPH_IO)


def _dense_layers(mlp_params: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """(kernel [in, out], bias [out]) per layer of `networks.MLP`, in order."""
    p = mlp_params["params"]
    names = sorted((k for k in p if k.startswith("hidden_")), key=lambda k: int(k.split("_")[1])) + ["out"]
    return [(np.asarray(p[n]["kernel"], np.float32), np.asarray(p[n]["bias"], np.float32)) for n in names]


def policy_to_onnx(
    params: Any,
    normalizer: norm_lib.NormalizerState,
    config: PPOConfig,
    flavour: str = "mlagents",
    name: str = "policy",
    metadata: dict[str, str] | None = None,
) -> onnx.ModelProto:
    """The deterministic policy `clip(MLP(clip((obs - mean) / std, -c, c)), -1, 1)` as ONNX.

    params: `networks.Params` (or anything with `.policy.mlp` holding the flax variables);
    normalizer: its `NormalizerState`; config: the run's `PPOConfig` (activation, normaliser);
    metadata: the model's `metadata_props` (string keys and values).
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

    io = GRAPH_IO[flavour]
    x_in = io.input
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
    nodes.append(helper.make_node("Clip", [x, const("action_low", -1.0), const("action_high", 1.0)], [io.action]))
    # The copies of the action first, then the constants (the order the graph has always had).
    for o in io.outputs:
        if o.constant is None and o.name != io.action:
            nodes.append(helper.make_node("Identity", [io.action], [o.name]))
    for o in io.outputs:
        if o.constant is not None:
            nodes.append(helper.make_node("Identity", [const(f"{o.name}_value", [o.constant(n_act)])], [o.name]))
    outputs = [
        helper.make_tensor_value_info(o.name, TensorProto.FLOAT, ["batch", n_act] if o.constant is None else [1]) for o in io.outputs
    ]
    graph = helper.make_graph(
        nodes, name, [helper.make_tensor_value_info(x_in, TensorProto.FLOAT, ["batch", n_obs])], outputs, initializer=inits
    )
    model = helper.make_model(graph, producer_name="physanim-jax", opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = IR_VERSION
    if metadata:
        helper.set_model_props(model, metadata)
    onnx.checker.check_model(model, full_check=True)
    return model


def _activation(nodes: list, name: str, x: str, out: str) -> str:
    """Append the ONNX nodes of activation `name` (`train.activations`) from `x` to `out`."""
    if name not in ACTIVATIONS:
        raise ValueError(f"no ONNX mapping for activation {name!r}")
    for node in ACTIVATIONS[name].onnx:
        inputs = [x if i == "x" else f"{out}_{i}" for i in node.inputs]
        nodes.append(helper.make_node(node.op, inputs, [f"{out}_{node.output}" if node.output else out], **dict(node.attributes)))
    return out

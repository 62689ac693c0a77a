"""The hidden activations, each once: its JAX function (training) and its ONNX node recipe
(export). `PPOConfig` accepts exactly these names.

A module of its own, importing only JAX: `train.config` checks the names and `export.onnx_policy`
reads the recipes without importing flax or the networks (which import the config); the recipes
are plain data so training never needs `onnx`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp


class OnnxNode(NamedTuple):
    """One ONNX node of a recipe. inputs: "x" (the activation's input) or an earlier node's
    `output`; output: "" for the activation's result, else a name for an intermediate;
    attributes: (name, value) pairs."""

    op: str
    inputs: tuple[str, ...] = ("x",)
    output: str = ""
    attributes: tuple[tuple[str, float], ...] = ()


class Activation(NamedTuple):
    """fn: the JAX function, elementwise; onnx: the nodes computing it, in order."""

    fn: Callable[[jax.Array], jax.Array]
    onnx: tuple[OnnxNode, ...]


ACTIVATIONS: dict[str, Activation] = {
    "elu": Activation(jax.nn.elu, (OnnxNode("Elu", attributes=(("alpha", 1.0),)),)),
    "tanh": Activation(jnp.tanh, (OnnxNode("Tanh"),)),
    "relu": Activation(jax.nn.relu, (OnnxNode("Relu"),)),
    # x * sigmoid(x): opset 15 has no Swish.
    "swish": Activation(jax.nn.swish, (OnnxNode("Sigmoid", output="gate"), OnnxNode("Mul", ("x", "gate")))),
}

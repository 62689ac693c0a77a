"""The ONNX graph's names are `GRAPH_IO`'s, each flavour's in its declared order, and each
activation's nodes are its table recipe."""

import jax
import pytest

from physanim_jax.export.onnx_policy import FLAVOURS, GRAPH_IO, policy_to_onnx
from physanim_jax.train import normalizer
from physanim_jax.train.activations import ACTIVATIONS
from physanim_jax.train.config import PPOConfig
from physanim_jax.train.networks import make_networks

N_OBS, N_ACT = 7, 3


def _model(flavour: str, activation: str = "elu"):
    config = PPOConfig(policy_hidden=(8,), value_hidden=(4,), activation=activation)
    params = make_networks(N_OBS, N_ACT, config).init(jax.random.key(0))
    return policy_to_onnx(params, normalizer.init(N_OBS), config, flavour)


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_graph_names_are_the_declared_ones(flavour):
    io = GRAPH_IO[flavour]
    graph = _model(flavour).graph
    assert [i.name for i in graph.input] == [io.input]
    assert [o.name for o in graph.output] == [o.name for o in io.outputs]
    (clip,) = [n for n in graph.node if n.op_type == "Clip" and n.output[0] == io.action]
    assert clip.input[0] == "layer1"  # the action is the clipped last layer; the rest copy it or are constants


@pytest.mark.parametrize("activation", sorted(ACTIVATIONS))
def test_activation_nodes_follow_the_recipe(activation):
    graph = _model("plain", activation).graph
    ops = [n.op_type for n in graph.node if n.op_type not in ("Sub", "Div", "Clip", "Gemm")]
    assert ops == [node.op for node in ACTIVATIONS[activation].onnx]

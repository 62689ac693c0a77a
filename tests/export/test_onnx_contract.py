"""What the engines load: the ML-Agents flavour's exact inputs and outputs (names, shapes,
dtypes, constant values), the plain flavour's single input and output, and the graph's
portability (checker, opset <= 15, IR 8, only the operators every runtime has)."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import TensorProto

from physanim_jax.export.onnx_policy import FLAVOURS, policy_to_onnx

ALLOWED_OPS = {"Sub", "Div", "Clip", "Gemm", "Elu", "Tanh", "Relu", "Sigmoid", "Mul", "Identity"}
MLAGENTS_OUTPUTS = [
    "version_number",
    "memory_size",
    "continuous_actions",
    "continuous_action_output_shape",
    "deterministic_continuous_actions",
]


@pytest.fixture(scope="module", params=FLAVOURS)
def flavour(request) -> str:
    return request.param


@pytest.fixture(scope="module")
def model(policy, flavour) -> onnx.ModelProto:
    return policy_to_onnx(policy.params, policy.normalizer, policy.config.ppo, flavour)


@pytest.fixture(scope="module")
def exported(policy, run_dir, flavour, tmp_path_factory) -> onnx.ModelProto:
    """The file `export_policy` writes, read back."""
    from physanim_jax.export.policy import export_policy

    onnx_path, _ = export_policy(run_dir, tmp_path_factory.mktemp("contract") / "policy.onnx", flavour=flavour)
    return onnx.load(str(onnx_path))


def dims(value_info) -> list:
    return [d.dim_param if d.HasField("dim_param") else d.dim_value for d in value_info.type.tensor_type.shape.dim]


def sizes(policy) -> tuple[int, int]:
    return policy.character.observation_size, policy.character.action_size


def test_checker_full(model, exported):
    onnx.checker.check_model(model, full_check=True)
    onnx.checker.check_model(exported, full_check=True)


def test_opset_and_ir_version(model, exported):
    for m in (model, exported):
        assert m.ir_version == 8
        assert len(m.opset_import) == 1
        (op,) = m.opset_import
        assert op.domain in ("", "ai.onnx")
        assert op.version <= 15


def test_only_allowed_operators(model, exported):
    for m in (model, exported):
        ops = {n.op_type for n in m.graph.node}
        assert ops <= ALLOWED_OPS, ops - ALLOWED_OPS
        assert all(n.domain in ("", "ai.onnx") for n in m.graph.node)
        assert not any(n.op_type == "Constant" for n in m.graph.node)


def test_exported_file_is_the_same_graph(model, exported):
    """export_policy writes exactly what policy_to_onnx builds (same nodes, same weights)."""
    assert [(n.op_type, list(n.input), list(n.output)) for n in model.graph.node] == [
        (n.op_type, list(n.input), list(n.output)) for n in exported.graph.node
    ]
    ours = {t.name: onnx.numpy_helper.to_array(t) for t in model.graph.initializer}
    theirs = {t.name: onnx.numpy_helper.to_array(t) for t in exported.graph.initializer}
    assert ours.keys() == theirs.keys()
    for k, value in ours.items():
        np.testing.assert_array_equal(value, theirs[k])


def test_everything_is_float32(model):
    g = model.graph
    for vi in list(g.input) + list(g.output):
        assert vi.type.tensor_type.elem_type == TensorProto.FLOAT, vi.name
    for t in g.initializer:
        assert t.data_type == TensorProto.FLOAT, t.name


def test_initialisers_are_not_graph_inputs(model):
    """Engines treat every graph input as something to feed; the weights must not be inputs."""
    inits = {t.name for t in model.graph.initializer}
    assert not inits & {i.name for i in model.graph.input}


def test_declared_shapes_survive_strict_shape_inference(model):
    """The declared output shapes agree with what the operators produce."""
    inferred = onnx.shape_inference.infer_shapes(model, check_type=True, strict_mode=True, data_prop=True)
    by_name = {vi.name: vi for vi in list(inferred.graph.output) + list(inferred.graph.value_info)}
    for out in model.graph.output:
        assert dims(by_name[out.name]) == dims(out)


def test_mlagents_contract(policy, env_obs, far_obs, onnx_runner):
    n_obs, n_act = sizes(policy)
    m = policy_to_onnx(policy.params, policy.normalizer, policy.config.ppo, "mlagents")
    (inp,) = m.graph.input
    assert inp.name == "obs_0"
    assert dims(inp) == ["batch", n_obs]
    assert sorted(o.name for o in m.graph.output) == sorted(MLAGENTS_OUTPUTS)
    assert len(m.graph.output) == 5
    declared = {o.name: dims(o) for o in m.graph.output}
    assert declared["version_number"] == [1]
    assert declared["memory_size"] == [1]
    assert declared["continuous_action_output_shape"] == [1]
    assert declared["continuous_actions"] == ["batch", n_act]
    assert declared["deterministic_continuous_actions"] == ["batch", n_act]

    for obs in (env_obs[:1], np.concatenate([env_obs, far_obs])):
        out = onnx_runner(m, obs)
        assert set(out) == set(MLAGENTS_OUTPUTS)
        for name, value in out.items():
            assert value.dtype == np.float32, name
        np.testing.assert_array_equal(out["version_number"], np.array([3.0], np.float32))
        np.testing.assert_array_equal(out["memory_size"], np.array([0.0], np.float32))
        np.testing.assert_array_equal(out["continuous_action_output_shape"], np.array([float(n_act)], np.float32))
        for name in ("continuous_actions", "deterministic_continuous_actions"):
            a = out[name]
            assert a.shape == (obs.shape[0], n_act)
            assert np.all(np.isfinite(a)) and np.all(a >= -1.0) and np.all(a <= 1.0)


def test_plain_contract(policy, env_obs, far_obs, onnx_runner):
    n_obs, n_act = sizes(policy)
    m = policy_to_onnx(policy.params, policy.normalizer, policy.config.ppo, "plain")
    (inp,) = m.graph.input
    (out,) = m.graph.output
    assert (inp.name, dims(inp)) == ("obs", ["batch", n_obs])
    assert (out.name, dims(out)) == ("actions", ["batch", n_act])
    result = onnx_runner(m, np.concatenate([env_obs, far_obs]))
    assert list(result) == ["actions"]
    a = result["actions"]
    assert a.dtype == np.float32 and a.shape == (128, n_act)
    assert np.all(a >= -1.0) and np.all(a <= 1.0)


def test_wrong_observation_width_is_rejected(model, policy):
    """A runtime refuses an observation of the wrong size (the declared width is enforced)."""
    import onnxruntime as ort

    n_obs, _ = sizes(policy)
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    with pytest.raises(Exception, match="(?i)dim|shape|dimension"):
        session.run(None, {session.get_inputs()[0].name: np.zeros((2, n_obs + 1), np.float32)})

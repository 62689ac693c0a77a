"""The exported graph computes the JAX deterministic policy: onnxruntime's actions equal
`make_policy(..., deterministic=True)` within 1e-5, for a trained checkpoint (real environment
observations and far-out ones that hit both Clip nodes), every activation, with and without the
normaliser, and any number of hidden layers."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.export.onnx_policy import FLAVOURS, policy_to_onnx
from physanim_jax.train import normalizer
from physanim_jax.train.config import ACTIVATIONS, PPOConfig
from physanim_jax.train.networks import Params, PolicyParams, make_networks

TOL = 1e-5
ACTION_OUTPUT = {"mlagents": "deterministic_continuous_actions", "plain": "actions"}


def action_of(outputs: dict, flavour: str) -> np.ndarray:
    return outputs[ACTION_OUTPUT[flavour]]


def scaled_output_layer(params: Params, factor: float) -> Params:
    """The same network with its last policy layer scaled: actions beyond [-1, 1] before the clip."""
    mlp = params.policy.mlp
    out = dict(mlp["params"]["out"])
    out["kernel"] = np.asarray(out["kernel"]) * factor
    out["bias"] = np.asarray(out["bias"]) * factor
    mlp = {**mlp, "params": {**mlp["params"], "out": out}}
    return Params(PolicyParams(mlp, params.policy.log_std), params.value)


def saturating(networks, params, norm, obs, target: float = 4.0) -> Params:
    """`params` with the output layer scaled so the largest pre-clip action is `target`: many
    actions beyond [-1, 1] (the Clip matters) while float32 rounding stays far below 1e-5."""
    mean, _ = networks.policy(params, norm, jnp.asarray(obs))
    return scaled_output_layer(params, target / float(jnp.max(jnp.abs(mean))))


def assert_parity(onnx_runner, reference_actions, networks, params, norm, config, obs, flavour):
    model = policy_to_onnx(params, norm, config, flavour)
    got = action_of(onnx_runner(model, obs), flavour)
    want = reference_actions(networks, params, norm, obs)
    assert got.dtype == np.float32
    assert got.shape == want.shape == (obs.shape[0], networks.action_size)
    err = float(np.max(np.abs(got - want)))
    assert err <= TOL, f"max |onnx - jax| = {err:.3g}"
    return got, want


# --- the trained checkpoint --------------------------------------------------------------


def test_loaded_policy_is_the_trained_one(policy, trained):
    """load_policy restores the final training state's policy and normaliser (not the value
    network, not another step's arrays)."""
    assert policy.step == trained.env_steps
    want = jax.tree.leaves((trained.state.params, trained.state.normalizer))
    got = jax.tree.leaves((policy.params, policy.normalizer))
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_trained_normaliser_has_statistics(policy):
    """The parity tests below are only meaningful with a non-trivial normaliser."""
    norm = policy.normalizer
    assert float(norm.count) > 0
    std = np.asarray(normalizer.std(normalizer.NormalizerState(*(jnp.asarray(a) for a in norm))))
    assert np.any(np.abs(np.asarray(norm.mean)) > 1e-3)
    assert np.any(np.abs(std - 1.0) > 1e-2)


@pytest.mark.parametrize("flavour", FLAVOURS)
@pytest.mark.parametrize("batch", [1, 64])
@pytest.mark.parametrize("which", ["env", "far"])
def test_trained_policy_parity(policy, env_obs, far_obs, onnx_runner, reference_actions, flavour, batch, which):
    obs = (env_obs if which == "env" else far_obs)[:batch]
    got, _ = assert_parity(
        onnx_runner, reference_actions, policy.networks, policy.params, policy.normalizer, policy.config.ppo, obs, flavour
    )
    assert np.all(got >= -1.0) and np.all(got <= 1.0)


def test_far_observations_hit_the_observation_clip(policy, far_obs):
    """Sanity of the fixture: the far-out observations normalise beyond the clip."""
    norm = normalizer.NormalizerState(*(jnp.asarray(a) for a in policy.normalizer))
    z = np.asarray((far_obs - norm.mean) / normalizer.std(norm))
    assert np.mean(np.abs(z) > policy.config.ppo.observation_clip) > 0.5


def test_normaliser_is_in_the_graph(policy, far_obs, onnx_runner, reference_actions):
    """The exported graph uses the checkpoint's statistics, not fresh ones: a policy with a
    fresh normaliser gives other actions, and the graph matches only the trained one."""
    fresh = normalizer.init(policy.character.observation_size)
    model = policy_to_onnx(policy.params, policy.normalizer, policy.config.ppo, "plain")
    got = onnx_runner(model, far_obs)["actions"]
    trained = reference_actions(policy.networks, policy.params, policy.normalizer, far_obs)
    untrained = reference_actions(policy.networks, policy.params, fresh, far_obs)
    assert np.max(np.abs(trained - untrained)) > 100 * TOL
    np.testing.assert_allclose(got, trained, atol=TOL, rtol=0)


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_trained_policy_parity_with_saturated_actions(policy, env_obs, far_obs, onnx_runner, reference_actions, flavour):
    """The trained network with its output layer scaled up: the action Clip is exercised."""
    obs = np.concatenate([env_obs, far_obs])
    params = saturating(policy.networks, policy.params, policy.normalizer, obs)
    got, want = assert_parity(
        onnx_runner, reference_actions, policy.networks, params, policy.normalizer, policy.config.ppo, obs, flavour
    )
    assert np.mean(np.abs(want) == 1.0) > 0.1, "the clip is not exercised"
    assert np.any(np.abs(want) < 1.0), "everything saturated"
    assert np.all(np.abs(got) <= 1.0)


def test_mlagents_action_outputs_agree(policy, env_obs, far_obs, onnx_runner):
    model = policy_to_onnx(policy.params, policy.normalizer, policy.config.ppo, "mlagents")
    out = onnx_runner(model, np.concatenate([env_obs, far_obs]))
    np.testing.assert_array_equal(out["continuous_actions"], out["deterministic_continuous_actions"])


def test_batch_rows_are_independent(policy, env_obs, far_obs, onnx_runner):
    """Row i of a batch of 64 equals running row i alone (no cross-batch mixing)."""
    model = policy_to_onnx(policy.params, policy.normalizer, policy.config.ppo, "plain")
    obs = np.concatenate([env_obs[:32], far_obs[:32]])
    batch = onnx_runner(model, obs)["actions"]
    for i in (0, 17, 40, 63):
        single = onnx_runner(model, obs[i : i + 1])["actions"]
        np.testing.assert_allclose(single[0], batch[i], atol=1e-6, rtol=0)


# --- small hand-made networks: every activation, normaliser on and off --------------------

N_OBS, N_ACT = 11, 5


def hand_normaliser(rng: np.random.Generator) -> normalizer.NormalizerState:
    """count 50, assorted means, variances from tiny (the std floor applies) to large."""
    count = 50.0
    mean = rng.normal(0.0, 3.0, N_OBS)
    var = rng.uniform(0.05, 30.0, N_OBS)
    var[:2] = 1e-7  # std floored at STD_EPS
    return normalizer.NormalizerState(jnp.float32(count), jnp.asarray(mean, jnp.float32), jnp.asarray(var * count, jnp.float32))


def small_net(activation: str, normalize: bool, hidden=(16, 12), seed: int = 0):
    config = PPOConfig(policy_hidden=hidden, value_hidden=(8,), activation=activation, normalize_observations=normalize)
    networks = make_networks(N_OBS, N_ACT, config)
    params = networks.init(jax.random.key(seed))
    return config, networks, params


@pytest.mark.parametrize("activation", ACTIVATIONS)
@pytest.mark.parametrize("normalize", [True, False])
@pytest.mark.parametrize("flavour", FLAVOURS)
def test_activation_parity(onnx_runner, reference_actions, activation, normalize, flavour):
    rng = np.random.default_rng(3)
    config, networks, params = small_net(activation, normalize)
    norm = hand_normaliser(rng)
    std = np.asarray(normalizer.std(norm))
    near = np.asarray(norm.mean) + std * rng.normal(0.0, 1.0, (32, N_OBS))
    far = np.asarray(norm.mean) + std * rng.uniform(-20.0, 20.0, (32, N_OBS))
    obs = np.concatenate([near, far]).astype(np.float32)
    saturated = saturating(networks, params, norm, obs)
    for p in (params, saturated):
        assert_parity(onnx_runner, reference_actions, networks, p, norm, config, obs, flavour)  # batch 64
        assert_parity(onnx_runner, reference_actions, networks, p, norm, config, obs[40:41], flavour)  # batch 1, far out
    # The scaled network saturates: the action clip is exercised for this activation.
    want = reference_actions(networks, saturated, norm, obs)
    assert np.mean(np.abs(want) == 1.0) > 0.05


@pytest.mark.parametrize("activation", ACTIVATIONS)
def test_activation_graph_ops(activation):
    """Each activation maps to its own operator(s), and nothing else changes."""
    config, _, params = small_net(activation, True)
    ops = [n.op_type for n in policy_to_onnx(params, normalizer.init(N_OBS), config, "plain").graph.node]
    expected = {"elu": ["Elu"], "tanh": ["Tanh"], "relu": ["Relu"], "swish": ["Sigmoid", "Mul"]}[activation]
    act_ops = [o for o in ops if o not in ("Sub", "Div", "Clip", "Gemm")]
    assert act_ops == expected * 2  # two hidden layers


@pytest.mark.parametrize("normalize", [True, False])
def test_normalize_observations_false_has_no_normaliser(normalize):
    config, _, params = small_net("elu", normalize)
    ops = [n.op_type for n in policy_to_onnx(params, hand_normaliser(np.random.default_rng(0)), config, "plain").graph.node]
    assert ops.count("Clip") == (2 if normalize else 1)
    assert ("Sub" in ops) == normalize and ("Div" in ops) == normalize


def test_normalize_false_ignores_the_statistics(onnx_runner, reference_actions):
    """With normalize_observations=False the normaliser's statistics must not leak in."""
    rng = np.random.default_rng(5)
    config, networks, params = small_net("tanh", False)
    obs = rng.normal(0.0, 3.0, (64, N_OBS)).astype(np.float32)
    a = onnx_runner(policy_to_onnx(params, hand_normaliser(rng), config, "plain"), obs)["actions"]
    b = onnx_runner(policy_to_onnx(params, normalizer.init(N_OBS), config, "plain"), obs)["actions"]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a, reference_actions(networks, params, normalizer.init(N_OBS), obs), atol=TOL, rtol=0)


def test_fresh_normaliser_parity(onnx_runner, reference_actions):
    """count == 0: the std is 1 and the mean 0 (no division by a zero count)."""
    config, networks, params = small_net("elu", True)
    norm = normalizer.init(N_OBS)
    obs = np.random.default_rng(1).uniform(-30.0, 30.0, (64, N_OBS)).astype(np.float32)
    got, _ = assert_parity(onnx_runner, reference_actions, networks, params, norm, config, obs, "plain")
    assert np.all(np.isfinite(got))


@pytest.mark.parametrize("hidden", [(), (7,), (6,) * 12], ids=["no-hidden", "one-hidden", "twelve-hidden"])
def test_hidden_layer_count_and_order(onnx_runner, reference_actions, hidden):
    """Any depth, layers in numeric order (hidden_10 after hidden_9, not after hidden_1)."""
    config, networks, params = small_net("swish", True, hidden=hidden, seed=4)
    rng = np.random.default_rng(2)
    norm = hand_normaliser(rng)
    obs = (np.asarray(norm.mean) + np.asarray(normalizer.std(norm)) * rng.normal(0.0, 2.0, (64, N_OBS))).astype(np.float32)
    model = policy_to_onnx(params, norm, config, "plain")
    assert [n.op_type for n in model.graph.node].count("Gemm") == len(hidden) + 1
    assert_parity(onnx_runner, reference_actions, networks, params, norm, config, obs, "plain")


def test_other_observation_clip_is_baked_in(onnx_runner, reference_actions):
    rng = np.random.default_rng(9)
    config, networks, params = small_net("elu", True)
    config = dataclasses.replace(config, observation_clip=1.5)
    networks = make_networks(N_OBS, N_ACT, config)
    norm = hand_normaliser(rng)
    obs = (np.asarray(norm.mean) + np.asarray(normalizer.std(norm)) * rng.uniform(-4.0, 4.0, (64, N_OBS))).astype(np.float32)
    assert_parity(onnx_runner, reference_actions, networks, params, norm, config, obs, "mlagents")


def test_unknown_flavour_is_an_error():
    config, _, params = small_net("elu", True)
    with pytest.raises(ValueError, match="flavour"):
        policy_to_onnx(params, normalizer.init(N_OBS), config, "sentis")

"""Policy and value networks: shapes, initialisation, the Gaussian and the normaliser inside."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from physanim_jax.train import config as config_lib
from physanim_jax.train import networks as nets
from physanim_jax.train import normalizer
from physanim_jax.train.activations import ACTIVATIONS
from physanim_jax.train.config import PPOConfig

# The same sizes as test_losses.py.
OBS, ACT = 6, 3
CONFIG = PPOConfig(policy_hidden=(16, 16), value_hidden=(16,), init_log_std=-0.7)


def _jitted(networks: nets.Networks) -> nets.Networks:
    """Each network function compiled whole: much cheaper than op-by-op dispatch of flax's
    initialisers (every orthogonal init compiles its own QR and threefry programs)."""
    return networks._replace(init=jax.jit(networks.init), policy=jax.jit(networks.policy), value=jax.jit(networks.value))


def _raw_networks() -> nets.Networks:
    """CONFIG without observation normalisation (the same parameter shapes)."""
    return _jitted(nets.make_networks(OBS, ACT, dataclasses.replace(CONFIG, normalize_observations=False)))


@pytest.fixture(scope="module")
def net():
    networks = _jitted(nets.make_networks(OBS, ACT, CONFIG))
    return networks, networks.init(jax.random.key(0))


def _obs(n=32, seed=1, scale=1.0):
    return jnp.asarray(scale * np.random.default_rng(seed).normal(size=(n, OBS)), jnp.float32)


def test_param_shapes_follow_config(net):
    networks, params = net
    assert (networks.observation_size, networks.action_size) == (OBS, ACT)
    pol = params.policy.mlp["params"]
    assert [pol[k]["kernel"].shape for k in ("hidden_0", "hidden_1", "out")] == [(OBS, 16), (16, 16), (16, ACT)]
    assert [pol[k]["bias"].shape for k in ("hidden_0", "hidden_1", "out")] == [(16,), (16,), (ACT,)]
    val = params.value["params"]
    assert sorted(val) == ["hidden_0", "out"]
    assert val["hidden_0"]["kernel"].shape == (OBS, 16) and val["out"]["kernel"].shape == (16, 1)
    assert params.policy.log_std.shape == (ACT,)


def test_output_shapes(net):
    networks, params = net
    norm = normalizer.init(OBS)
    mean, log_std = networks.policy(params, norm, _obs())
    assert mean.shape == (32, ACT) and log_std.shape == (ACT,)
    assert networks.value(params, norm, _obs()).shape == (32,)
    # Any leading batch dims: [T, B, N_obs].
    obs = _obs().reshape(4, 8, OBS)
    assert networks.policy(params, norm, obs)[0].shape == (4, 8, ACT)
    assert networks.value(params, norm, obs).shape == (4, 8)
    # One observation.
    assert networks.policy(params, norm, obs[0, 0])[0].shape == (ACT,)
    assert networks.value(params, norm, obs[0, 0]).shape == ()


def test_log_std_starts_at_config(net):
    np.testing.assert_array_equal(net[1].policy.log_std, np.full(ACT, CONFIG.init_log_std, np.float32))


def test_initial_policy_mean_is_small(net):
    """The policy's last layer is orthogonal at scale 0.01 (the value's at 1), so the initial
    mean is near 0 for normalised inputs whatever the hidden sizes."""
    networks, params = net
    k_pol = np.asarray(params.policy.mlp["params"]["out"]["kernel"], np.float64)
    k_val = np.asarray(params.value["params"]["out"]["kernel"], np.float64)
    np.testing.assert_allclose(k_pol.T @ k_pol, 1e-4 * np.eye(ACT), atol=1e-8)
    np.testing.assert_allclose(k_val.T @ k_val, [[1.0]], rtol=1e-5)
    np.testing.assert_array_equal(params.policy.mlp["params"]["out"]["bias"], 0.0)
    obs = _obs(seed=4, scale=3.0) + 2.0
    norm = normalizer.update(normalizer.init(OBS), obs)
    mean, _ = networks.policy(params, norm, obs)
    assert float(jnp.max(jnp.abs(mean))) < 0.1
    assert float(jnp.std(networks.value(params, norm, obs))) > 0.1


def test_different_keys_give_different_params(net):
    networks, params = net
    other = networks.init(jax.random.key(1))
    a = params.policy.mlp["params"]["hidden_0"]["kernel"]
    b = other.policy.mlp["params"]["hidden_0"]["kernel"]
    assert not np.allclose(a, b)


def _scaled(params, factor):
    """The policy's last layer scaled up, so its mean leaves [-1, 1]."""
    mlp = jax.tree.map(lambda x: x, params.policy.mlp)
    mlp["params"]["out"]["kernel"] = mlp["params"]["out"]["kernel"] * factor
    mlp["params"]["out"]["bias"] = mlp["params"]["out"]["bias"] + 0.5
    return params._replace(policy=params.policy._replace(mlp=mlp))


def test_deterministic_policy_is_clipped_mean(net):
    networks, params = net
    params = _scaled(params, 300.0)
    norm = normalizer.init(OBS)
    obs = _obs(seed=5)
    mean, _ = networks.policy(params, norm, obs)
    assert float(jnp.max(jnp.abs(mean))) > 1.5  # the clip is exercised
    act = nets.make_policy(networks, params, norm, deterministic=True)(obs, jax.random.key(0))
    assert act.shape == (32, ACT)
    assert float(jnp.max(jnp.abs(act))) <= 1.0
    np.testing.assert_array_equal(act, np.clip(np.asarray(mean), -1.0, 1.0))
    # The key does not matter.
    np.testing.assert_array_equal(act, nets.make_policy(networks, params, norm, deterministic=True)(obs, jax.random.key(9)))


def test_stochastic_policy_samples_the_gaussian(net):
    networks, params = net
    norm = normalizer.init(OBS)
    obs = jnp.broadcast_to(_obs(1, seed=6), (4000, OBS))
    act = nets.make_policy(networks, params, norm)(obs, jax.random.key(7))
    mean, log_std = networks.policy(params, norm, obs[:1])
    np.testing.assert_allclose(act.mean(axis=0), mean[0], atol=0.03)
    np.testing.assert_allclose(act.std(axis=0), np.exp(log_std), rtol=0.05)
    # Unbounded samples: the environment clips, not the policy.
    assert act.shape == (4000, ACT)


def test_gaussian_log_prob_matches_scipy():
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(7, 4))
    log_std = rng.normal(size=4) * 0.5
    action = rng.normal(size=(7, 4)) * 2.0
    expected = scipy.stats.norm.logpdf(action, loc=mean, scale=np.exp(log_std)).sum(axis=-1)
    got = nets.gaussian_log_prob(
        jnp.asarray(mean, jnp.float32), jnp.asarray(log_std, jnp.float32), jnp.asarray(action, jnp.float32)
    )
    assert got.shape == (7,)
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)


def test_gaussian_entropy_matches_scipy():
    log_std = np.array([-1.0, 0.0, 0.3, -0.5])
    expected = scipy.stats.norm(scale=np.exp(log_std)).entropy().sum()
    assert float(nets.gaussian_entropy(jnp.asarray(log_std, jnp.float32))) == pytest.approx(expected, rel=1e-6)


def _shifted_norm(obs):
    norm = normalizer.update(normalizer.init(OBS), obs)
    return norm, norm._replace(mean=norm.mean + jnp.arange(1.0, OBS + 1.0))


def test_observations_are_normalised_inside(net):
    networks, params = net
    obs = _obs(seed=8, scale=4.0) + 3.0
    norm, shifted = _shifted_norm(obs)
    for f in (lambda n: networks.policy(params, n, obs)[0], lambda n: networks.value(params, n, obs)):
        assert not np.allclose(f(norm), f(shifted), atol=1e-4)
    # Exactly: the un-normalised networks fed normalize(obs, clip) by hand.
    raw = _raw_networks()
    by_hand = normalizer.normalize(norm, obs, CONFIG.observation_clip)
    np.testing.assert_allclose(networks.policy(params, norm, obs)[0], raw.policy(params, norm, by_hand)[0], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(networks.value(params, norm, obs), raw.value(params, norm, by_hand), rtol=1e-6, atol=1e-6)
    # The clip applies: beyond observation_clip standard deviations the output stops changing.
    far = norm.mean + 50.0 * normalizer.std(norm)
    farther = norm.mean + 500.0 * normalizer.std(norm)
    np.testing.assert_allclose(networks.policy(params, norm, far)[0], networks.policy(params, norm, farther)[0], rtol=1e-6)


def test_no_normalisation_when_disabled(net):
    _, params = net
    raw = _raw_networks()
    obs = _obs(seed=9, scale=4.0) + 3.0
    norm, shifted = _shifted_norm(obs)
    np.testing.assert_array_equal(raw.policy(params, norm, obs)[0], raw.policy(params, shifted, obs)[0])
    np.testing.assert_array_equal(raw.value(params, norm, obs), raw.value(params, shifted, obs))
    np.testing.assert_array_equal(raw.value(params, norm, obs), raw.value(params, normalizer.init(OBS), obs))


@pytest.mark.parametrize("activation", sorted(ACTIVATIONS))
def test_mlp_applies_the_tables_activation(activation):
    """The MLP between its dense layers applies the table's function, and the names `PPOConfig`
    accepts are exactly the table's."""
    assert set(ACTIVATIONS) == set(config_lib.ACTIVATIONS)
    mlp = nets.MLP((5,), 2, activation)
    x = _obs(4)
    variables = jax.jit(mlp.init)(jax.random.key(0), x)
    p = variables["params"]
    hidden = ACTIVATIONS[activation].fn(x @ p["hidden_0"]["kernel"] + p["hidden_0"]["bias"])
    want = hidden @ p["out"]["kernel"] + p["out"]["bias"]
    np.testing.assert_allclose(np.asarray(jax.jit(mlp.apply)(variables, x)), np.asarray(want), rtol=1e-5, atol=1e-6)

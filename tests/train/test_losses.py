"""GAE against its definition and hand-computed numbers; the PPO loss at and away from the
behaviour policy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from physanim_jax.train import losses, normalizer
from physanim_jax.train import networks as nets
from physanim_jax.train.config import PPOConfig


def reference_gae(rewards, values, bootstrap, terms, truncs, gamma, lam):
    """A_t = sum_l (gamma lam)^l delta_{t+l}, the sum stopping after a termination and before a
    truncation; delta_k = r_k + gamma (1 - term_k) V_{k+1} - V_k (V_T = bootstrap); a truncated
    step's advantage is 0. Written as an explicit double loop over (t, l)."""
    T, B = rewards.shape
    v_next = np.concatenate([values[1:], bootstrap[None]], axis=0)
    adv = np.zeros((T, B))
    for b in range(B):
        for t in range(T):
            total, weight = 0.0, 1.0
            for k in range(t, T):
                if truncs[k, b]:
                    break
                delta = rewards[k, b] + (0.0 if terms[k, b] else gamma * v_next[k, b]) - values[k, b]
                total += weight * delta
                if terms[k, b]:
                    break
                weight *= gamma * lam
            adv[t, b] = total
    return adv, adv + values


def _gae(r, v, boot, term, trunc, gamma, lam):
    f = lambda x: jnp.asarray(x, jnp.float32)
    adv, target = losses.compute_gae(f(r), f(v), f(boot), f(term), f(trunc), gamma, lam)
    return np.asarray(adv), np.asarray(target)


def test_gae_matches_definition_with_random_dones():
    rng = np.random.default_rng(0)
    T, B = 12, 5
    r = rng.normal(size=(T, B))
    v = rng.normal(size=(T, B))
    boot = rng.normal(size=B)
    done = rng.random((T, B))
    term = (done < 0.15).astype(np.float32)
    trunc = ((done >= 0.15) & (done < 0.3)).astype(np.float32)  # exclusive, as the rollout makes them
    assert term.sum() > 0 and trunc.sum() > 0
    ref_adv, ref_target = reference_gae(r, v, boot, term, trunc, 0.97, 0.9)
    adv, target = _gae(r, v, boot, term, trunc, 0.97, 0.9)
    assert adv.shape == target.shape == (T, B)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(target, ref_target, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(adv[trunc == 1], 0.0)


# One environment, 3 steps: r = [1, 2, 3], V = [0.5, 1.0, 1.5], V(s_3) = 2, gamma 0.9, lambda 0.8
# (gamma lambda = 0.72). Without dones the TD errors are
#   d0 = 1 + 0.9 * 1.0 - 0.5 = 1.4,  d1 = 2 + 0.9 * 1.5 - 1.0 = 2.35,  d2 = 3 + 0.9 * 2.0 - 1.5 = 3.3.
R = np.array([[1.0], [2.0], [3.0]])
V = np.array([[0.5], [1.0], [1.5]])
BOOT = np.array([2.0])
NONE = np.zeros((3, 1))
AT1 = np.array([[0.0], [1.0], [0.0]])
AT2 = np.array([[0.0], [0.0], [1.0]])


@pytest.mark.parametrize(
    "term, trunc, expected",
    [
        # A2 = 3.3; A1 = 2.35 + 0.72 * 3.3 = 4.726; A0 = 1.4 + 0.72 * 4.726 = 4.80272.
        (NONE, NONE, [4.80272, 4.726, 3.3]),
        # Termination at 1: d1 = 2 - 1.0 = 1.0 (no bootstrap) and nothing from step 2;
        # A0 = 1.4 + 0.72 * 1.0 = 2.12. Step 2 (the next episode) is untouched.
        (AT1, NONE, [2.12, 1.0, 3.3]),
        # Truncation at 1: A1 = 0 and nothing flows to step 0: A0 = d0 = 1.4.
        (NONE, AT1, [1.4, 0.0, 3.3]),
        # Termination at the last step: d2 = 3 - 1.5 = 1.5 (V(s_3) ignored);
        # A1 = 2.35 + 0.72 * 1.5 = 3.43; A0 = 1.4 + 0.72 * 3.43 = 3.8696.
        (AT2, NONE, [3.8696, 3.43, 1.5]),
        # Truncation at the last step: A2 = 0; A1 = d1 = 2.35; A0 = 1.4 + 0.72 * 2.35 = 3.092.
        (NONE, AT2, [3.092, 2.35, 0.0]),
    ],
    ids=["no_dones", "terminated_at_1", "truncated_at_1", "terminated_at_2", "truncated_at_2"],
)
def test_gae_hand_computed(term, trunc, expected):
    adv, target = _gae(R, V, BOOT, term, trunc, 0.9, 0.8)
    np.testing.assert_allclose(adv[:, 0], expected, rtol=1e-5)
    np.testing.assert_allclose(target[:, 0], np.array(expected) + V[:, 0], rtol=1e-5)


def test_gae_truncated_target_is_own_value():
    _, target = _gae(R, V, BOOT, NONE, AT1, 0.9, 0.8)
    assert target[1, 0] == pytest.approx(V[1, 0])


def test_gae_gamma_lambda_one_is_return_minus_value():
    # Returns from each step: [6, 5, 3]; advantages [6 - 0.5, 5 - 1, 3 - 1.5].
    adv, target = _gae(R, V, np.zeros(1), NONE, NONE, 1.0, 1.0)
    np.testing.assert_allclose(adv[:, 0], [5.5, 4.0, 1.5], rtol=1e-6)
    np.testing.assert_allclose(target[:, 0], [6.0, 5.0, 3.0], rtol=1e-6)


def test_gae_lambda_zero_is_one_step_td():
    adv, _ = _gae(R, V, BOOT, NONE, NONE, 0.9, 0.0)
    np.testing.assert_allclose(adv[:, 0], [1.4, 2.35, 3.3], rtol=1e-6)


# --- PPO loss -----------------------------------------------------------------------------

OBS, ACT, N = 6, 3, 64
CONFIG = PPOConfig(policy_hidden=(16, 16), value_hidden=(16,), init_log_std=-0.7, entropy_cost=0.01, value_cost=0.5)


@pytest.fixture(scope="module")
def setup():
    networks = nets.make_networks(OBS, ACT, CONFIG)
    rng = np.random.default_rng(1)
    obs, noise, adv, target = (
        jnp.asarray(x, jnp.float32)
        for x in (
            3.0 * rng.normal(size=(N, OBS)) + 1.0,
            rng.normal(size=(N, ACT)),
            2.0 * rng.normal(size=N) + 0.5,
            rng.normal(size=N),
        )
    )

    @jax.jit  # one program: flax's orthogonal initialisers are slow op by op
    def make(key, obs, noise, adv, target):
        params = networks.init(key)
        norm = normalizer.update(normalizer.init(OBS), obs)
        mean, log_std = networks.policy(params, norm, obs)
        action = mean + jnp.exp(log_std) * noise
        return params, norm, losses.Batch(obs, action, nets.gaussian_log_prob(mean, log_std, action), adv, target)

    params, norm, batch = make(jax.random.key(0), obs, noise, adv, target)
    return networks, params, norm, batch


_ppo_loss = jax.jit(losses.ppo_loss, static_argnums=(3, 4))


def _loss(setup, config=CONFIG, **replace):
    networks, params, norm, batch = setup
    return _ppo_loss(params, norm, batch._replace(**replace), networks, config)


def _normalised(adv):
    adv = np.asarray(adv, np.float64)
    return (adv - adv.mean()) / (adv.std() + 1e-8)


def test_loss_at_behaviour_policy(setup):
    networks, params, norm, batch = setup
    total, m = _loss(setup)
    assert abs(float(m["loss/approx_kl"])) < 1e-6
    assert float(m["loss/clip_fraction"]) == 0.0
    # ratio 1: the surrogate is -mean(normalised advantage), which is 0.
    assert abs(float(m["loss/policy"])) < 1e-5
    entropy = scipy.stats.norm(scale=np.exp(CONFIG.init_log_std)).entropy()  # per action dimension
    assert float(m["loss/entropy"]) == pytest.approx(entropy, rel=1e-5)
    value = np.asarray(networks.value(params, norm, batch.obs))
    value_loss = 0.5 * np.mean((value - np.asarray(batch.target)) ** 2)
    assert float(m["loss/value"]) == pytest.approx(value_loss, rel=1e-5)
    expected = float(m["loss/policy"]) + CONFIG.value_cost * value_loss - CONFIG.entropy_cost * entropy
    assert float(total) == pytest.approx(expected, rel=1e-5, abs=1e-6)
    assert float(m["loss/total"]) == float(total)


def test_loss_without_advantage_normalisation(setup):
    config = PPOConfig(policy_hidden=(16, 16), value_hidden=(16,), init_log_std=-0.7, normalize_advantages=False)
    _, m = _loss(setup, config)
    assert float(m["loss/policy"]) == pytest.approx(-float(jnp.mean(setup[3].advantage)), rel=1e-5)


def test_loss_gradient_is_finite(setup):
    networks, params, norm, batch = setup
    grads, _ = jax.jit(jax.grad(losses.ppo_loss, has_aux=True), static_argnums=(3, 4))(params, norm, batch, networks, CONFIG)
    leaves = jax.tree.leaves(grads)
    assert leaves and all(bool(jnp.all(jnp.isfinite(g))) for g in leaves)
    assert jax.tree.structure(grads) == jax.tree.structure(params)
    assert float(jnp.max(jnp.abs(grads.policy.log_std))) > 0
    # Only the value term depends on the value head: d/d(out bias) of value_cost * 0.5 mean((V - target)^2).
    value = np.asarray(networks.value(params, norm, batch.obs), np.float64)
    expected = CONFIG.value_cost * np.mean(value - np.asarray(batch.target, np.float64))
    assert float(grads.value["params"]["out"]["bias"][0]) == pytest.approx(expected, rel=1e-4, abs=1e-7)


def test_loss_clips_when_actions_became_likelier(setup):
    """The behaviour log_prob 1 lower on half the rows: ratio e there, beyond 1 + 0.2."""
    _, _, _, batch = setup
    shift = jnp.where(jnp.arange(N) % 2 == 0, 1.0, 0.0)
    _, m = _loss(setup, log_prob=batch.log_prob - shift)
    assert float(m["loss/clip_fraction"]) == pytest.approx(0.5)
    # Schulman's estimator: mean((r - 1) - log r) = 0.5 * (e - 2).
    assert float(m["loss/approx_kl"]) == pytest.approx(0.5 * (np.e - 2.0), rel=1e-4)
    # Clipped surrogate: positive advantages get the clipped 1.2 A, negative ones the unclipped e A.
    adv = _normalised(batch.advantage)
    ratio = np.where(np.asarray(shift) == 1.0, np.e, 1.0)
    surrogate = np.minimum(ratio * adv, np.clip(ratio, 0.8, 1.2) * adv)
    assert float(m["loss/policy"]) == pytest.approx(-surrogate.mean(), rel=1e-4, abs=1e-6)
    # All rows shifted: every ratio is clipped.
    _, m_all = _loss(setup, log_prob=batch.log_prob - 1.0)
    assert float(m_all["loss/clip_fraction"]) == 1.0

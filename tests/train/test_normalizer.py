"""The running mean/std normaliser against numpy over the whole stream."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.train import normalizer

# Compiled once per batch shape: op-by-op dispatch would compile each of update's ops per shape.
_update = jax.jit(normalizer.update)


def _stream(seed: int = 0, n: int = 60, size: int = 4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # Features of very different offsets and scales, as raw observations are.
    return (rng.normal(size=(n, size)) * [0.1, 1.0, 10.0, 3.0] + [5.0, -2.0, 100.0, 0.0]).astype(np.float32)


def _feed(data: np.ndarray, splits: list[int]) -> normalizer.NormalizerState:
    state = normalizer.init(data.shape[-1])
    for chunk in np.split(data, splits):
        state = _update(state, jnp.asarray(chunk))
    return state


def test_init_is_identity_until_data():
    state = normalizer.init(3)
    assert state.count.shape == () and float(state.count) == 0.0
    np.testing.assert_array_equal(state.mean, np.zeros(3))
    np.testing.assert_array_equal(normalizer.std(state), np.ones(3))
    x = jnp.array([[0.5, -1.5, 2.0], [7.0, -9.0, 4.9]])
    np.testing.assert_allclose(normalizer.normalize(state, x, clip=5.0), [[0.5, -1.5, 2.0], [5.0, -5.0, 4.9]], rtol=1e-6)


def test_matches_numpy_over_concatenated_stream():
    data = _stream()
    state = _feed(data, [7, 20, 41])
    assert float(state.count) == len(data)
    np.testing.assert_allclose(state.mean, data.mean(axis=0), rtol=1e-5, atol=1e-5)
    # Population std (ddof=0).
    np.testing.assert_allclose(normalizer.std(state), data.std(axis=0), rtol=1e-4)
    np.testing.assert_allclose(state.m2, ((data - data.mean(axis=0)) ** 2).sum(axis=0), rtol=1e-4)
    # Eagerly, in one batch.
    eager = normalizer.update(normalizer.init(4), jnp.asarray(data))
    np.testing.assert_allclose(eager.mean, data.mean(axis=0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(normalizer.std(eager), data.std(axis=0), rtol=1e-4)


@pytest.mark.parametrize("splits", [[], [1], [30], [1, 2, 3, 59], list(range(5, 60, 5))])
def test_batch_split_does_not_matter(splits):
    data = _stream(1)
    ref = _feed(data, [])
    got = _feed(data, splits)
    np.testing.assert_allclose(got.count, ref.count)
    np.testing.assert_allclose(got.mean, ref.mean, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(normalizer.std(got), normalizer.std(ref), rtol=1e-4)


def test_leading_batch_dims_are_flattened():
    data = _stream(2, n=24)
    a = _update(normalizer.init(4), jnp.asarray(data).reshape(2, 3, 4, 4))
    b = _update(normalizer.init(4), jnp.asarray(data))
    assert float(a.count) == 24.0
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-6)
    np.testing.assert_allclose(a.m2, b.m2, rtol=1e-5)


def test_mask_excludes_rows():
    data = _stream(3, n=20)
    mask = np.zeros(20, bool)
    mask[[0, 3, 4, 9, 15, 19]] = True
    # Excluded rows hold huge values: any leak would show.
    polluted = np.where(mask[:, None], data, 1e6).astype(np.float32)
    state = _update(normalizer.init(4), jnp.asarray(polluted), jnp.asarray(mask))
    assert float(state.count) == mask.sum()
    np.testing.assert_allclose(state.mean, data[mask].mean(axis=0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(normalizer.std(state), data[mask].std(axis=0), rtol=1e-4)
    # Mask with leading dims, merged into existing statistics.
    state2 = _update(state, jnp.asarray(polluted).reshape(4, 5, 4), jnp.asarray(mask).reshape(4, 5))
    both = np.concatenate([data[mask], data[mask]])
    np.testing.assert_allclose(state2.mean, both.mean(axis=0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(normalizer.std(state2), both.std(axis=0), rtol=1e-4)


def test_all_masked_batch_changes_nothing():
    data = _stream(4, n=10)
    state = _update(normalizer.init(4), jnp.asarray(data))
    after = _update(state, jnp.asarray(data + 50.0), jnp.zeros(10, bool))
    for a, b in zip(after, state):
        np.testing.assert_allclose(a, b, rtol=1e-6)


def test_mask_excludes_nonfinite_rows():
    """Masking selects: NaN/inf in an excluded row must not reach the statistics (0 * NaN is NaN)."""
    data = _stream(5, n=6)
    data[2] = np.nan
    data[4, 1] = np.inf
    mask = np.array([True, True, False, True, False, True])
    state = _update(normalizer.init(4), jnp.asarray(data), jnp.asarray(mask))
    np.testing.assert_allclose(state.mean, data[mask].mean(axis=0), rtol=1e-5, atol=1e-5)
    assert np.all(np.isfinite(state.m2))


def test_constant_feature_std_is_floored():
    data = _stream(6, n=16)
    data[:, 1] = 3.0  # a flag that never flips
    state = _feed(data, [5])
    s = np.asarray(normalizer.std(state))
    assert s[1] == pytest.approx(normalizer.STD_EPS)
    assert np.all(s[[0, 2, 3]] > normalizer.STD_EPS)
    out = np.asarray(normalizer.normalize(state, jnp.asarray(data), clip=5.0))
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[:, 1], 0.0, atol=1e-4)
    # Off the constant value by 1: (1 / 0.01) = 100 standard deviations, clipped.
    off = normalizer.normalize(state, jnp.asarray(data[:1] + np.array([0, 1, 0, 0], np.float32)), clip=5.0)
    assert float(off[0, 1]) == 5.0


def test_normalize_standardises_and_clips():
    data = _stream(7, n=200)
    state = _feed(data, [50, 120])
    out = np.asarray(normalizer.normalize(state, jnp.asarray(data), clip=100.0))
    np.testing.assert_allclose(out.mean(axis=0), 0.0, atol=1e-3)
    np.testing.assert_allclose(out.std(axis=0), 1.0, rtol=1e-3)
    mean, sd = data.mean(axis=0), data.std(axis=0)
    far = jnp.asarray(np.stack([mean + 10 * sd, mean - 10 * sd]))
    np.testing.assert_allclose(normalizer.normalize(state, far, clip=2.5), [[2.5] * 4, [-2.5] * 4], rtol=1e-6)


def test_under_jit():
    data = _stream(8, n=32)
    mask = np.arange(32) % 3 != 0

    @jax.jit
    def step(state, batch, mask):
        state = normalizer.update(state, batch, mask)
        return state, normalizer.normalize(state, batch, 5.0)

    state = normalizer.init(4)
    for chunk, m in zip(np.split(data, 4), np.split(mask, 4)):
        state, out = step(state, jnp.asarray(chunk), jnp.asarray(m))
    assert isinstance(state, normalizer.NormalizerState)
    assert out.shape == (8, 4)
    np.testing.assert_allclose(state.mean, data[mask].mean(axis=0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(normalizer.std(state), data[mask].std(axis=0), rtol=1e-4)

"""Running mean/std observation normalisation as an `(init, update)` pair over a NamedTuple.

The statistics belong to the policy (they are saved with it and baked into the ONNX export),
not to the environment. `update` merges a batch with Chan et al.'s parallel algorithm, so the
result does not depend on how the stream was split into batches (up to float rounding); under
`jit` with a sharded batch the sums are global, so every device holds the same statistics.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class NormalizerState(NamedTuple):
    """count: observations seen (float32 scalar); mean [N]; m2 [N]: sum of squared deviations."""

    count: jax.Array
    mean: jax.Array
    m2: jax.Array


STD_EPS = 1e-2
"""Floor on the standard deviation: constant features (a flag that never flips) stay finite."""


def init(size: int) -> NormalizerState:
    """No observations yet: mean 0, std 1 until the first update."""
    return NormalizerState(jnp.zeros((), jnp.float32), jnp.zeros(size, jnp.float32), jnp.zeros(size, jnp.float32))


def update(state: NormalizerState, batch: jax.Array, mask: jax.Array | None = None) -> NormalizerState:
    """Merge `batch` [..., N] (optionally only rows where `mask` [...] is true) into the statistics."""
    x = jnp.reshape(batch, (-1, batch.shape[-1])).astype(jnp.float32)
    w = jnp.ones(x.shape[0], jnp.float32) if mask is None else jnp.reshape(mask, (-1,)).astype(jnp.float32)
    n = jnp.sum(w)
    # Select, not multiply: a NaN in an excluded row must stay out (0 * NaN is NaN).
    x = jnp.where(w[:, None] > 0, x, 0.0)
    batch_mean = jnp.sum(w[:, None] * x, axis=0) / jnp.maximum(n, 1.0)
    batch_m2 = jnp.sum(jnp.where(w[:, None] > 0, w[:, None] * jnp.square(x - batch_mean), 0.0), axis=0)
    total = state.count + n
    delta = batch_mean - state.mean
    safe_total = jnp.maximum(total, 1.0)
    mean = state.mean + delta * (n / safe_total)
    m2 = state.m2 + batch_m2 + jnp.square(delta) * (state.count * n / safe_total)
    return NormalizerState(total, mean, m2)


def std(state: NormalizerState) -> jax.Array:
    """Population standard deviation [N] (1 before any data), floored at `STD_EPS`."""
    var = jnp.where(state.count > 0, state.m2 / jnp.maximum(state.count, 1.0), 1.0)
    return jnp.maximum(jnp.sqrt(var), STD_EPS)


def normalize(state: NormalizerState, x: jax.Array, clip: float) -> jax.Array:
    """clip((x - mean) / std, -clip, clip), ML-Agents' form (what the ONNX export bakes in)."""
    return jnp.clip((x - state.mean) / std(state), -clip, clip)

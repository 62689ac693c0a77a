"""Motor updates: policy action -> smoothed action -> PD targets for the ragdoll's servos."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def smooth(prev: jax.Array, action: jax.Array, beta: float) -> jax.Array:
    """y_t = beta * a_t + (1 - beta) * y_{t-1}, with a_t clipped to [-1, 1]."""
    return beta * jnp.clip(action, -1.0, 1.0) + (1.0 - beta) * prev


def absolute_targets(y: jax.Array, reference: jax.Array, lower: jax.Array, upper: jax.Array, scale: float) -> jax.Array:
    """Targets anywhere in each axis's limits: midpoint + y * half range (the reference is unused)."""
    return 0.5 * (lower + upper) + y * 0.5 * (upper - lower)


def residual_targets(y: jax.Array, reference: jax.Array, lower: jax.Array, upper: jax.Array, scale: float) -> jax.Array:
    """DReCon's feedback variant: the reference pose plus y * scale radians, inside the limits."""
    return jnp.clip(reference + scale * y, lower, upper)


def absolute_initial_action(reference: jax.Array, lower: jax.Array, upper: jax.Array) -> jax.Array:
    """The smoothed action whose absolute targets are the reference pose (for a reset)."""
    return jnp.clip((reference - 0.5 * (lower + upper)) / (0.5 * (upper - lower)), -1.0, 1.0)


MOTORS = {"absolute": absolute_targets, "residual": residual_targets}

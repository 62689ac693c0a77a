"""Motor updates: policy action -> smoothed action -> PD targets for the ragdoll's servos.

Each motor mode (`EnvConfig.motor`) is one `Motor` record in `MOTORS`; the env (targets, the
reset's action) and the export sidecar (the formula text) read it, nothing restates it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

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


def zero_initial_action(reference: jax.Array, lower: jax.Array, upper: jax.Array) -> jax.Array:
    """Zero: residual targets are then the reference pose (inside the limits)."""
    return jnp.zeros(reference.shape, jnp.float32)


class Motor(NamedTuple):
    """A motor mode.

    targets(y [N_act], reference [N_act], lower, upper, residual_scale) -> PD targets [N_act];
    initial_action(reference, lower, upper) -> the smoothed action a reset starts from, the one
    whose targets are the reference pose; formula and initial_formula: the two as text (the
    sidecar's action.targets and action.initial_action, for an engine to re-implement)."""

    targets: Callable[[jax.Array, jax.Array, jax.Array, jax.Array, float], jax.Array]
    initial_action: Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
    formula: str
    initial_formula: str


MOTORS = {
    "absolute": Motor(
        absolute_targets,
        absolute_initial_action,
        "target = 0.5 * (lower + upper) + y * 0.5 * (upper - lower)",
        "y0 = clip((q_ref - 0.5 * (lower + upper)) / (0.5 * (upper - lower)), -1, 1), q_ref the start frame's"
        " hinge angles (reference qpos at each action's joint): the smoothed action whose targets are the start pose",
    ),
    "residual": Motor(
        residual_targets,
        zero_initial_action,
        "target = clip(reference + residual_scale * y, lower, upper)",
        "y0 = 0 (residual targets are then the start pose)",
    ),
}

SERVO_LAWS = {
    False: "torque = clip(kp * (target - q) - kd * qdot, -force_limit, force_limit) (MuJoCo's position actuator)",
    True: "torque = clip(kp * (target - q) + kd * (qdot_reference - qdot), -force_limit, force_limit)"
    " (MuJoCo's position actuator with ctrl = target + kd / kp * qdot_reference)",
}
"""The servo law as text, by `EnvConfig.velocity_feedforward` (`DReConEnv.servo_controls`: the
ctrl it hands MuJoCo's position actuators): the sidecar's action.servo."""

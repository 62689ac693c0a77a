"""Motor modes as records: targets, the reset's initial action and the formula text agree."""

import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.env.motors import MOTORS

RNG = np.random.default_rng(0)
LOWER = RNG.uniform(-2.0, -0.1, 7).astype(np.float32)
UPPER = RNG.uniform(0.1, 2.0, 7).astype(np.float32)
REFERENCE = RNG.uniform(LOWER, UPPER).astype(np.float32)
SCALE = 0.5


@pytest.mark.parametrize("name", sorted(MOTORS))
def test_initial_action_targets_the_reference_pose(name):
    motor = MOTORS[name]
    y = motor.initial_action(jnp.asarray(REFERENCE), jnp.asarray(LOWER), jnp.asarray(UPPER))
    assert y.shape == REFERENCE.shape and y.dtype == jnp.float32
    target = motor.targets(y, jnp.asarray(REFERENCE), jnp.asarray(LOWER), jnp.asarray(UPPER), SCALE)
    np.testing.assert_allclose(np.asarray(target), REFERENCE, atol=1e-6)


@pytest.mark.parametrize("name", sorted(MOTORS))
def test_formula_text_computes_the_targets(name):
    """The sidecar's text, evaluated with NumPy, is the function the env runs."""
    motor = MOTORS[name]
    y = RNG.uniform(-1.0, 1.0, REFERENCE.shape).astype(np.float32)
    lhs, rhs = motor.formula.split("=", 1)
    assert lhs.strip() == "target"
    names = {"y": y, "reference": REFERENCE, "lower": LOWER, "upper": UPPER, "residual_scale": SCALE, "clip": np.clip}
    expected = eval(rhs, {"__builtins__": {}}, names)
    np.testing.assert_allclose(np.asarray(motor.targets(y, REFERENCE, LOWER, UPPER, SCALE)), expected, rtol=1e-6, atol=1e-6)

"""Planar root offsets and angle wrapping (`geometry.planar`), and the quaternion log/exp/yaw
device code reads (`geometry.quat`), on NumPy and JAX alike."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.geometry import planar, quat


def test_wrap_lands_in_the_window_centred_where_asked():
    a = np.linspace(-20.0, 20.0, 401)
    for centre, period in ((0.0, 2 * np.pi), (1.5, 2 * np.pi), (90.0, 360.0)):
        w = planar.wrap(a, centre, period)
        assert np.all(w >= centre - period / 2) and np.all(w < centre + period / 2)
        turns = (w - a) / period  # whole turns only
        np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    np.testing.assert_array_equal(np.asarray(planar.wrap(jnp.asarray(a, jnp.float32))), planar.wrap(a.astype(np.float32)))


def test_sincos_matches_the_library_in_every_quadrant():
    a = np.linspace(-40.0, 40.0, 400_001)
    sin, cos = (np.asarray(x, np.float64) for x in jax.jit(planar.sincos)(jnp.asarray(a, jnp.float32)))
    exact = a.astype(np.float32).astype(np.float64)  # the angle the float32 input holds
    np.testing.assert_allclose(sin, np.sin(exact), atol=2e-7)
    np.testing.assert_allclose(cos, np.cos(exact), atol=2e-7)
    np.testing.assert_array_equal(planar.sincos(a), (np.sin(a), np.cos(a)))


def test_compose_is_turn_then_move_and_inverse_undoes_it():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 16, 3))
    ab = planar.compose(a, b)
    np.testing.assert_allclose(ab[:, :2], planar.rotate(a[:, 2], b[:, :2]) + a[:, :2], atol=1e-12)
    np.testing.assert_allclose(ab[:, 2], a[:, 2] + b[:, 2])
    np.testing.assert_allclose(planar.compose(a, planar.inverse(a)), 0.0, atol=1e-12)
    np.testing.assert_allclose(planar.compose(planar.compose(a, b), a), planar.compose(a, planar.compose(b, a)), atol=1e-12)
    got = jax.jit(planar.compose)(jnp.asarray(a[0], jnp.float32), jnp.asarray(b[0], jnp.float32))
    np.testing.assert_allclose(got, ab[0], atol=1e-5)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.4, 2.0, np.pi - 1e-4])
def test_exp_and_log_are_inverse(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    q = quat.exp(jnp.asarray(axis * angle, jnp.float32))
    np.testing.assert_allclose(q, quat.from_axis_angle(axis, angle), atol=1e-6)
    np.testing.assert_allclose(quat.log(q), axis * angle, atol=2e-6)
    np.testing.assert_allclose(quat.log(-q), axis * angle, atol=2e-6)  # the short way round


def test_yaw_of_a_turn_about_z_and_of_a_tilted_one():
    for yaw in (-3.0, -0.5, 0.0, 1.0, 3.1):
        turn = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
        tilt = quat.mul(turn, quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.3))
        assert np.isclose(quat.yaw(turn), yaw) and np.isclose(quat.yaw(tilt), yaw)
        assert np.isclose(float(quat.yaw(jnp.asarray(turn, jnp.float32))), yaw, atol=1e-6)

"""Quaternion helpers (w, x, y, z) against rotation matrices and scipy's Rotation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from physanim_jax.geometry import quat


def random_quats(n: int, seed: int) -> np.ndarray:
    """n random unit quaternions (w, x, y, z), both signs of w."""
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def to_scipy(q: np.ndarray) -> Rotation:
    """scipy wants (x, y, z, w)."""
    q = np.asarray(q)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def from_scipy(r: Rotation) -> np.ndarray:
    return r.as_quat()[..., [3, 0, 1, 2]]


def same_rotation(a, b, atol=1e-9) -> bool:
    """q and -q are the same rotation."""
    a, b = np.asarray(a), np.asarray(b)
    return bool(np.all(np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1)) < atol))


def near_180_quats(seed: int) -> np.ndarray:
    """Rotations by exactly pi, and a hair short of and past it, about random axes and the basis axes."""
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(12, 3))
    axes = np.concatenate([axes / np.linalg.norm(axes, axis=-1, keepdims=True), np.eye(3), -np.eye(3)])
    angles = np.pi + np.array([0.0, -1e-9, 1e-9, -1e-5, 1e-5, -1e-3])
    ax = np.repeat(axes, len(angles), axis=0)
    an = np.tile(angles, len(axes))
    return quat.from_axis_angle(ax, an)


def test_identity_and_y_up_basis_constants():
    np.testing.assert_array_equal(quat.IDENTITY, [1.0, 0.0, 0.0, 0.0])
    b = quat.Y_UP_TO_Z_UP
    np.testing.assert_allclose(np.linalg.norm(b), 1.0)
    np.testing.assert_allclose(quat.rotate(b, [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(quat.rotate(b, [0.0, 0.0, 1.0]), [0.0, -1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(quat.rotate(b, [1.0, 0.0, 0.0]), [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(quat.to_matrix(b), [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)


def test_to_matrix_matches_scipy_and_is_a_rotation():
    q = random_quats(200, seed=0)
    m = quat.to_matrix(q)
    assert m.shape == (200, 3, 3)
    np.testing.assert_allclose(m, to_scipy(q).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    # q and -q give the same matrix.
    np.testing.assert_allclose(quat.to_matrix(-q), m, atol=1e-15)


def test_rotate_matches_matrix_and_scipy():
    rng = np.random.default_rng(1)
    q = random_quats(100, seed=2)
    v = rng.normal(size=(100, 3))
    out = quat.rotate(q, v)
    np.testing.assert_allclose(out, np.einsum("nij,nj->ni", quat.to_matrix(q), v), atol=1e-12)
    np.testing.assert_allclose(out, to_scipy(q).apply(v), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), np.linalg.norm(v, axis=-1), rtol=1e-12)
    # Broadcasting: one quaternion, many vectors, and a batch [5, 100].
    np.testing.assert_allclose(quat.rotate(q[0], v), v @ quat.to_matrix(q[0]).T, atol=1e-12)
    qq = random_quats(500, seed=3).reshape(5, 100, 4)
    np.testing.assert_allclose(quat.rotate(qq, v), np.einsum("bnij,nj->bni", quat.to_matrix(qq), v), atol=1e-12)


def test_rotate_by_hand():
    rz90 = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(quat.rotate(rz90, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(quat.rotate(rz90, [0.0, 1.0, 0.0]), [-1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(quat.rotate(rz90, [0.0, 0.0, 2.0]), [0.0, 0.0, 2.0], atol=1e-15)


def test_mul_is_apply_b_then_a():
    a = random_quats(100, seed=4)
    b = random_quats(100, seed=5)
    ab = quat.mul(a, b)
    np.testing.assert_allclose(quat.to_matrix(ab), quat.to_matrix(a) @ quat.to_matrix(b), atol=1e-12)
    assert same_rotation(ab, from_scipy(to_scipy(a) * to_scipy(b)))
    v = np.random.default_rng(6).normal(size=(100, 3))
    np.testing.assert_allclose(quat.rotate(ab, v), quat.rotate(a, quat.rotate(b, v)), atol=1e-12)
    # Not commutative: ba is a different rotation for random inputs.
    assert not np.allclose(quat.to_matrix(quat.mul(b, a)), quat.to_matrix(ab), atol=1e-3)
    # The Hamilton product's sign convention: i * j = k.
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_array_equal(quat.mul(i, j), k)
    np.testing.assert_array_equal(quat.mul(j, i), -k)
    np.testing.assert_array_equal(quat.mul(i, i), [-1.0, 0.0, 0.0, 0.0])
    # Identity on either side; associativity.
    np.testing.assert_allclose(quat.mul(quat.IDENTITY, a), a, atol=1e-15)
    np.testing.assert_allclose(quat.mul(a, quat.IDENTITY), a, atol=1e-15)
    c = random_quats(100, seed=7)
    np.testing.assert_allclose(quat.mul(quat.mul(a, b), c), quat.mul(a, quat.mul(b, c)), atol=1e-12)


def test_conj_is_the_inverse():
    q = random_quats(100, seed=8)
    c = quat.conj(q)
    np.testing.assert_array_equal(c[:, 0], q[:, 0])
    np.testing.assert_array_equal(c[:, 1:], -q[:, 1:])
    np.testing.assert_allclose(quat.mul(q, c), np.broadcast_to(quat.IDENTITY, q.shape), atol=1e-12)
    np.testing.assert_allclose(quat.mul(c, q), np.broadcast_to(quat.IDENTITY, q.shape), atol=1e-12)
    np.testing.assert_allclose(quat.to_matrix(c), np.swapaxes(quat.to_matrix(q), -1, -2), atol=1e-12)
    assert same_rotation(c, from_scipy(to_scipy(q).inv()))
    v = np.random.default_rng(9).normal(size=(100, 3))
    np.testing.assert_allclose(quat.rotate(c, quat.rotate(q, v)), v, atol=1e-12)


def test_normalize_unit_length_and_non_negative_w():
    q = np.random.default_rng(10).normal(size=(100, 4)) * 3.0
    n = quat.normalize(q)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, rtol=1e-12)
    assert np.all(n[:, 0] >= 0.0)
    assert same_rotation(n, q / np.linalg.norm(q, axis=-1, keepdims=True))
    np.testing.assert_allclose(quat.normalize([-2.0, 0.0, 0.0, 0.0]), quat.IDENTITY)


def test_from_axis_angle_matches_scipy_rotvec():
    rng = np.random.default_rng(11)
    axis = rng.normal(size=(50, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    ang = rng.uniform(-np.pi, np.pi, size=50)
    q = quat.from_axis_angle(axis, ang)
    np.testing.assert_allclose(q, from_scipy(Rotation.from_rotvec(axis * ang[:, None])), atol=1e-12)
    np.testing.assert_allclose(quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)


@pytest.mark.parametrize("order", ["ZXY", "ZYX", "XYZ", "YXZ", "YZX", "XZY"])
def test_from_euler_composes_in_listed_order(order):
    rng = np.random.default_rng(12)
    angles = rng.uniform(-180.0, 180.0, size=(40, 3))
    q = quat.from_euler(angles, order)
    assert q.shape == (40, 4)
    # scipy's upper-case orders are intrinsic: "ZXY" is Rz * Rx * Ry.
    expected = Rotation.from_euler(order, angles, degrees=True).as_matrix()
    np.testing.assert_allclose(quat.to_matrix(q), expected, atol=1e-12)
    # Built explicitly as the product of the three single-axis matrices.
    mats = [Rotation.from_euler(ax, angles[:, i, None], degrees=True).as_matrix() for i, ax in enumerate(order)]
    np.testing.assert_allclose(quat.to_matrix(q), mats[0] @ mats[1] @ mats[2], atol=1e-12)


def test_from_euler_zxy_by_hand_and_order_matters():
    a = [30.0, 40.0, 50.0]
    rz = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    rx = Rotation.from_euler("x", 40, degrees=True).as_matrix()
    ry = Rotation.from_euler("y", 50, degrees=True).as_matrix()
    np.testing.assert_allclose(quat.to_matrix(quat.from_euler(a, "ZXY")), rz @ rx @ ry, atol=1e-12)
    # The extrinsic reading (Ry * Rx * Rz) is a different rotation: the order is not symmetric.
    assert not np.allclose(quat.to_matrix(quat.from_euler(a, "ZXY")), ry @ rx @ rz, atol=1e-3)
    # Single axes and a batch shape [2, 3, k].
    np.testing.assert_allclose(quat.from_euler([90.0], "X"), [np.sqrt(0.5), np.sqrt(0.5), 0, 0], atol=1e-15)
    np.testing.assert_allclose(quat.from_euler(np.zeros((2, 3, 3)), "ZYX"), np.broadcast_to(quat.IDENTITY, (2, 3, 4)))


def test_from_matrix_round_trip_random():
    q = random_quats(500, seed=13)
    back = quat.from_matrix(quat.to_matrix(q))
    assert back.shape == q.shape
    assert same_rotation(back, q, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(back, axis=-1), 1.0, rtol=1e-12)
    assert np.all(back[:, 0] >= 0.0)
    # Against scipy's own matrix -> quaternion.
    assert same_rotation(back, from_scipy(Rotation.from_matrix(quat.to_matrix(q))), atol=1e-12)
    # A single matrix (no batch axis).
    assert same_rotation(quat.from_matrix(quat.to_matrix(q[0])), q[0], atol=1e-12)


def test_from_matrix_round_trip_near_180_degrees():
    q = near_180_quats(seed=14)
    back = quat.from_matrix(quat.to_matrix(q))
    assert np.all(np.isfinite(back))
    assert same_rotation(back, q, atol=1e-9)
    np.testing.assert_allclose(quat.to_matrix(back), quat.to_matrix(q), atol=1e-12)
    # Small angles and the identity too.
    small = quat.from_axis_angle(np.array([0.0, 0.6, 0.8]), np.array([0.0, 1e-12, 1e-6, 1e-3]))
    assert same_rotation(quat.from_matrix(quat.to_matrix(small)), small, atol=1e-12)


def test_angle():
    rng = np.random.default_rng(15)
    axis = rng.normal(size=(50, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    ang = rng.uniform(0.0, np.pi, size=50)
    q = quat.from_axis_angle(axis, ang)
    np.testing.assert_allclose(quat.angle(q), ang, atol=1e-12)
    np.testing.assert_allclose(quat.angle(-q), ang, atol=1e-12)  # same rotation
    np.testing.assert_allclose(quat.angle(q), to_scipy(q).magnitude(), atol=1e-12)
    # Past pi it wraps back: 270 degrees is a 90 degree turn the other way.
    np.testing.assert_allclose(quat.angle(quat.from_axis_angle(axis[0], 1.5 * np.pi)), 0.5 * np.pi, atol=1e-12)
    assert quat.angle(quat.IDENTITY) == 0.0
    np.testing.assert_allclose(quat.angle(near_180_quats(seed=16)), np.pi, atol=1.1e-3)


def test_slerp_endpoints_and_midpoint():
    a = random_quats(50, seed=17)
    b = random_quats(50, seed=18)
    assert same_rotation(quat.slerp(a, b, 0.0), a, atol=1e-12)
    assert same_rotation(quat.slerp(a, b, 1.0), b, atol=1e-12)
    mid = quat.slerp(a, b, 0.5)
    # The midpoint is halfway along the shorter arc: equal angles to both ends, each half the whole.
    d_ab = quat.angle(quat.mul(quat.conj(a), b))
    np.testing.assert_allclose(quat.angle(quat.mul(quat.conj(a), mid)), d_ab / 2, atol=1e-9)
    np.testing.assert_allclose(quat.angle(quat.mul(quat.conj(mid), b)), d_ab / 2, atol=1e-9)
    # Against scipy's Slerp at several fractions, one pair at a time.
    from scipy.spatial.transform import Slerp

    ts = np.array([0.0, 0.25, 0.5, 0.9, 1.0])
    for i in range(5):
        ref = Slerp([0.0, 1.0], to_scipy(np.stack([a[i], b[i]])))(ts)
        assert same_rotation(quat.slerp(a[i], b[i], ts), from_scipy(ref), atol=1e-9)


def test_slerp_by_hand_takes_the_short_way():
    b = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    mid = quat.slerp(quat.IDENTITY, b, 0.5)
    np.testing.assert_allclose(mid, quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 4), atol=1e-12)
    # -b is the same rotation as b: the midpoint must still be the 45 degree turn, not a 135 degree one.
    assert same_rotation(quat.slerp(quat.IDENTITY, -b, 0.5), mid, atol=1e-12)
    # Identical and nearly identical ends (the linear fallback) stay unit and finite.
    np.testing.assert_allclose(quat.slerp(b, b, 0.3), b, atol=1e-12)
    c = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2 + 1e-9)
    out = quat.slerp(b, c, 0.5)
    assert np.all(np.isfinite(out)) and np.isclose(np.linalg.norm(out), 1.0)
    # A batch of fractions against one pair.
    t = np.linspace(0.0, 1.0, 5)
    np.testing.assert_allclose(quat.angle(quat.slerp(quat.IDENTITY, b, t)), t * np.pi / 2, atol=1e-12)


def test_mul_conj_rotate_take_jax_arrays_and_tracers():
    jax = pytest.importorskip("jax")
    jnp = jax.numpy
    a = random_quats(20, seed=19)
    b = random_quats(20, seed=20)
    v = np.random.default_rng(21).normal(size=(20, 3))
    ja, jb, jv = jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32), jnp.asarray(v, jnp.float32)
    for out, ref in [
        (quat.mul(ja, jb), quat.mul(a, b)),
        (quat.conj(ja), quat.conj(a)),
        (quat.rotate(ja, jv), quat.rotate(a, v)),
        (quat.rotate(ja, v), quat.rotate(a, v)),  # a JAX array and a NumPy one together
        (jax.jit(lambda q, r, x: quat.rotate(quat.mul(q, quat.conj(r)), x))(ja, jb, jv), quat.rotate(quat.mul(a, quat.conj(b)), v)),
    ]:
        assert isinstance(out, jax.Array)
        np.testing.assert_allclose(np.asarray(out), ref, atol=1e-5)
    # NumPy in, NumPy float64 out.
    assert isinstance(quat.mul(a, b), np.ndarray) and quat.mul(a, b).dtype == np.float64

"""Quaternion and rotation helpers in NumPy, the one convention of the package.

Every quaternion here is (w, x, y, z), MuJoCo's order, and broadcasts over leading
axes. Formats with another order (USD's numpy view, glTF, scipy) are converted at the
importer boundary, never in between. `mul`, `conj`, `rotate`, `to_matrix`, `yaw`, `exp` and `log` also
take JAX arrays (and tracers), so device code uses the same functions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def array_module(*arrays):
    """jax.numpy if any argument is a JAX array or tracer, else NumPy (dtypes left as given)."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def _xp(*arrays):
    """jax.numpy if any argument is a JAX array or tracer, else NumPy in float64."""
    if any(isinstance(a, jax.Array) for a in arrays):
        return jnp, [jnp.asarray(a) for a in arrays]
    return np, [np.asarray(a, dtype=np.float64) for a in arrays]

_AXES = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0]), "Z": np.array([0.0, 0.0, 1.0])}

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternions with a non-negative w (one representative of q and -q)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (apply b, then a)."""
    xp, (a, b) = _xp(a, b)
    aw, ax, ay, az = xp.moveaxis(a, -1, 0)
    bw, bx, by, bz = xp.moveaxis(b, -1, 0)
    return xp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def conj(q: np.ndarray) -> np.ndarray:
    """Conjugate, the inverse of a unit quaternion."""
    xp, (q,) = _xp(q)
    return q * xp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v [..., 3] by unit quaternions q [..., 4]."""
    xp, (q, v) = _xp(q, v)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * xp.cross(u, v)
    return v + w * t + xp.cross(u, t)


def from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation by `angle` radians about unit `axis` [..., 3]."""
    axis = np.asarray(axis, dtype=np.float64)
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half) * np.ones_like(axis[..., :1]), np.sin(half) * axis], axis=-1)


def from_euler(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Compose rotations about the axes of `order` (e.g. "ZXY"), in the order listed.

    BVH's convention: `Zrotation Xrotation Yrotation` means R = Rz * Rx * Ry.
    `angles_deg` is [..., len(order)] in degrees.
    """
    angles = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    q = np.broadcast_to(IDENTITY, angles.shape[:-1] + (4,))
    for i, name in enumerate(order):
        q = mul(q, from_axis_angle(_AXES[name], angles[..., i]))
    return q


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] acting on column vectors (JAX arrays too)."""
    xp, (q,) = _xp(q)
    w, x, y, z = xp.moveaxis(q, -1, 0)
    return xp.stack(
        [
            xp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            xp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            xp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Unit quaternions from rotation matrices [..., 3, 3] (column-vector convention)."""
    m = np.asarray(m, dtype=np.float64)
    # Shepperd's method: pick the largest of 4 candidates for numerical stability.
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = np.stack(
        [
            np.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - tr, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - tr, m[..., 1, 2] + m[..., 2, 1]], -1),
            np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - tr], -1),
        ],
        axis=-2,
    )
    diag = np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return normalize(q)


def yaw(q):
    """Heading about world Z (rad) of (w, x, y, z) quaternions [..., 4]."""
    xp = array_module(q)
    w, x, y, z = (q[..., i] for i in range(4))
    return xp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def exp(r):
    """The unit quaternion of a rotation vector r [3] (axis times angle)."""
    xp = array_module(r)
    angle = xp.linalg.norm(r)
    safe = xp.where(angle < 1e-8, 1.0, angle)
    s = xp.where(angle < 1e-8, 0.5, xp.sin(0.5 * safe) / safe)
    return xp.concatenate([xp.cos(0.5 * angle)[None], s * r])


def log(q):
    """The rotation vector [3] of a unit quaternion [4], the short way round."""
    xp = array_module(q)
    q = xp.where(q[0] < 0.0, -q, q)
    s = xp.linalg.norm(q[1:])
    safe = xp.where(s < 1e-8, 1.0, s)
    return xp.where(s < 1e-8, 2.0 * q[1:], q[1:] * (2.0 * xp.arctan2(s, q[0]) / safe))


def angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in [0, pi] of unit quaternions."""
    q = np.asarray(q, dtype=np.float64)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation from a to b by fraction t (broadcast over [...])."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-6
    safe = np.where(small, 1.0, sin_theta)
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(small, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)


# Basis change from a Y-up to MuJoCo's Z-up world: +90 degrees about X, so +Y -> +Z, +Z -> -Y.
Y_UP_TO_Z_UP = from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi / 2)

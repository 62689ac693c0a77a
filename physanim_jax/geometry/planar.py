"""Planar (SE(2)) maths: angles wrapped, 2-vectors rotated, root offsets (x, y, yaw) composed.

A root offset moves a character along the floor: turn by yaw about the world origin, then move
by (x, y). Clip loops, motion matching's re-rooting and the state machine's transitions all
compose them. Each function takes NumPy or JAX arrays (`quat.array_module`) and computes in the
given dtype.
"""

from __future__ import annotations

import numpy as np

from physanim_jax.geometry.quat import array_module


def wrap(a, centre=0.0, period: float = 2.0 * np.pi):
    """Angles shifted by multiples of `period` (2 pi: radians; 360 for degrees) into
    [centre - period / 2, centre + period / 2)."""
    xp = array_module(a, centre)
    half = 0.5 * period
    return centre + xp.mod(xp.asarray(a) - centre + half, period) - half


def sincos(angle):
    """(sin, cos) of `angle` (rad). JAX arrays: within 1e-7 of jnp.sin/cos for |angle| < 40,
    from polynomials that vectorise (XLA:CPU lowers jnp.sin and jnp.cos to a scalar library
    call per element, which dominated the motion-matching search's trigonometry of every
    database frame): Cody-Waite reduction to [-pi/4, pi/4], then Cephes' single-precision
    minimax polynomials. NumPy arrays: np.sin and np.cos."""
    xp = array_module(angle)
    if xp is np:
        return np.sin(angle), np.cos(angle)
    k = xp.round(angle * (2.0 / np.pi))
    r = angle - k * 1.5703125 - k * 4.837512969970703125e-4 - k * 7.549789948768648e-8  # pi/2 in three parts
    r2 = r * r
    s = r + r * r2 * (-1.6666654611e-1 + r2 * (8.3321608736e-3 + r2 * -1.9515295891e-4))
    c = 1.0 - 0.5 * r2 + r2 * r2 * (4.166664568298827e-2 + r2 * (-1.388731625493765e-3 + r2 * 2.443315711809948e-5))
    quadrant = k.astype(np.int32) & 3
    sin = xp.where(quadrant == 0, s, xp.where(quadrant == 1, c, xp.where(quadrant == 2, -s, -c)))
    cos = xp.where(quadrant == 0, c, xp.where(quadrant == 1, -s, xp.where(quadrant == 2, -c, s)))
    return sin, cos


def rotate(angle, v):
    """2-vectors v [..., 2] rotated by `angle` (rad, counter-clockwise)."""
    xp = array_module(angle, v)
    c, s = xp.cos(angle), xp.sin(angle)
    return xp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def compose(a, b):
    """The product a * b of root offsets (x, y, yaw) [..., 3]: b, then a."""
    xp = array_module(a, b)
    c, s = xp.cos(a[..., 2]), xp.sin(a[..., 2])
    return xp.stack([a[..., 0] + c * b[..., 0] - s * b[..., 1], a[..., 1] + s * b[..., 0] + c * b[..., 1], a[..., 2] + b[..., 2]], -1)


def inverse(a):
    """The inverse of root offsets (x, y, yaw) [..., 3]: compose(a, inverse(a)) = 0."""
    xp = array_module(a)
    c, s = xp.cos(a[..., 2]), xp.sin(a[..., 2])
    return xp.stack([-(c * a[..., 0] + s * a[..., 1]), s * a[..., 0] - c * a[..., 1], -a[..., 2]], -1)

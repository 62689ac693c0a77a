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

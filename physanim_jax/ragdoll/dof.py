"""Degrees of freedom from the animations: swing/twist axes, range of motion, joint limits.

Each non-root body has three candidate axes in its rest frame, in this order:
  0: swing 1, perpendicular to the bone;  1: swing 2 = bone x swing 1;  2: twist, along the
  bone (towards the primary child or the leaf's tip).
A body's rotation relative to its rest pose, H, is decomposed as
  H = R(swing1, a0) * R(swing2, a1) * R(twist, a2),
the order in which MuJoCo composes three hinges of one body, so the decomposition is exact
and the ragdoll's hinges reproduce it. An axis whose angle ranges over more than the
threshold across all clips is kept; the others are fixed at their rest angle (0).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from physanim_jax.geometry import planar, quat
from physanim_jax.ragdoll.config import RagdollConfig
from physanim_jax.ragdoll.topology import Topology
from physanim_jax.rig.skeleton import Motion

AXIS_NAMES = ("swing1", "swing2", "twist")


def swing_vectors(h: np.ndarray, twist_axis: np.ndarray) -> np.ndarray:
    """Rotation vectors [..., 3] (axis x angle) of the swing in H = swing * twist(twist_axis)."""
    proj = np.sum(h[..., 1:] * twist_axis, axis=-1, keepdims=True) * twist_axis
    twist = np.concatenate([h[..., :1], proj], axis=-1)
    norm = np.linalg.norm(twist, axis=-1, keepdims=True)
    twist = np.where(norm > 1e-9, twist / np.maximum(norm, 1e-9), quat.IDENTITY)
    swing = quat.normalize(quat.mul(h, quat.conj(twist)))
    vec = swing[..., 1:]
    sin = np.linalg.norm(vec, axis=-1, keepdims=True)
    return 2.0 * np.arctan2(sin, swing[..., :1]) * vec / np.maximum(sin, 1e-12)


def body_axes(topo: Topology, h: np.ndarray) -> np.ndarray:
    """[K, 3, 3] rows (swing1, swing2, twist) of each body's axes in its rest frame.

    The twist axis runs along the bone. Swing 1 is the direction in which the clips swing
    the bone the most (the principal axis of the swing rotation vectors of `h` [T, K, 4]),
    so that the middle hinge of the decomposition, the only one with a singularity (at
    +-90 degrees), carries the smaller swing: a knee flexes about swing 1.
    """
    axes = np.tile(np.eye(3), (len(topo.kept), 1, 1))
    for b in range(1, len(topo.kept)):
        j = topo.kept[b]
        t = quat.rotate(quat.conj(topo.rest_rot[j]), topo.tip[b] - topo.rest_pos[j])
        norm = np.linalg.norm(t)
        if norm < 1e-9:
            continue
        t = t / norm
        w = swing_vectors(h[:, b], t)
        plane = np.eye(3) - np.outer(t, t)
        cov = plane @ (w.T @ w) @ plane
        vals, vecs = np.linalg.eigh(cov)
        if vals[-1] > 1e-12:
            s1 = vecs[:, -1]
        else:
            # No swing in the clips: any perpendicular will do, from the least aligned frame axis.
            ref = np.eye(3)[np.argmin(np.abs(t))]
            s1 = ref - np.dot(ref, t) * t
        s1 = s1 - np.dot(s1, t) * t
        s1 /= np.linalg.norm(s1)
        s1 *= np.sign(s1[np.argmax(np.abs(s1))])  # deterministic sign
        axes[b] = np.stack([s1, np.cross(t, s1), t])
    return axes


def rest_offsets(topo: Topology) -> tuple[np.ndarray, np.ndarray]:
    """Each body's rest (position [K, 3], rotation [K, 4]) in its parent body's frame."""
    pos = np.zeros((len(topo.kept), 3))
    rot = np.tile(quat.IDENTITY, (len(topo.kept), 1))
    for b in range(len(topo.kept)):
        j = topo.kept[b]
        if topo.parent[b] < 0:
            pos[b], rot[b] = topo.rest_pos[j], topo.rest_rot[j]
            continue
        pj = topo.kept[topo.parent[b]]
        inv = quat.conj(topo.rest_rot[pj])
        pos[b] = quat.rotate(inv, topo.rest_pos[j] - topo.rest_pos[pj])
        rot[b] = quat.mul(inv, topo.rest_rot[j])
    return pos, quat.normalize(rot)


def relative_rotations(topo: Topology, rest_rel: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """H [..., K, 4]: each body's rotation relative to its rest pose in its parent body.

    `rotations` are the rig's local rotations [..., J, 4]; merged helpers in a body's chain
    fold into it, so body orientations match the rig's joints exactly.
    """
    out = np.empty(rotations.shape[:-2] + (len(topo.kept), 4))
    for b, chain in enumerate(topo.chain):
        q = rotations[..., chain[0], :]
        for j in chain[1:]:
            q = quat.mul(q, rotations[..., j, :])
        out[..., b, :] = quat.mul(quat.conj(rest_rel[b]), q)
    return out


def angles_from_rotations(h: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """[..., K, 3] hinge angles (a0, a1, a2) with H = R(s1, a0) R(s2, a1) R(t, a2)."""
    a = np.swapaxes(axes, -1, -2)  # columns s1, s2, t: a right-handed basis
    m = np.swapaxes(a, -1, -2) @ quat.to_matrix(h) @ a  # = Rx(a0) Ry(a1) Rz(a2)
    a1 = np.arcsin(np.clip(m[..., 0, 2], -1.0, 1.0))
    a0 = np.arctan2(-m[..., 1, 2], m[..., 2, 2])
    a2 = np.arctan2(-m[..., 0, 1], m[..., 0, 0])
    return np.stack([a0, a1, a2], axis=-1)


def rotations_from_angles(angles: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """[..., K, 4] H from hinge angles [..., K, 3] (the inverse of `angles_from_rotations`)."""
    h = quat.from_axis_angle(axes[..., 0, :], angles[..., 0])
    h = quat.mul(h, quat.from_axis_angle(axes[..., 1, :], angles[..., 1]))
    return quat.mul(h, quat.from_axis_angle(axes[..., 2, :], angles[..., 2]))


@dataclasses.dataclass(frozen=True, eq=False)
class RangeOfMotion:
    """Observed range per body axis, over all clips, and the limits derived from it.

    Attributes:
      low, high: [K, 3] observed min / max angle (radians).
      kept: [K, 3] bool, the axes that become hinges (never the root's).
      lower, upper: [K, 3] hinge limits: observed range widened by the margin. Angles are
        unwrapped about the clips' circular mean, so a range never jumps at +-pi.
    """

    low: np.ndarray
    high: np.ndarray
    kept: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


def unwrap_about_mean(angles: np.ndarray, axis: int = 0) -> np.ndarray:
    """Angles shifted by 2 pi to lie within pi of their circular mean (so ranges do not wrap)."""
    mean = np.arctan2(np.sin(angles).mean(axis=axis, keepdims=True), np.cos(angles).mean(axis=axis, keepdims=True))
    return planar.wrap(angles, mean)


def clip_rotations(topo: Topology, rest_rel: np.ndarray, motions: Sequence[Motion]) -> np.ndarray:
    """H [T_total, K, 4] of every frame of every clip, concatenated."""
    return np.concatenate([relative_rotations(topo, rest_rel, m.rotations) for m in motions], axis=0)


def range_of_motion(h: np.ndarray, axes: np.ndarray, config: RagdollConfig) -> RangeOfMotion:
    """The range of every body axis over the frames H [T, K, 4] (see the module doc)."""
    angles = unwrap_about_mean(angles_from_rotations(h, axes), axis=0)
    low, high = angles.min(axis=0), angles.max(axis=0)
    kept = (high - low) > np.deg2rad(config.dof_threshold_deg)
    kept[0] = False  # the root moves through its free joint
    margin = np.deg2rad(config.limit_margin_deg)
    return RangeOfMotion(low=low, high=high, kept=kept, lower=low - margin, upper=high + margin)

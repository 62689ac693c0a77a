"""The reference character's feet in pure JAX: where their soles are, and keeping planted ones
planted.

`make_soles(ragdoll)` describes, once on the host, points fixed on each leg's foot colliders (a
box's corners, points on a capsule's or sphere's end caps) and the body chain from the root to
them; `sole_points(soles, qpos)` is their world positions by forward kinematics
(`ragdoll.kinematics`), cheap enough to run every control step under vmap. The host-side
`world_sole_points` gives the same points from MuJoCo's own kinematics, for measuring clips.

`planted_slip` is what the motion-matching controller corrects each step: how far the point a
planted foot stands on moved along the floor for reasons other than the clip itself
(inertialization offsets decaying, rate and orientation warping), so the character can be moved
back by it, rigidly, instead of skating.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from physanim_jax.geometry import quat
from physanim_jax.ragdoll.builder import Ragdoll
from physanim_jax.ragdoll.kinematics import Tree, frames, make_tree

PLANTED_HEIGHT = 0.01
"""m: a foot is planted where its lowest point stays this close to the floor for three frames.
Mocap swing feet skim the floor (the DeepMimic walk's by 1.6-2.3 cm at 1.3-3.6 m/s for several
frames before touch-down), so a looser or one-frame test counts swings as standing."""


STANCE_HEIGHT = 0.03
"""m: a foot the animation plants stands (and can slide) only while its lowest point is this
close to the floor in the pose shown: inertialization offsets may lift it."""


class Soles(struct.PyTreeNode):
    """Points on the feet and the chain that carries them (host-built, device-read).

    Attributes:
      points: [F, P, 3] each leg's sole points in their body's frame.
      point_body: [F, P] index into `tree` of each point's body.
      tree: the body chain from the root to the feet (`ragdoll.kinematics.Tree`).
    """

    points: jax.Array
    point_body: jax.Array
    tree: Tree


def _geom_points(model: mujoco.MjModel, g: int) -> np.ndarray:
    """Points on geom `g` in its body's frame: a box's 8 corners, else each end cap's surface
    points along the geom's axes (a sphere has one cap)."""
    size = model.geom_size[g]
    if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
        local = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * size
    else:
        half = size[1] if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0
        axes = np.concatenate([np.eye(3), -np.eye(3)]) * size[0]
        local = np.concatenate([axes + [0.0, 0.0, e] for e in sorted({-half, half})])
    return model.geom_pos[g] + quat.rotate(np.broadcast_to(model.geom_quat[g], (len(local), 4)), local)


def make_soles(ragdoll: Ragdoll, legs: Sequence[Sequence[int]]) -> Soles:
    """The `Soles` of `legs` (per leg, its foot bodies as ragdoll body indices, e.g.
    `motion_matching.leg_bodies`); every leg must have the same number of sole points."""
    model = ragdoll.model
    feet_ids = [[int(ragdoll.body_ids[b]) for b in leg] for leg in legs]
    tree = make_tree(model, [b for leg in feet_ids for b in leg])
    where = {b: i for i, b in enumerate(tree.ids)}
    per_leg = []
    for leg in feet_ids:
        pts, owner = [], []
        for b in leg:
            for g in range(model.ngeom):
                if model.geom_bodyid[g] == b:
                    p = _geom_points(model, g)
                    pts.append(p)
                    owner += [where[b]] * len(p)
        per_leg.append((np.concatenate(pts), np.array(owner)))
    if len({len(p) for p, _ in per_leg}) != 1:
        raise ValueError("the feet have different collider shapes: their sole points cannot be stacked")
    return Soles(
        points=jnp.asarray(np.stack([p for p, _ in per_leg]), jnp.float32),
        point_body=jnp.asarray(np.stack([o for _, o in per_leg]), jnp.int32),
        tree=tree,
    )


def sole_points(soles: Soles, qpos: jax.Array) -> jax.Array:
    """[F, P, 3] world positions of the sole points at `qpos` [nq] (the root on its free joint)."""
    positions, rotations = frames(soles.tree, qpos)
    return positions[soles.point_body] + jnp.einsum("fpij,fpj->fpi", rotations[soles.point_body], soles.points)


def world_sole_points(ragdoll: Ragdoll, soles: Soles, qpos: np.ndarray) -> np.ndarray:
    """[T, F, P, 3] the same points in frames qpos [T, nq] from MuJoCo's C kinematics (host)."""
    model, data = ragdoll.model, mujoco.MjData(ragdoll.model)
    chain = np.asarray(soles.tree.ids)
    body = np.asarray(soles.point_body)
    points = np.asarray(soles.points, np.float64)
    out = np.empty((len(qpos),) + points.shape)
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        ids = chain[body]
        out[t] = data.xpos[ids] + quat.rotate(data.xquat[ids], points)
    return out


def planted_table(ragdoll: Ragdoll, soles: Soles, library) -> np.ndarray:
    """[C, T, F] whether each foot is planted in each frame of each clip of a `ClipLibrary`
    (`planted` of its lowest sole point, heights from the clip's floor: the 25th percentile of
    the lowest foot, as `clips.ground_offset` grounds it; padded frames repeat the last)."""
    from physanim_jax.kinematic.clips import GROUND_PERCENTILE

    qpos = np.asarray(library.qpos, np.float64)
    out = np.zeros(qpos.shape[:2] + (soles.points.shape[0],), bool)
    for c, n in enumerate(np.asarray(library.num_frames)):
        heights = world_sole_points(ragdoll, soles, qpos[c, :n])[..., 2].min(-1)  # [n, F]
        out[c, :n] = planted(heights - np.percentile(heights.min(1), GROUND_PERCENTILE))
        out[c, n:] = out[c, n - 1]
    return out


def planted(heights: np.ndarray, height: float = PLANTED_HEIGHT) -> np.ndarray:
    """[T, ...] whether each foot is planted in each frame of its lowest points' heights
    [T, ...]: within `height` of the floor in the frame before, this one and the next (ends
    compare with themselves)."""
    low = heights < height
    before = np.concatenate([low[:1], low[:-1]])
    after = np.concatenate([low[1:], low[-1:]])
    return low & before & after


def planted_slip(before: jax.Array, after: jax.Array, stands: jax.Array) -> jax.Array:
    """[2] the horizontal motion, from sole points `before` to `after` [F, P, 3], of a standing
    foot's (`stands` [F]) lowest point before: of the one that moved least when two stand (the
    other is landing or skids in the clip itself, and averaging would drag the planted one
    along); zeros when none stands."""
    lowest = jnp.argmin(before[..., 2], axis=-1)
    take = jax.vmap(lambda p, i: p[i])
    moved = take(after, lowest)[:, :2] - take(before, lowest)[:, :2]
    distance = jnp.where(stands, jnp.linalg.norm(moved, axis=-1), jnp.inf)
    return jnp.where(stands.any(), moved[jnp.argmin(distance)], 0.0)

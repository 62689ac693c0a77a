"""The ragdoll's forward kinematics in pure JAX: MuJoCo's rules for its joints (a free root,
hinges below it), cheap enough to run every control step under vmap.

`make_tree(model, bodies)` describes, once on the host, a body chain or the whole tree;
`frames(tree, qpos)` gives each body's world position and rotation, and `kinematics(tree, qpos,
qvel)` the whole tree's MuJoCo quantities (`xpos`, `xmat`, `xipos`, `cvel`, `subtree_com`, as
`mj_kinematics`, `mj_comPos` and `mj_comVel` leave them). The reference character's pose is
not simulated, only measured, so this replaces a round trip through the physics engine (whose
forward pass also runs collision detection and the constraint and mass-matrix stages the
measurement never reads).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from physanim_jax.geometry import quat


class Tree(struct.PyTreeNode):
    """Bodies in MuJoCo's order (parents first) and how each hangs from its parent.

    Attributes:
      body_pos, body_quat: [B, 3], [B, 4] each body's frame in its parent's (MuJoCo's).
      body_ipos: [B, 3] each body's centre of mass in its frame; mass: [B].
      hinge_adr, hinge_dof: [B, H] qpos and qvel addresses of each body's hinges (-1: none),
        in order; hinge_axis, hinge_pos: [B, H, 3] their axes and anchors in the body frame.
      parents: index into the tree of each body's parent (-1: the root, on the free joint).
      ids: the bodies' MuJoCo ids.
    """

    body_pos: jax.Array
    body_quat: jax.Array
    body_ipos: jax.Array
    mass: jax.Array
    hinge_adr: jax.Array
    hinge_dof: jax.Array
    hinge_axis: jax.Array
    hinge_pos: jax.Array
    parents: tuple[int, ...] = struct.field(pytree_node=False)
    ids: tuple[int, ...] = struct.field(pytree_node=False)


def make_tree(model: mujoco.MjModel, bodies: Sequence[int] | None = None) -> Tree:
    """The `Tree` of MuJoCo bodies `bodies` and every ancestor they need (None: every body but
    the world). Its root must be body 1 on a free joint and every other joint a hinge."""
    wanted = range(1, model.nbody) if bodies is None else bodies
    chain: set[int] = set()
    for body in wanted:
        while body > 0:
            chain.add(int(body))
            body = int(model.body_parentid[body])
    ids = sorted(chain)  # MuJoCo's body order puts parents first
    where = {b: i for i, b in enumerate(ids)}
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if not ids or ids[0] != 1 or [int(model.jnt_bodyid[j]) for j in free] != [1] or model.jnt_qposadr[free[0]] != 0:
        raise ValueError("the ragdoll's kinematics need its root, body 1, on the model's one free joint")
    hinges = []
    for b in ids[1:]:
        joints = [j for j in range(model.njnt) if model.jnt_bodyid[j] == b]
        if any(model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE for j in joints):
            raise ValueError(f"body {b}: the ragdoll's kinematics take hinge joints only below the root")
        hinges.append(joints)
    hinges.insert(0, [])
    width = max(1, max(len(h) for h in hinges))
    adr = np.full((len(ids), width), -1, np.int32)
    dof = np.full((len(ids), width), -1, np.int32)
    axis = np.zeros((len(ids), width, 3))
    pos = np.zeros((len(ids), width, 3))
    for i, joints in enumerate(hinges):
        for k, j in enumerate(joints):
            adr[i, k], dof[i, k] = model.jnt_qposadr[j], model.jnt_dofadr[j]
            axis[i, k], pos[i, k] = model.jnt_axis[j], model.jnt_pos[j]
    f32 = jnp.float32
    return Tree(
        body_pos=jnp.asarray(model.body_pos[ids], f32),
        body_quat=jnp.asarray(model.body_quat[ids], f32),
        body_ipos=jnp.asarray(model.body_ipos[ids], f32),
        mass=jnp.asarray(model.body_mass[ids], f32),
        hinge_adr=jnp.asarray(adr),
        hinge_dof=jnp.asarray(dof),
        hinge_axis=jnp.asarray(axis, f32),
        hinge_pos=jnp.asarray(pos, f32),
        parents=tuple(where.get(int(model.body_parentid[b]), -1) for b in ids),
        ids=tuple(ids),
    )


def _rotations(axes: jax.Array, angles: jax.Array) -> jax.Array:
    """[..., 3, 3] rotation matrices about unit `axes` [..., 3] by `angles` [...] (Rodrigues):
    a few array operations for every hinge at once, which XLA:CPU runs far faster than a chain
    of per-hinge quaternion products."""
    x, y, z = axes[..., 0], axes[..., 1], axes[..., 2]
    zero = jnp.zeros_like(x)
    k = jnp.stack([jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1), jnp.stack([-y, x, zero], -1)], -2)
    s, c = jnp.sin(angles)[..., None, None], jnp.cos(angles)[..., None, None]
    return jnp.eye(3) + s * k + (1.0 - c) * (k @ k)


def frames(tree: Tree, qpos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """([B, 3], [B, 3, 3]) each tree body's world position and rotation at `qpos` [nq]."""
    angles = jnp.where(tree.hinge_adr >= 0, qpos[jnp.maximum(tree.hinge_adr, 0)], 0.0)
    hinge = _rotations(tree.hinge_axis, angles)  # [B, H, 3, 3]
    fixed = quat.to_matrix(tree.body_quat)  # [B, 3, 3]
    positions, rotations = [], []
    for b, parent in enumerate(tree.parents):
        if parent < 0:  # a free joint places its body in the world directly
            pos, rot = qpos[:3], quat.to_matrix(qpos[3:7] / jnp.linalg.norm(qpos[3:7]))
        else:
            pos = positions[parent] + rotations[parent] @ tree.body_pos[b]
            rot = rotations[parent] @ fixed[b]
        for k in range(tree.hinge_adr.shape[1]):  # a padding slot turns by 0: the identity
            anchor = pos + rot @ tree.hinge_pos[b, k]
            rot = rot @ hinge[b, k]
            pos = anchor - rot @ tree.hinge_pos[b, k]  # the anchor stays put
        positions.append(pos)
        rotations.append(rot)
    return jnp.stack(positions), jnp.stack(rotations)


def _qpos_rate(tree: Tree, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
    """d qpos / dt [nq] for velocity `qvel` [nv]: the free joint's linear velocity is world, its
    angular velocity in the root's frame (dq/dt = q (0, w) / 2); a hinge's rate is its qvel."""
    dq = 0.5 * quat.mul(qpos[3:7], jnp.concatenate([jnp.zeros(1, qvel.dtype), qvel[3:6]]))
    rate = jnp.zeros_like(qpos).at[:3].set(qvel[:3]).at[3:7].set(dq)
    adr, dof = jnp.ravel(tree.hinge_adr), jnp.ravel(tree.hinge_dof)
    # Padding slots write past the end, which drops them.
    return rate.at[jnp.where(adr >= 0, adr, qpos.shape[0])].set(qvel[jnp.maximum(dof, 0)], mode="drop")


def kinematics(tree: Tree, qpos: jax.Array, qvel: jax.Array) -> tuple[jax.Array, ...]:
    """(xpos, xmat, xipos, cvel, subtree_com), [nbody, ...] each in MuJoCo's meanings, of a tree
    made of every body (`make_tree(model)`; body 0 the world at rest):
    cvel is each body's (angular, linear) velocity at the point subtree_com[1], the whole
    ragdoll's centre of mass. Velocities are the positions' and rotations' time derivatives
    (`jax.jvp` along qvel), so they are exactly those of the same motion."""
    if tree.ids != tuple(range(1, len(tree.ids) + 1)):
        raise ValueError("kinematics needs the tree of every body (make_tree(model))")
    (pos, rot), (vel, rot_rate) = jax.jvp(lambda q: frames(tree, q), (qpos,), (_qpos_rate(tree, qpos, qvel),))
    spin = rot_rate @ jnp.swapaxes(rot, -1, -2)  # [w]x = dR/dt R^T
    ang = jnp.stack([spin[:, 2, 1], spin[:, 0, 2], spin[:, 1, 0]], -1)
    ipos = pos + jnp.einsum("bij,bj->bi", rot, tree.body_ipos)
    # Subtree centres of mass, children into parents (bodies are in parents-first order).
    weighted, mass = list(tree.mass[:, None] * ipos), list(tree.mass)
    for b in range(len(tree.parents) - 1, 0, -1):
        weighted[tree.parents[b]] = weighted[tree.parents[b]] + weighted[b]
        mass[tree.parents[b]] = mass[tree.parents[b]] + mass[b]
    subtree = jnp.stack(weighted) / jnp.maximum(jnp.stack(mass), 1e-12)[:, None]
    lin = vel + jnp.cross(ang, subtree[0] - pos)  # the velocity of the point at the root's subtree com
    world = lambda a, first: jnp.concatenate([first[None].astype(a.dtype), a])  # body 0, at rest
    return (
        world(pos, jnp.zeros(3)),
        world(rot, jnp.eye(3)),
        world(ipos, jnp.zeros(3)),
        world(jnp.concatenate([ang, lin], -1), jnp.zeros(6)),
        world(subtree, subtree[0]),  # the world's subtree is the whole ragdoll
    )

"""Per-character features that observations, rewards and termination read.

Host side, once: `make_body_tables` (ids, masses, the six collider points per body) and
`make_reference_table` (the features of every clip frame, through MuJoCo's kinematics).
Device side: `features` from a physics state's `Kinematics`, `offset_features` to move a
clip frame's features by the playback's SE(2) root offset, and the character frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from physanim_jax.env.physics import Kinematics
from physanim_jax.geometry import quat
from physanim_jax.kinematic.clips import ClipLibrary, PlaybackState
from physanim_jax.ragdoll.builder import Collider, Ragdoll


class BodyTables(struct.PyTreeNode):
    """Constants about the ragdoll's K bodies, resolved once on the host.

    body_ids [K] and parent_ids [K] MuJoCo body ids; mass [K] kg; points [K, 6, 3] the six
    extreme points of each collider (along its three axes) in the body frame; root_rest [3, 3]
    the root's rest rotation (heading 0); observed [N_o] and head (scalar) body indices;
    qpos_adr, dof_adr [H] each hinge's address in qpos and qvel.
    """

    body_ids: jax.Array
    parent_ids: jax.Array
    mass: jax.Array
    points: jax.Array
    root_rest: jax.Array
    observed: jax.Array
    head: jax.Array
    qpos_adr: jax.Array
    dof_adr: jax.Array


class Features(NamedTuple):
    """One character's state as the reward and observations see it (world frame).

    points, point_vel [K, 6, 3]; body_pos, body_vel [K, 3] (body origins); local_rot [K, 3, 3]
    each body's rotation in its parent's frame (the root's: in the world); com, com_vel [3];
    heading: the root's yaw relative to its rest pose; root_ang_vel [3] the root's angular
    velocity; hinge_pos, hinge_vel [H] the hinge angles (rad) and their rates.
    """

    points: jax.Array
    point_vel: jax.Array
    body_pos: jax.Array
    body_vel: jax.Array
    local_rot: jax.Array
    com: jax.Array
    com_vel: jax.Array
    heading: jax.Array
    root_ang_vel: jax.Array
    hinge_pos: jax.Array
    hinge_vel: jax.Array


def collider_points(c: Collider) -> np.ndarray:
    """[6, 3] the collider's extreme points along its own three axes, in the body frame."""
    if c.kind == "box":
        extent = c.size
    elif c.kind == "capsule":
        extent = np.array([c.size[0], c.size[0], c.size[1] + c.size[0]])
    else:
        extent = np.full(3, c.size[0])
    local = np.concatenate([np.diag(extent), -np.diag(extent)])
    return c.pos + quat.rotate(c.quat, local)


def observed_body_names(ragdoll: Ragdoll, names: Sequence[str] = ()) -> list[str]:
    """The observed bodies: `names` (rig joint names, `EnvConfig.observed_bodies`), each checked
    to be a ragdoll body, or when empty the ragdoll's own (hips, hands, feet, head)."""
    if not names:
        return [ragdoll.body_names[b] for b in ragdoll.observed_bodies]
    missing = [n for n in names if n not in ragdoll.body_names]
    if missing:
        raise ValueError(f"observed bodies {missing} are not ragdoll bodies; bodies: {list(ragdoll.body_names)}")
    return list(names)


def make_body_tables(ragdoll: Ragdoll, observed_names: tuple[str, ...] = ()) -> BodyTables:
    """`BodyTables` of a ragdoll; `observed_names` (rig joint names) overrides its observed bodies."""
    model = ragdoll.model
    observed = [ragdoll.body_names.index(n) for n in observed_body_names(ragdoll, observed_names)]
    heads = [b for b in range(ragdoll.num_bodies) if ragdoll.topology.part[b] == "head" and b not in ragdoll.topology.parent]
    if not heads:
        raise ValueError(f"{ragdoll.rig.source}: the ragdoll has no head body (needed for DReCon's fall factor)")
    return BodyTables(
        body_ids=jnp.asarray(ragdoll.body_ids, jnp.int32),
        parent_ids=jnp.asarray(model.body_parentid[ragdoll.body_ids], jnp.int32),
        mass=jnp.asarray(model.body_mass[ragdoll.body_ids], jnp.float32),
        points=jnp.asarray(np.stack([collider_points(c) for c in ragdoll.colliders]), jnp.float32),
        root_rest=jnp.asarray(quat.to_matrix(model.qpos0[3:7]), jnp.float32),
        observed=jnp.asarray(observed, jnp.int32),
        head=jnp.asarray(heads[0], jnp.int32),
        qpos_adr=jnp.asarray(ragdoll.qpos_adr, jnp.int32),
        dof_adr=jnp.asarray(ragdoll.dof_adr, jnp.int32),
    )


def features(tables: BodyTables, kin: Kinematics) -> Features:
    """`Features` of one character from its `Kinematics`."""
    ids = tables.body_ids
    xpos, xmat = kin.xpos[ids], kin.xmat[ids]
    origin = kin.subtree_com[ids[0]]  # cvel's linear part is the velocity at this point
    ang, lin = kin.cvel[ids, :3], kin.cvel[ids, 3:]
    points = xpos[:, None] + jnp.einsum("kij,kpj->kpi", xmat, tables.points)
    point_vel = lin[:, None] + jnp.cross(ang[:, None], points - origin)
    body_vel = lin + jnp.cross(ang, xpos - origin)
    xipos = kin.xipos[ids]
    weights = tables.mass / jnp.sum(tables.mass)
    com = weights @ xipos
    com_vel = weights @ (lin + jnp.cross(ang, xipos - origin))
    local_rot = jnp.swapaxes(kin.xmat[tables.parent_ids], -1, -2) @ xmat
    rel = xmat[0] @ tables.root_rest.T
    heading = jnp.arctan2(rel[1, 0], rel[0, 0])
    hinges = (kin.qpos[tables.qpos_adr], kin.qvel[tables.dof_adr])
    return Features(points, point_vel, xpos, body_vel, local_rot, com, com_vel, heading, ang[0], *hinges)


def yaw_matrix(yaw: jax.Array) -> jax.Array:
    """[3, 3] rotation about world Z."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])])


def offset_features(f: Features, offset: jax.Array) -> Features:
    """Features moved by an SE(2) root offset (x, y, yaw), as clip playback moves the root."""
    rot = yaw_matrix(offset[2])
    shift = jnp.array([offset[0], offset[1], 0.0])
    return Features(
        points=f.points @ rot.T + shift,
        point_vel=f.point_vel @ rot.T,
        body_pos=f.body_pos @ rot.T + shift,
        body_vel=f.body_vel @ rot.T,
        local_rot=f.local_rot.at[0].set(rot @ f.local_rot[0]),
        com=rot @ f.com + shift,
        com_vel=rot @ f.com_vel,
        heading=f.heading + offset[2],
        root_ang_vel=rot @ f.root_ang_vel,
        hinge_pos=f.hinge_pos,
        hinge_vel=f.hinge_vel,
    )


def to_character_frame(f: Features, vectors: jax.Array, positions: bool) -> jax.Array:
    """Vectors [..., 3] in the character frame: origin at the COM (for positions), yaw-only axes."""
    rot = yaw_matrix(f.heading)
    return ((vectors - f.com) if positions else vectors) @ rot


class ReferenceTable(struct.PyTreeNode):
    """`Features` [C, T, ...] of every frame of every clip of a `ClipLibrary`."""

    features: Features


def host_kinematics(model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray) -> Kinematics:
    """`Kinematics` [T, ...] of poses qpos [T, nq], qvel [T, nv] through MuJoCo's C kinematics."""
    data = mujoco.MjData(model)
    out = {k: [] for k in Kinematics._fields}
    for q, v in zip(qpos, qvel):
        data.qpos[:], data.qvel[:] = q, v
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_comVel(model, data)
        for k in Kinematics._fields:
            out[k].append(np.array(getattr(data, k)))
    xmat = np.stack(out["xmat"]).reshape(len(qpos), -1, 3, 3)
    return Kinematics(**{k: np.stack(v) for k, v in out.items() if k != "xmat"}, xmat=xmat)


def make_reference_table(model: mujoco.MjModel, tables: BodyTables, library: ClipLibrary) -> ReferenceTable:
    """The reference ragdoll of every clip frame: kinematics (no physics), then `features`."""
    per_clip = []
    for c in range(library.qpos.shape[0]):
        kin = host_kinematics(model, np.asarray(library.qpos[c], np.float64), np.asarray(library.qvel[c], np.float64))
        kin = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), kin)
        per_clip.append(jax.vmap(lambda k: features(tables, k))(kin))
    return ReferenceTable(features=jax.tree.map(lambda *a: jnp.stack(a), *per_clip))


def reference_features(table: ReferenceTable, state: PlaybackState) -> Features:
    """The reference ragdoll's `Features` at a playback state."""
    f = jax.tree.map(lambda a: a[state.clip, state.frame], table.features)
    return offset_features(f, state.offset)


QUANTITIES = {
    "bodies": "the character's bodies are ragdoll.bodies (MuJoCo bodies of those names); K of them",
    "body_position": "the body frame's origin in world (MuJoCo xpos), not its centre of mass",
    "body_velocity": "the world linear velocity of the body frame's origin (mj_objectVelocity of the mjOBJ_XBODY,"
    " world-oriented; equivalently cvel's linear part moved from subtree_com[root] to xpos)",
    "com": "sum_k m_k c_k / sum_k m_k over the K bodies: m_k ragdoll.bodies[k].mass, c_k the body's centre of mass"
    " in world (MuJoCo xipos, from the MJCF's inertial pos)",
    "com_velocity": "sum_k m_k v_k / sum_k m_k, v_k the world linear velocity at c_k",
    "heading": "atan2(R[1, 0], R[0, 0]) with R = R_root R_rest^T: R_root the root body's world rotation, R_rest"
    " the root's rest rotation (the MJCF's qpos0[3:7] as a matrix): the yaw of the root relative to its rest pose",
    "yaw_matrix": "Y(h) = [[cos h, -sin h, 0], [sin h, cos h, 0], [0, 0, 1]]",
    "character_frame": "positions p -> Y(heading)^T (p - com), vectors v -> Y(heading)^T v, each character with its"
    " own com and heading ('character' rows: the simulated character's quantities in the simulated frame,"
    " the reference's in the reference frame)",
    "root_angular_velocity": "the root body's world angular velocity (cvel[root, 0:3])",
    "root_rotation": "R_root, the root body's world rotation (MuJoCo xmat)",
    "hinge_angles": "qpos at each action's joint (action.layout order)",
    "hinge_velocities": "qvel at each action's joint",
}
"""What the observation terms read (`features`), in words: the sidecar's observation.quantities;
the controller's desired_velocity and controller_flags come from `kinematic.controllers.CONTROLLERS`."""

"""Rig pose <-> ragdoll qpos. Exact on the kept axes; the others map to their rest angle.

qpos layout: the root's free joint (world position of the root joint, 3; its world
orientation (w, x, y, z), 4), then the hinges in `Ragdoll` order (`qpos_adr`).
Going back to the rig, merged helpers and pruned joints take their rest rotation, and
non-root joints their rest offset.
"""

from __future__ import annotations

import numpy as np

from physanim_jax.geometry import planar, quat
from physanim_jax.ragdoll import dof
from physanim_jax.ragdoll.builder import Ragdoll
from physanim_jax.rig.skeleton import Motion


def pose_to_qpos(ragdoll: Ragdoll, root_pos: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """qpos [..., nq] of rig poses: root world position [..., 3], local rotations [..., J, 4]."""
    topo = ragdoll.topology
    h = dof.relative_rotations(topo, ragdoll.rest_rot, rotations)
    angles = dof.angles_from_rotations(h, ragdoll.axes)[..., ragdoll.hinge_body, ragdoll.hinge_axis]
    # Wrap into the window centred on each hinge's limits, so a range that crosses +-pi holds.
    centre = 0.5 * (ragdoll.lower + ragdoll.upper)
    angles = planar.wrap(angles, centre)
    qpos = np.zeros(rotations.shape[:-2] + (ragdoll.model.nq,))
    qpos[..., 0:3] = root_pos
    qpos[..., 3:7] = quat.normalize(rotations[..., topo.kept[0], :])
    qpos[..., ragdoll.qpos_adr] = angles
    return qpos


def motion_to_qpos(ragdoll: Ragdoll, motion: Motion) -> np.ndarray:
    """[T, nq] qpos of every frame of a clip."""
    return pose_to_qpos(ragdoll, motion.root_positions, motion.rotations)


def qpos_to_pose(ragdoll: Ragdoll, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rig local (translations [..., J, 3], rotations [..., J, 4]) of ragdoll qpos [..., nq]."""
    rig, topo = ragdoll.rig, ragdoll.topology
    batch = qpos.shape[:-1]
    angles = np.zeros(batch + (ragdoll.num_bodies, 3))
    angles[..., ragdoll.hinge_body, ragdoll.hinge_axis] = qpos[..., ragdoll.qpos_adr]
    h = dof.rotations_from_angles(angles, ragdoll.axes)
    rotations = np.broadcast_to(rig.rest_rotations, batch + rig.rest_rotations.shape).copy()
    for b in range(1, ragdoll.num_bodies):
        j = topo.kept[b]
        rotations[..., j, :] = quat.mul(rig.rest_rotations[j], h[..., b, :])
    rotations[..., topo.kept[0], :] = quat.normalize(qpos[..., 3:7])
    translations = np.broadcast_to(rig.offsets, batch + rig.offsets.shape).copy()
    translations[..., topo.kept[0], :] = qpos[..., 0:3]
    return translations, quat.normalize(rotations)


def qpos_to_motion(ragdoll: Ragdoll, qpos: np.ndarray, fps: float, name: str = "ragdoll") -> Motion:
    """A clip of the rig from a ragdoll trajectory qpos [T, nq]."""
    translations, rotations = qpos_to_pose(ragdoll, qpos)
    return Motion(name=name, fps=fps, translations=translations, rotations=rotations, source=ragdoll.rig.source)

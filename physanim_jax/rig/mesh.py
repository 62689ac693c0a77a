"""A character's own skinned mesh, read from the file its rig came from, at its bind pose in
the rig's axes and unit (Z-up metres): what `render` draws instead of capsules. The format
readers make them (`loaders.load_skinned_meshes`).

Linear blend skinning as glTF and UsdSkel define it: a vertex's posed position is the weighted
sum over its bones of `joint_world(t) @ inverse(bind_world) @ vertex`. A bone is a rig joint;
its bind pose is where the mesh was bound to it (glTF's inverseBindMatrices, UsdSkel's
bindTransforms), which need not be the rig's rest pose. Joints of the file's skin that the rig
folded away (an unanimated "_end" leaf, a second tree) are skinned by their nearest rig ancestor.
"""

from __future__ import annotations

import dataclasses
import io

import numpy as np

from physanim_jax.geometry import quat
from physanim_jax.rig.skeleton import RigImportError, locals_from_world

MAX_TEXTURE_SIDE = 1024
"""Textures are scaled down to at most this many pixels a side: a 4k texture in every rendered
model would cost 64 MB of MuJoCo's memory for a picture a few hundred pixels wide."""


@dataclasses.dataclass(frozen=True, eq=False)
class SkinnedMesh:
    """One drawable part of a character (a glTF primitive, a USD mesh), at its bind pose.

    Vertices and bind poses share one frame, the file's bind space in the rig's axes and unit:
    UsdSkel's is the world at the bind pose; glTF's is whatever its inverse bind matrices were
    made in (CesiumMan's leave out its Z-up root node). Skinning needs only that they agree.

    Attributes:
      name: what the file calls it.
      vertices: [V, 3] positions (metres) at the bind pose.
      faces: [F, 3] vertex indices of triangles.
      texcoords: [V, 2] texture coordinates (origin at the image's top left, as glTF's), or None.
      texture: [H, W, 3] uint8 base colour image, or None.
      rgba: [4] base colour (multiplies the texture where there is one).
      bones: [B] rig joint of each bone.
      bind_positions, bind_rotations: [B, 3], [B, 4] each bone's pose at the bind pose.
      bone_vertices, bone_weights: per bone, the vertices it moves and their weights (each
        vertex's weights sum to 1).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    texcoords: np.ndarray | None
    texture: np.ndarray | None
    rgba: np.ndarray
    bones: np.ndarray
    bind_positions: np.ndarray
    bind_rotations: np.ndarray
    bone_vertices: tuple[np.ndarray, ...]
    bone_weights: tuple[np.ndarray, ...]


def skin_weights(path: str, joints: np.ndarray, weights: np.ndarray, bone_of: np.ndarray, where: str) -> tuple[list, list, np.ndarray]:
    """Per-vertex influences -> MuJoCo's per-bone lists. `joints`, `weights`: [V, K] (indices into
    the file's joint list, their weights); `bone_of`: [file joints] the rig joint each skins
    with. Returns (bone_vertices, bone_weights, bones): the rig joints that move any vertex, each
    with its vertices and weights (summed where folded joints share a rig joint, normalised per vertex)."""
    joints = np.asarray(joints, np.int64)
    if joints.size and (joints.min() < 0 or joints.max() >= len(bone_of)):
        raise RigImportError(path, f"a vertex names joint {int(joints.max())} of a skin of {len(bone_of)}", where=where)
    weights = np.where(np.isfinite(weights), np.maximum(weights, 0.0), 0.0)
    total = weights.sum(axis=1)
    if np.any(total <= 0):
        raise RigImportError(path, f"vertex {int(np.argmax(total <= 0))} has no positive skin weight", where=where)
    weights = weights / total[:, None]
    rig_joint = bone_of[joints]  # [V, K]
    bones = np.unique(rig_joint[weights > 0])
    vertices, per_bone = [], []
    for b in bones:
        w = np.where(rig_joint == b, weights, 0.0).sum(axis=1)
        v = np.nonzero(w > 0)[0]
        vertices.append(v.astype(np.int32))
        per_bone.append(w[v].astype(np.float32))
    return vertices, per_bone, bones


def triangles(path: str, faces: np.ndarray, num_vertices: int, where: str) -> np.ndarray:
    """[F, 3] int32 triangle indices, each checked to name a vertex."""
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= num_vertices):
        raise RigImportError(path, f"a triangle names vertex {int(faces.max())} of {num_vertices}", where=where)
    return faces.astype(np.int32)


def decode_texture(path: str, data: bytes, where: str) -> np.ndarray:
    """[H, W, 3] uint8 of an image file's bytes (PNG, JPEG...), at most `MAX_TEXTURE_SIDE` a side."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as image:
            image.thumbnail((MAX_TEXTURE_SIDE, MAX_TEXTURE_SIDE))  # draft mode for JPEGs: decoded small
            return np.asarray(image.convert("RGB"))
    except (OSError, ValueError, Image.DecompressionBombError) as e:
        why = "too many pixels" if isinstance(e, Image.DecompressionBombError) else "not a PNG, JPEG or other image Pillow reads"
        raise RigImportError(path, f"texture is not a readable image ({why})", where=where) from None


def bind_poses(world: np.ndarray, basis: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """(positions [B, 3], rotations [B, 4]) of column-vector world matrices [B, 4, 4] in the file's
    frame and unit, carried into the rig's (`skeleton.change_basis`'s basis and scale); a scale
    in a matrix is dropped (its nearest rotation, `skeleton.locals_from_world`), as the importers
    drop node scales."""
    positions, rotations = locals_from_world(np.swapaxes(world, -1, -2)[:, None], np.array([-1]))  # B one-joint "frames"
    return scale * quat.rotate(basis, positions[:, 0]), quat.mul(quat.mul(basis, rotations[:, 0]), quat.conj(basis))

"""One entry point for every rig format: `load(rig_path, motion_paths)`."""

from __future__ import annotations

import importlib
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from physanim_jax.rig.formats import MESH_READERS, MULTI_CLIP_READERS, READ_SUFFIXES
from physanim_jax.rig.mesh import SkinnedMesh
from physanim_jax.rig.skeleton import Motion, Rig, RigImportError, name_list


def detect_format(path: str | os.PathLike) -> str:
    """The format (`formats.READ_SUFFIXES`: "bvh", "usd", "fbx", "gltf" or "deepmimic") from the suffix."""
    path = str(path)
    suffix = os.path.splitext(path)[1].lower()
    for name, suffixes in READ_SUFFIXES.items():
        if suffix in suffixes:
            return name
    listed = [", ".join(READ_SUFFIXES[f]) for f in ("bvh", "usd", "fbx", "gltf")]
    raise RigImportError(path, f"unknown rig format {suffix!r}; expected {', '.join(listed)} or a DeepMimic .txt")


def _loader(fmt: str, path: str | os.PathLike):
    """The `load_<format>(path, scale=...) -> (rig, motions)` reader of a multi-clip format."""
    if fmt not in MULTI_CLIP_READERS:
        raise RigImportError(path, f"a {fmt} file cannot add clips to a USD, FBX or glTF rig; pass clips in one of those formats")
    module, reader = MULTI_CLIP_READERS[fmt]
    return getattr(importlib.import_module(module), reader)


def is_deepmimic_motion(path: str | os.PathLike) -> bool:
    """Whether a DeepMimic file is a motion clip ("Frames") rather than a character ("Skeleton");
    False for what cannot be read, which the character reader then reports."""
    from physanim_jax.rig import deepmimic

    try:
        data = deepmimic._read_json(path)
    except RigImportError:
        return False
    return "Frames" in data


def load(rig_path: str | os.PathLike, motion_paths: Sequence[str | os.PathLike] = (), scale: float | None = None) -> tuple[Rig, list[Motion]]:
    """Read a rig and its clips.

    Args:
      rig_path: a BVH file, a USD stage (.usd/.usda/.usdc/.usdz), an FBX file, a glTF file
        (.glb/.gltf), or a DeepMimic character file.
      motion_paths: extra clips of the same rig. BVH, USD, FBX and glTF rig files contribute
        their own animations first (their clips may come from any of USD, FBX and glTF); a
        DeepMimic character needs its clips here.
      scale: metres per file unit; None reads it from the file or guesses from the height.

    Returns:
      (rig, motions), in metres and Z-up. Raises `RigImportError` naming the file and the
      problem, on one line, including a clip whose joints do not match the rig and files beyond
      `skeleton.LIMITS` (joints, depth, frames, frame rate, units, magnitudes).
    """
    fmt = detect_format(rig_path)
    if fmt == "bvh":
        from physanim_jax.rig import bvh

        rig, first = bvh.load_bvh(rig_path, scale=scale)
        motions = [first]
        for p in motion_paths:
            other_rig, m = bvh.load_bvh(p, scale=rig.source_info["scale"])
            check_same_rig(rig, other_rig, p)
            motions.append(m)
    elif fmt in MULTI_CLIP_READERS:
        read = _loader(fmt, rig_path)
        rig, motions = read(rig_path, scale=scale)
        for p in motion_paths:
            other_rig, more = _loader(detect_format(p), p)(p, scale=scale)
            check_same_rig(rig, other_rig, p)
            motions.extend(more)
    else:
        from physanim_jax.rig import deepmimic

        if is_deepmimic_motion(rig_path):
            raise RigImportError(rig_path, "this is a DeepMimic motion clip; pass the character file (e.g. humanoid3d.txt) as the rig and the clip as a motion")
        rig, motions = deepmimic.load_deepmimic(rig_path, list(motion_paths))
    if not motions:
        raise RigImportError(
            rig_path,
            "no animation: the ragdoll's degrees of freedom come from at least one clip; pass one with --motion CLIP "
            "(physanim ragdoll, reference) or rig.motions=[CLIP] (physanim train)",
        )
    return rig, motions


def check_same_rig(rig: Rig, other: Rig, path: str | os.PathLike) -> None:
    """Raise unless `other` has the same joints and hierarchy as `rig`."""
    if other.joint_names != rig.joint_names or not np.array_equal(other.parents, rig.parents):
        missing = sorted(set(rig.joint_names) ^ set(other.joint_names))
        detail = f"joints differ: {name_list(missing, shown=6)}" if missing else "joint order or hierarchy differs"
        raise RigImportError(path, f"motion is for another rig than {rig.source} ({detail})")


def load_skinned_meshes(rig: Rig) -> list[SkinnedMesh]:
    """The skinned meshes of the file `rig` was imported from (`formats.MESH_READERS`); [] for
    a format or a file without one (BVH, DeepMimic, FBX, a skeleton-only glTF or USD). The
    file is read again, so one that has moved since training is a FileNotFoundError."""
    if rig.source_format not in MESH_READERS:
        return []
    if not Path(rig.source).is_file():
        raise FileNotFoundError(f"{rig.source}: the character's file is gone; its mesh is read from it")
    module, reader = MESH_READERS[rig.source_format]
    return getattr(importlib.import_module(module), reader)(rig)

"""Write a `PlayResult`: the simulated animation on the original rig, beside the reference.

- `.usda` / `.usdc` / `.usd`: one stage, two skeletons side by side ("simulated" first, then
  "reference"), the per-frame tracking error as the time-sampled attribute
  `physanim:tracking_error` on the simulated SkelRoot.
- `.bvh`: BVH holds one skeleton, so the simulated clip goes to OUT, the reference to
  OUT_reference.bvh, and the tracking error to OUT_tracking_error.csv.
- `.glb` / `.gltf`: on a character imported from glTF, a copy of its file (mesh, skin and
  materials untouched) with two added animations, "simulated" and "reference"; on any other
  character, a skeleton-only glTF with the same two animations.
Every file is written atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

from physanim_jax.io import atomic_write_text
from physanim_jax.play.rollout import PlayResult
from physanim_jax.rig.formats import WRITE_SUFFIXES

SUFFIXES = tuple(s for suffixes in WRITE_SUFFIXES.values() for s in suffixes)


def check_output(out: str | os.PathLike) -> Path:
    """`out` if its format is known and its folder exists and is writable; else ValueError/OSError
    (checked before anything is simulated, so a bad path costs nothing)."""
    out = Path(out)
    if out.suffix.lower() not in SUFFIXES:
        raise ValueError(f"{out}: the output must end in {', '.join(SUFFIXES)}")
    folder = out.absolute().parent
    if not folder.is_dir():
        raise FileNotFoundError(f"{out}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise PermissionError(f"{out}: folder {folder} is not writable")
    return out


def result_paths(out: str | os.PathLike) -> list[Path]:
    """The files `write_result` writes for `out`: OUT alone, or for BVH also OUT_reference.bvh
    and OUT_tracking_error.csv (so a command can refuse to replace any of them first)."""
    out = Path(out)
    if out.suffix.lower() != ".bvh":
        return [out]
    return [out, out.with_name(f"{out.stem}_reference.bvh"), out.with_name(f"{out.stem}_tracking_error.csv")]


def write_result(result: PlayResult, out: str | os.PathLike) -> list[Path]:
    """Write `result` at `out` (format by extension, see the module doc); the paths written
    (`result_paths`)."""
    tracks = {"simulated": result.simulated, "reference": result.reference}
    written = write_tracks(result.rig, tracks, out, extra={"simulated": {"tracking_error": result.tracking_error}})
    if Path(out).suffix.lower() == ".bvh":
        csv = result_paths(out)[2]
        dt = 1.0 / result.simulated.fps
        atomic_write_text(
            csv,
            "frame,time_s,tracking_error_m\n" + "".join(f"{i},{i * dt:.6f},{e:.6f}\n" for i, e in enumerate(result.tracking_error)),
        )
        written.append(csv)
    return written


def write_tracks(rig, tracks: dict, out: str | os.PathLike, extra: dict | None = None) -> list[Path]:
    """Write clips of `rig` (track name -> Motion) at `out`: one USD stage or glTF file holding
    every track (USD: `extra`'s time-sampled attributes per track), or BVH, which holds one
    skeleton: the first track at OUT, each other at OUT_<name>.bvh. The paths written."""
    out = check_output(out)
    if out.suffix.lower() in WRITE_SUFFIXES["usd"]:
        from physanim_jax.rig.usd import save_usd

        save_usd(rig, tracks, out, extra=extra or {})
        return [out]
    if out.suffix.lower() in WRITE_SUFFIXES["gltf"]:
        save_character_gltf(rig, tracks, out)
        return [out]
    from physanim_jax.rig.bvh import save_bvh

    written = []
    for k, (name, motion) in enumerate(tracks.items()):
        path = out if k == 0 else out.with_name(f"{out.stem}_{name}.bvh")
        save_bvh(rig, motion, path)
        written.append(path)
    return written


def save_character_gltf(rig, tracks: dict, out: str | os.PathLike, meshes: list | None = None) -> None:
    """The tracks as the character in glTF: a glTF character's own file with them added (its
    meshes, skin and textures kept); any other character's skeleton with its skinned meshes
    where its file has them (a USD character's, `loaders.load_skinned_meshes`; `meshes` if
    already read)."""
    from physanim_jax.rig.gltf import save_gltf
    from physanim_jax.rig.loaders import load_skinned_meshes

    source = gltf_source(rig)
    if source is None and meshes is None:
        meshes = load_skinned_meshes(rig)
    save_gltf(rig, tracks, out, source=source, meshes=() if source is not None else meshes)


def gltf_source(rig) -> str | None:
    """The glTF file `rig` was imported from, to copy into a glTF result; None for a rig from
    another format. A glTF character whose file has moved since training is an error, not a
    silent skeleton-only result."""
    if rig.source_format != "gltf":
        return None
    if not Path(rig.source).is_file():
        raise FileNotFoundError(f"{rig.source}: the character's glTF file is gone; a glTF result copies its mesh and skin from it")
    return rig.source

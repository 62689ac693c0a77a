"""`physanim view`: one self-contained HTML file that plays a play result in the browser.

The reference and the simulated ragdoll (their colliders: capsules, boxes, spheres) over a
checker floor, a timeline to scrub, play/pause, speed, and the tracking error plotted under it,
falls marked. A character imported from glTF is also drawn as itself: the play result's glTF
(its own mesh, skin and textures, animated by the simulation, as `play --out result.glb`
writes it) is inlined and skinned by three.js's GLTFLoader, the ragdolls then an option. three.js
(r160, MIT, `assets/viewer/`) is inlined and imported from Blob URLs, and the frames are inlined
as JSON, so the file opens anywhere with no network and no server.
"""

from __future__ import annotations

import base64
import html
import os
import re
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from physanim_jax.assets import ASSETS
from physanim_jax.io import strict_json

if TYPE_CHECKING:
    from physanim_jax.play.rollout import PlayResult

VIEWER = ASSETS / "viewer"
MODULES = ("three.module.min.js", "BufferGeometryUtils.js", "GLTFLoader.js")
"""The inlined ES modules, each importing only those before it (the page rewrites the specifiers)."""
GEOM_KINDS = {2: "sphere", 3: "capsule", 6: "box"}
"""MuJoCo geom types (mjGEOM_SPHERE, CAPSULE, BOX) the ragdoll builder makes, by viewer name."""


def _script_text(text: str) -> str:
    """Text safe inside a <script> element (a literal "</" would end it)."""
    return text.replace("</", "<\\/")


def _script_json(data: dict) -> str:
    """`data` as JSON safe inside a <script> element: every "<", ">" and "&" as a \\u escape (they
    only occur in strings, where the escape is the same character). Escaping "</" alone is not
    enough: a title holding "<!--<script" makes the HTML parser take the element's own
    "</script>" as the inner one's and run the page's code on as data, leaving it blank. A
    NaN or infinity becomes null, which the browser's JSON parser reads (it refuses NaN)."""
    text = strict_json(data, separators=(",", ":"))  # NaN (a diverged frame) is no JSON: null
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def view_data(result: PlayResult, title: str, reference_only: bool = False) -> dict:
    """What the viewer draws: each body collider's kind and size, and per frame each collider's
    world pose (x, y, z, qw, qx, qy, qz) in both characters, the simulated root and the error (m).
    `reference_only`: a kinematic controller's preview (`physanim reference`): the simulated
    character is hidden (its frames are the reference's) and the curve is `tracking_error` read
    as the command velocity error (m/s)."""
    import mujoco

    model = result.ragdoll.model
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0]
    unknown = {int(model.geom_type[g]) for g in geoms} - set(GEOM_KINDS)
    if unknown:
        raise ValueError(f"the viewer draws spheres, capsules and boxes; the ragdoll has geom types {sorted(unknown)}")
    data = mujoco.MjData(model)
    quat = np.empty(4)

    def poses(qpos: np.ndarray) -> list[list[float]]:
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        out = []
        for g in geoms:
            mujoco.mju_mat2Quat(quat, data.geom_xmat[g])
            out.append([round(float(v), 4) for v in (*data.geom_xpos[g], *quat)])
        return out

    frames = []
    for t, (ref, sim) in enumerate(zip(result.reference_qpos, result.simulated_qpos, strict=True)):
        frames.append({
            "reference": poses(ref),
            "simulated": poses(sim),
            "simulated_root": [round(float(v), 4) for v in sim[:3]],
            "error": round(float(result.tracking_error[t]), 5),
        })  # fmt: skip
    curve = {"label": "command velocity error", "unit": "cm/s"} if reference_only else {"label": "tracking error", "unit": "cm"}
    return {
        "title": title,
        "reference_only": reference_only,
        "curve": curve,
        "fps": float(result.simulated.fps),
        "failed_at": result.failed_at,
        "geoms": [{"type": GEOM_KINDS[int(model.geom_type[g])], "size": [float(s) for s in model.geom_size[g]]} for g in geoms],
        "frames": frames,
    }


def check_html(out: str | os.PathLike) -> Path:
    """`out` if it names an .html file, else ValueError (checked before anything is simulated)."""
    out = Path(out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"{out}: the output must end in .html")
    return out


def character_gltf(result: PlayResult, reference_only: bool = False) -> bytes | None:
    """The play result as the character in glTF (.glb bytes: mesh, skin, textures, and the
    simulated and reference tracks as animations; `play.write.save_character_gltf`), or None
    when its file has no mesh to skin (BVH, FBX, DeepMimic, a skeleton-only USD).
    `reference_only`: the reference track alone."""
    from physanim_jax.play.write import gltf_source, save_character_gltf
    from physanim_jax.rig.loaders import load_skinned_meshes

    meshes = None if gltf_source(result.rig) is not None else load_skinned_meshes(result.rig)
    if meshes == []:
        return None
    tracks = {"reference": result.reference} if reference_only else {"simulated": result.simulated, "reference": result.reference}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "character.glb"
        save_character_gltf(result.rig, tracks, path, meshes=meshes)
        return path.read_bytes()


def write_view(result: PlayResult, out: str | os.PathLike, title: str, reference_only: bool = False, mesh: bool = True) -> Path:
    """The viewer of `result` as one HTML file, written atomically (`view_data`'s `reference_only`;
    `mesh`: draw a glTF character's own skinned mesh, `character_gltf`, where it has one)."""
    from physanim_jax.io import atomic_write_text

    out = check_html(out)
    page = (VIEWER / "viewer.html").read_text(encoding="utf-8")
    data = view_data(result, title, reference_only)
    glb = character_gltf(result, reference_only) if mesh else None
    data["mesh"] = None if glb is None else {"track": "reference" if reference_only else "simulated"}
    modules = [_script_text((VIEWER / name).read_text(encoding="utf-8")) for name in MODULES]
    parts = {
        "TITLE": html.escape(title),
        "DATA": _script_json(data),
        "THREE": modules[0],
        "GEOMETRY_UTILS": modules[1],
        "GLTF_LOADER": modules[2],
        "MESH": "" if glb is None else base64.b64encode(glb).decode("ascii"),
    }
    # One pass: the inlined texts are never searched for placeholders themselves.
    page = re.sub(r"__(TITLE|DATA|THREE|GEOMETRY_UTILS|GLTF_LOADER|MESH)__", lambda m: parts[m.group(1)], page)
    atomic_write_text(out, page)
    return out

"""`physanim render`: a GIF of the reference and the simulated ragdoll side by side, drawn with
MuJoCo's offscreen renderer.

It needs an OpenGL backend for offscreen rendering, chosen by MuJoCo's `MUJOCO_GL`: "egl"
(a GPU driver's or Mesa's libEGL: the default here when no display is set), "osmesa" (Mesa's
software libOSMesa), or "glfw" (a desktop with a display). Without one it stops with that advice.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # importing play imports mujoco, which must wait for choose_gl
    from physanim_jax.retarget.play import PlayResult


def choose_gl() -> None:
    """Default `MUJOCO_GL` to "egl" on a machine without a display. MuJoCo reads it once, when
    `mujoco` is first imported, so call this before anything imports it."""
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"


def _renderer(model, width: int, height: int):
    import mujoco

    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # MuJoCo raises several types when no GL platform loads
        raise RuntimeError(
            f"offscreen rendering is unavailable ({type(e).__name__}: {e}); set MUJOCO_GL=egl (libEGL from a GPU driver or Mesa), "
            "MUJOCO_GL=osmesa (libOSMesa) or run on a desktop (MUJOCO_GL=glfw)"
        ) from e


def render_frames(result: PlayResult, width: int = 320, height: int = 320) -> np.ndarray:
    """[T, height, 2 * width, 3] uint8: the reference ragdoll (left) and the simulated one (right),
    each followed by a side-view camera at its root."""
    import mujoco

    model = result.ragdoll.model
    if model.vis.global_.offwidth < width or model.vis.global_.offheight < height:
        model.vis.global_.offwidth, model.vis.global_.offheight = max(width, 640), max(height, 480)
    renderer = _renderer(model, width, height)
    data = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance, camera.azimuth, camera.elevation = 3.0, 90.0, -15.0
    frames = np.empty((len(result.simulated_qpos), height, 2 * width, 3), np.uint8)
    try:
        for t, pair in enumerate(zip(result.reference_qpos, result.simulated_qpos, strict=True)):
            for side, qpos in enumerate(pair):
                data.qpos[:] = qpos
                mujoco.mj_forward(model, data)
                camera.lookat[:] = [qpos[0], qpos[1], 0.9]
                renderer.update_scene(data, camera)
                frames[t, :, side * width : (side + 1) * width] = renderer.render()
    finally:
        renderer.close()
    return frames


def check_gif(out: str | os.PathLike) -> Path:
    """`out` if it names a .gif, else ValueError (checked before anything is simulated)."""
    out = Path(out)
    if out.suffix.lower() != ".gif":
        raise ValueError(f"{out}: the output must end in .gif")
    return out


def write_gif(frames: np.ndarray, fps: float, out: str | os.PathLike) -> Path:
    """An animated GIF of `frames` [T, H, W, 3] uint8 at `fps`, written atomically."""
    from PIL import Image

    from physanim_jax.io import atomic_open

    out = check_gif(out)
    images = [Image.fromarray(f) for f in frames]
    with atomic_open(out, "wb") as f:
        images[0].save(f, format="GIF", save_all=True, append_images=images[1:], duration=int(round(1000.0 / fps)), loop=0)
    return out

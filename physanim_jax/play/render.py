"""`physanim render`: a GIF or MP4 of the reference and the simulation, side by side and
labelled or overlaid, on a lit checker floor, each camera following its root, the tracking error
and a fall marked on every frame; drawn with MuJoCo's offscreen renderer. A character whose file
has a skinned mesh (glTF, USD) is drawn as that mesh (a MuJoCo skin), others as the ragdoll's
capsules (reference blue, simulation orange).

It needs an OpenGL backend for offscreen rendering, chosen by MuJoCo's `MUJOCO_GL`: "egl" (a GPU
driver's or Mesa's libEGL; `import physanim_jax` makes it the default on Linux without a
display), "osmesa" (Mesa's libOSMesa), or "glfw" (a desktop with a display). Without one it
stops with that advice.
"""

from __future__ import annotations

import math
import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from physanim_jax.play.rollout import PlayResult
    from physanim_jax.rig.mesh import SkinnedMesh


def _renderer(model, width: int, height: int):
    import mujoco

    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # MuJoCo raises several types when no GL platform loads
        raise RuntimeError(
            f"offscreen rendering is unavailable ({type(e).__name__}: {e}); set MUJOCO_GL=egl (libEGL from a GPU driver or Mesa), "
            "MUJOCO_GL=osmesa (libOSMesa) or run on a desktop (MUJOCO_GL=glfw)"
        ) from e


VIDEO_SUFFIXES = (".gif", ".mp4")
"""What `render` writes, chosen by the output's suffix."""


REFERENCE_RGBA = (0.30, 0.55, 0.90, 1.0)
SIMULATED_RGBA = (0.95, 0.55, 0.20, 1.0)
"""The two ragdolls' colours (blue: what the policy tracks; orange: the simulation)."""


RAGDOLL_GROUP, MESH_GROUP = 1, 2
"""Geom group of the ragdoll's bodies and skin group of the character's mesh in `render_model`
(the floor stays in group 0): a panel shows either or both through `MjvOption`."""


def render_model(ragdoll, meshes: Sequence[SkinnedMesh] = ()):
    """The ragdoll's MjModel for pictures only: a lit checker floor and a light sky, the
    physics untouched (the trained model is never changed). With `meshes` (the character's own,
    `rig.loaders.load_skinned_meshes`), each becomes a MuJoCo skin on mocap bodies named
    `mesh_bone_<joint>`, one per rig joint that moves it; `pose_mesh` places them."""
    import mujoco

    spec = mujoco.MjSpec.from_string(ragdoll.xml)
    for geom in spec.geoms:
        if geom.type != mujoco.mjtGeom.mjGEOM_PLANE:
            geom.group = RAGDOLL_GROUP
    for joint in sorted({int(j) for m in meshes for j in m.bones}):
        spec.worldbody.add_body(name=f"mesh_bone_{joint}", mocap=True)
    for k, m in enumerate(meshes):
        _add_skin(spec, m, f"mesh_{k}")
    spec.add_texture(name="render_checker", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.82, 0.82, 0.80], rgb2=[0.62, 0.64, 0.66], width=256, height=256)  # fmt: skip
    spec.add_texture(name="render_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=[0.78, 0.86, 0.95], rgb2=[0.97, 0.98, 1.0], width=64, height=64)  # fmt: skip
    # texuniform: the checker repeats per metre (0.5 m squares), not once over the plane.
    material = spec.add_material(name="render_floor", texrepeat=[1.0, 1.0], texuniform=True, reflectance=0.0, specular=0.1)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "render_checker"
    for geom in spec.geoms:
        if geom.type == mujoco.mjtGeom.mjGEOM_PLANE:
            geom.material = "render_floor"
            geom.size = [20.0, 20.0, 0.05]  # a visible extent: 1 m checks over 40 m
    spec.worldbody.add_light(pos=[0.0, -2.0, 5.0], dir=[0.0, 0.3, -1.0], diffuse=[0.7, 0.7, 0.7], castshadow=True)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    return spec.compile()


def _add_skin(spec, mesh: SkinnedMesh, name: str) -> None:
    import mujoco

    skin = spec.add_skin(name=name, group=MESH_GROUP, rgba=mesh.rgba.tolist())
    if mesh.texture is not None:
        height, width, _ = mesh.texture.shape
        texture = spec.add_texture(name=f"{name}_texture", type=mujoco.mjtTexture.mjTEXTURE_2D, width=width, height=height, nchannel=3)
        texture.data = np.ascontiguousarray(mesh.texture).tobytes()
        material = spec.add_material(name=f"{name}_material", rgba=mesh.rgba.tolist(), specular=0.2)
        material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = texture.name
        skin.material = material.name
        skin.texcoord = mesh.texcoords.astype(np.float32).ravel().tolist()
    skin.vert = mesh.vertices.astype(np.float32).ravel().tolist()
    skin.face = mesh.faces.ravel().tolist()
    skin.bodyname = [f"mesh_bone_{int(j)}" for j in mesh.bones]
    skin.bindpos = mesh.bind_positions.ravel().tolist()
    skin.bindquat = mesh.bind_rotations.ravel().tolist()
    skin.vertid = [v.tolist() for v in mesh.bone_vertices]
    skin.vertweight = [w.tolist() for w in mesh.bone_weights]


def mesh_bones(model) -> tuple[np.ndarray, np.ndarray]:
    """(rig joints, their mocap indices) of `render_model`'s mesh bones."""
    joints, mocap = [], []
    for b in range(model.nbody):
        name = model.body(b).name
        if name.startswith("mesh_bone_"):
            joints.append(int(name.removeprefix("mesh_bone_")))
            mocap.append(model.body_mocapid[b])
    return np.array(joints, np.int64), np.array(mocap, np.int64)


def pose_mesh(data, bones: tuple[np.ndarray, np.ndarray], positions: np.ndarray, rotations: np.ndarray) -> None:
    """Place the mesh bones at one frame of a track's world joint poses (`motion_fk`: [J, 3], [J, 4])."""
    joints, mocap = bones
    data.mocap_pos[mocap] = positions[joints]
    data.mocap_quat[mocap] = rotations[joints]


def _font(size: int):
    from PIL import ImageFont

    return ImageFont.load_default(size=size)


def _label(image, text: str, xy: tuple[int, int], rgb: tuple[int, int, int], font) -> None:
    """Draw `text` at `xy` on a dark box (readable on sky and floor alike)."""
    from PIL import ImageDraw

    draw = ImageDraw.Draw(image)
    box = draw.textbbox(xy, text, font=font)
    pad = max(2, font.size // 5)
    draw.rectangle((box[0] - pad, box[1] - pad, box[2] + pad, box[3] + pad), fill=(20, 24, 30))
    draw.text(xy, text, fill=rgb, font=font)


def _rgb(rgba) -> tuple[int, int, int]:
    return tuple(int(round(255 * c)) for c in rgba[:3])


def render_frames(
    result: PlayResult,
    width: int = 320,
    height: int = 320,
    overlay: bool = False,
    frames: Sequence[int] | None = None,
    progress: bool = False,
    mesh: bool = True,
    ragdolls: bool = False,
) -> np.ndarray:
    """[T, height, W, 3] uint8 frames of a play result: the reference (blue label) and the
    simulation (orange), side by side (W = 2 width, each panel labelled, its camera following
    its own root) or overlaid in one panel (W = width, the camera following the simulated root,
    the reference as translucent blue capsules); each frame shows the tracking error, and "fell"
    from the frame the episode would have ended.

    `mesh`: where the character's file has a skinned mesh (`rig.loaders.load_skinned_meshes`), each
    panel draws it, moved by the track `play` writes on the original rig; the ragdoll's capsules
    (blue, orange) then only with `ragdolls`, translucent over it. Elsewhere, or with `mesh`
    False, the capsules. `frames`: only these frame indices (default: all). `progress`: a bar on
    stderr when it is a terminal (software GL draws about a frame a second)."""
    import mujoco
    from PIL import Image

    from physanim_jax.rig.loaders import load_skinned_meshes
    from physanim_jax.rig.skeleton import motion_fk

    meshes = load_skinned_meshes(result.rig) if mesh else []
    model = render_model(result.ragdoll, meshes)
    model.vis.global_.offwidth, model.vis.global_.offheight = max(width, 640), max(height, 480)
    renderer = _renderer(model, width, height)
    body_geoms = model.geom_bodyid > 0
    data = mujoco.MjData(model)
    other = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance, camera.azimuth, camera.elevation = 3.0, 90.0, -15.0
    option, capsules = mujoco.MjvOption(), mujoco.MjvOption()
    option.geomgroup[RAGDOLL_GROUP] = not meshes or ragdolls
    option.skingroup[MESH_GROUP] = bool(meshes)
    capsules.geomgroup[RAGDOLL_GROUP] = True
    alpha = 0.35 if meshes else 1.0
    bones = mesh_bones(model)
    poses = {"reference": motion_fk(result.rig, result.reference), "simulated": motion_fk(result.rig, result.simulated)} if meshes else {}
    panels = 1 if overlay else 2
    font = _font(max(9, height // 18))
    indices = range(len(result.simulated_qpos)) if frames is None else list(frames)
    out = np.empty((len(indices), height, panels * width, 3), np.uint8)

    def colour(rgba, alpha=1.0):
        model.geom_rgba[body_geoms] = (*rgba[:3], alpha)

    def draw(t, track, rgba):
        qpos = result.simulated_qpos[t] if track == "simulated" else result.reference_qpos[t]
        data.qpos[:] = qpos
        if meshes:
            pose_mesh(data, bones, poses[track][0][t], poses[track][1][t])
        mujoco.mj_forward(model, data)
        camera.lookat[:] = [qpos[0], qpos[1], 0.9]
        colour(rgba, alpha)
        renderer.update_scene(data, camera, option)

    try:
        from tqdm import tqdm

        bar = tqdm(indices, desc="rendering", unit="frame", file=sys.stderr, disable=None if progress else True, leave=False)
        for i, t in enumerate(bar):
            if overlay:
                draw(t, "simulated", SIMULATED_RGBA)
                other.qpos[:] = result.reference_qpos[t]
                mujoco.mj_forward(model, other)
                colour(REFERENCE_RGBA, 0.4)
                mujoco.mjv_addGeoms(model, other, capsules, mujoco.MjvPerturb(), mujoco.mjtCatBit.mjCAT_DYNAMIC, renderer.scene)
                shots = [(renderer.render(), None)]
            else:
                shots = []
                for track, rgba in (("reference", REFERENCE_RGBA), ("simulated", SIMULATED_RGBA)):
                    draw(t, track, rgba)
                    shots.append((renderer.render(), (track, rgba)))
            image = Image.fromarray(np.concatenate([shot for shot, _ in shots], axis=1))
            margin = max(3, height // 40)
            for side, (_, label) in enumerate(shots):
                if label is not None:
                    _label(image, label[0], (side * width + margin, margin), _rgb(label[1]), font)
            if overlay:
                _label(image, "reference", (margin, margin), _rgb(REFERENCE_RGBA), font)
                _label(image, "simulated", (margin + width // 2, margin), _rgb(SIMULATED_RGBA), font)
            status = f"position error {100 * result.tracking_error[t]:.1f} cm   t {t / result.simulated.fps:.1f} s"
            _label(image, status, (margin, height - margin - font.size - 2), (235, 235, 235), font)
            if result.failed_at is not None and t >= result.failed_at:
                _label(image, "fell", (panels * width - margin - 3 * font.size, height - margin - font.size - 2), (240, 70, 60), font)
            out[i] = np.asarray(image)
    finally:
        renderer.close()
    return out


def check_video(out: str | os.PathLike) -> Path:
    """`out` if it names a .gif or .mp4, else ValueError (checked before anything is simulated)."""
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"{out}: the output must end in {' or '.join(VIDEO_SUFFIXES)}")
    return out


GIF_FPS = 15.0
"""The most frames per second a GIF keeps: half of a 30 Hz clip's, half the bytes (a GIF has no
motion compression, so each frame costs about the same), and still smooth for a preview to send."""


def gif_timing(num_frames: int, fps: float) -> tuple[list[int], list[int]]:
    """(frame indices kept, each one's delay in ms) for a GIF of `num_frames` at `fps`: at most
    `GIF_FPS` frames a second, and delays in GIF's whole hundredths of a second that add up to
    the clip's true length (30 Hz alone would round to 30 ms frames and play 11% fast)."""
    step = max(1, math.ceil(fps / GIF_FPS - 1e-9))
    kept = list(range(0, num_frames, step))
    ends = [round(100.0 * min(i + step, num_frames) / fps) for i in kept]  # each kept frame's end, in hundredths
    delays = [10 * (end - start) for start, end in zip([0, *ends[:-1]], ends)]
    return kept, [max(d, 10) for d in delays]


def write_video(frames: np.ndarray, fps: float, out: str | os.PathLike) -> Path:
    """`frames` [T, H, W, 3] uint8 at `fps` as an animated GIF (`gif_timing`'s frames and
    delays) or an H.264 MP4 (by the suffix, through imageio-ffmpeg's own ffmpeg binary), written
    atomically."""
    from physanim_jax.io import atomic_open

    out = check_video(out)
    if out.suffix.lower() == ".gif":
        from PIL import Image

        kept, delays = gif_timing(len(frames), fps)
        images = [Image.fromarray(frames[i]) for i in kept]
        with atomic_open(out, "wb") as f:
            images[0].save(f, format="GIF", save_all=True, append_images=images[1:], duration=delays, loop=0, optimize=True)
        return out
    import imageio_ffmpeg

    # yuv420p (what every player decodes) needs even sizes: pad by one row / column.
    _t, h, w, _ = frames.shape
    frames = np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    tmp = out.with_name(f".{out.name}.partial.mp4")
    try:
        with warnings.catch_warnings():
            # Starting ffmpeg forks; JAX warns about any fork, but the child execs ffmpeg at once.
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
            writer = imageio_ffmpeg.write_frames(str(tmp), (w + w % 2, h + h % 2), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                                                 macro_block_size=1, ffmpeg_log_level="error")  # fmt: skip
            writer.send(None)
            for frame in frames:
                writer.send(np.ascontiguousarray(frame))
            writer.close()
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


RENDER_FRAMES = 6
"""Frames in a checkpoint's render strip (evenly spaced over `render_seconds`)."""


def make_checkpoint_render(env, networks, exp):
    """`render(state) -> image [RENDER_FRAMES * 120, 320, 3] uint8`: the policy from the first
    clip's first frame for `exp.render_seconds`, a column of frames (reference left, simulation
    right) for TensorBoard; None when `render_seconds` is 0. Raises RuntimeError without
    offscreen OpenGL. The episode is compiled once. `train.loop.RenderHook`: the app hands it to
    training."""
    if exp.render_seconds <= 0:
        return None
    import jax
    import jax.numpy as jnp

    from physanim_jax.kinematic.clips import PlaybackState
    from physanim_jax.play.rollout import make_episode, play_result

    dt = env.control_dt
    steps = max(int(round(exp.render_seconds / dt)), 1)
    episode = make_episode(env, networks, steps)
    start = PlaybackState(jnp.int32(0), jnp.int32(0), jnp.zeros(3, jnp.float32))
    pick = np.linspace(0, steps, RENDER_FRAMES).round().astype(int)

    def render(state) -> np.ndarray:
        sim, ref, failed = jax.device_get(episode(state.params, state.normalizer, start, jax.random.key(exp.seed), None))
        result = play_result(env.ragdoll, sim, ref, failed, 1.0 / dt, env.clip_names[0])
        # Capsules: a strip per checkpoint, with no file read while training.
        return np.concatenate(list(render_frames(result, 160, 120, frames=pick, mesh=False)), axis=0)

    return render

"""`physanim render` end to end in a child process (MuJoCo picks its OpenGL backend at import),
skipped where the machine has no offscreen OpenGL; the video writers and the default span in-process."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from shared_data import DATA
from training_runs import subprocess_env


def test_render_writes_labelled_panels_on_a_floor(trained_run, tmp_path):
    from PIL import Image

    out = tmp_path / "r.gif"
    cmd = [sys.executable, "-m", "physanim_jax.cli", "render", str(trained_run), "--duration", "0.3", "--width", "160", "--height", "120", "--out", str(out)]
    proc = subprocess.run(cmd, env=subprocess_env(), capture_output=True, text=True, timeout=300, cwd=tmp_path)
    if proc.returncode == 2 and "offscreen rendering is unavailable" in proc.stderr:
        pytest.skip("no offscreen OpenGL here: " + proc.stderr.strip().splitlines()[-1][:200])
    assert proc.returncode == 0, proc.stderr[-3000:]
    image = Image.open(out)
    assert image.size == (320, 120)  # reference and simulated panels side by side
    assert image.n_frames == 5  # 0.3 s at 30 Hz plus frame 0, every other one kept (GIF_FPS)
    frame = np.asarray(image.convert("RGB")).astype(int)
    sky = frame[20:30, 120:150].reshape(-1, 3).mean(0)
    for left in (0, 160):  # each panel's label: a dark box with coloured text where the sky is light
        label = frame[2:14, left + 2 : left + 50].reshape(-1, 3)
        assert label.mean() < sky.mean() - 60 and label.std(0).max() > 25
    # The floor's checker: two clearly different greys in the lower part of each panel.
    floor = frame[70:100, 5:60].reshape(-1, 3).mean(1)
    assert np.percentile(floor, 90) - np.percentile(floor, 10) > 25
    # The reference is blue, the simulation orange.
    ref, sim = frame[:, :160].reshape(-1, 3), frame[:, 160:].reshape(-1, 3)
    assert ((ref[:, 2] - ref[:, 0]) > 80).sum() > 50 and ((sim[:, 0] - sim[:, 2]) > 80).sum() > 50


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # reading back starts ffmpeg from this JAX process
def test_gif_and_mp4_hold_the_same_frames(tmp_path):
    import imageio_ffmpeg
    from PIL import Image

    from physanim_jax.play.render import write_video

    frames = np.zeros((12, 33, 47, 3), np.uint8)  # odd sizes: the MP4 pads them even
    frames[:, :, :, 0] = np.arange(12, dtype=np.uint8)[:, None, None] * 20
    gif, mp4 = write_video(frames, 30.0, tmp_path / "a.gif"), write_video(frames, 30.0, tmp_path / "a.mp4")
    with Image.open(gif) as image:  # every other frame of 30 Hz, lasting as long as the clip
        assert image.n_frames == 6
        delays = []
        for i in range(image.n_frames):
            image.seek(i)
            delays.append(image.info["duration"])
        assert sum(delays) == 400 and set(delays) <= {60, 70}
        image.seek(3)
        assert abs(int(np.asarray(image.convert("RGB"))[..., 0].mean()) - 120) < 8  # frame 6 of the 12
    reader = imageio_ffmpeg.read_frames(str(mp4))
    meta = next(reader)
    decoded = [np.frombuffer(f, np.uint8).reshape(meta["size"][1], meta["size"][0], 3) for f in reader]
    assert len(decoded) == 12 and tuple(meta["size"]) == (48, 34) and meta["fps"] == pytest.approx(30.0)
    assert abs(int(decoded[6][:33, :47, 0].mean()) - 120) < 8  # the content survived the encoding
    assert not list(tmp_path.glob(".*partial*"))


def test_gif_delays_add_up_to_the_clip():
    from physanim_jax.play.render import gif_timing

    for fps, n in ((30.0, 300), (60.0, 91), (24.0, 50), (10.0, 7), (120.0, 1000)):
        kept, delays = gif_timing(n, fps)
        assert kept[0] == 0 and len(kept) == len(delays) and len(kept) <= 15.0 * n / fps + 1
        assert abs(sum(delays) - 1000.0 * n / fps) <= 5 and all(d % 10 == 0 and d > 0 for d in delays)


def test_a_cyclic_clip_renders_several_loops():
    from physanim_jax.play.rollout import default_duration
    from physanim_jax.rig import load

    _, (walk,) = load(DATA / "deepmimic/humanoid3d.txt", [DATA / "deepmimic/motions/humanoid3d_walk.txt"])
    assert walk.cyclic
    seconds = default_duration(walk, None, scripted=False)
    assert seconds > 3 * walk.num_frames / walk.fps
    assert default_duration(walk, 2.0, scripted=False) == 2.0 and default_duration(walk, None, scripted=True) is None


def test_render_refuses_another_extension(trained_run, tmp_path, capsys):
    from physanim_jax.cli import main

    assert main(["render", str(trained_run), "--out", str(tmp_path / "r.avi")]) == 2
    err = capsys.readouterr().err
    assert ".gif" in err and ".mp4" in err


CESIUM_RENDER = """
import sys
import numpy as np
import physanim_jax  # picks MuJoCo's offscreen GL before mujoco is imported
from physanim_jax.play.render import render_frames
from physanim_jax.play.rollout import play_result
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.ragdoll.mapping import motion_to_qpos
from physanim_jax.rig import load

rig, motions = load(sys.argv[1])
ragdoll = build_ragdoll(rig, motions)
q = motion_to_qpos(ragdoll, motions[0])[:31]
result = play_result(ragdoll, q, q, np.zeros(len(q)), motions[0].fps, motions[0].name)
for name, kwargs in (("mesh", {}), ("ragdolls", {"ragdolls": True}), ("capsules", {"mesh": False}), ("overlay", {"overlay": True})):
    np.save(f"{sys.argv[2]}/{name}.npy", render_frames(result, 160, 160, frames=[0, 20], **kwargs))
"""


@pytest.mark.parametrize("character", ["gltf/CesiumMan.glb", "usd/CesiumMan.usdz"])
def test_render_draws_the_characters_own_mesh(tmp_path, character):
    """CesiumMan's texture is olive green (and white and blue); nothing else in the picture is
    green (floor grey, sky light blue, ragdolls blue and orange), so green pixels are its mesh."""
    proc = subprocess.run([sys.executable, "-c", CESIUM_RENDER, str(DATA / character), str(tmp_path)],
                          env=subprocess_env(), capture_output=True, text=True, timeout=300, cwd=tmp_path)  # fmt: skip
    if proc.returncode != 0 and "offscreen rendering is unavailable" in proc.stderr:
        pytest.skip("no offscreen OpenGL here")
    assert proc.returncode == 0, proc.stderr[-3000:]

    def count(name):
        """(green, orange) pixels per frame and panel: [frames, panels, 2]."""
        frames = np.load(tmp_path / f"{name}.npy").astype(int)[:, 20:140]  # below the labels, above the status line
        panels = np.stack(np.split(frames, frames.shape[2] // 160, axis=2), axis=1)
        r, g, b = panels[..., 0], panels[..., 1], panels[..., 2]
        green = ((g - r > 20) & (g - b > 40)).sum(axis=(2, 3))
        orange = ((r > 180) & (r - b > 90)).sum(axis=(2, 3))
        return np.stack([green, orange], axis=-1)

    mesh, ragdolls, capsules, overlay = (count(n) for n in ("mesh", "ragdolls", "capsules", "overlay"))
    assert mesh.shape == (2, 2, 2) and overlay.shape == (2, 1, 2)
    assert np.all(mesh[..., 0] > 100) and np.all(mesh[..., 1] == 0)  # both panels, both frames: the mesh alone
    assert np.all(ragdolls[:, 1, 1] > 20) and np.all(ragdolls[..., 0] > 50)  # the capsules show through it
    assert np.all(capsules[..., 0] == 0) and np.all(capsules[:, 1, 1] > 100)  # no mesh: the orange ragdoll
    assert np.all(overlay[..., 0] > 100)

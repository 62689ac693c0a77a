"""`physanim render` end to end in a child process (MuJoCo picks its OpenGL backend at import),
skipped where the machine has no offscreen OpenGL."""

from __future__ import annotations

import subprocess
import sys

import pytest
from training_runs import subprocess_env


def test_render_writes_a_side_by_side_gif(trained_run, tmp_path):
    from PIL import Image

    out = tmp_path / "r.gif"
    cmd = [sys.executable, "-m", "physanim_jax.cli", "render", str(trained_run), "--duration", "0.3", "--width", "64", "--height", "48", "--out", str(out)]
    proc = subprocess.run(cmd, env=subprocess_env(), capture_output=True, text=True, timeout=300, cwd=tmp_path)
    if proc.returncode == 2 and "offscreen rendering is unavailable" in proc.stderr:
        pytest.skip("no offscreen OpenGL here: " + proc.stderr.strip().splitlines()[-1][:200])
    assert proc.returncode == 0, proc.stderr[-3000:]
    image = Image.open(out)
    assert image.size == (128, 48)  # reference and simulated panels side by side
    assert image.n_frames == 10  # 0.3 s at 30 Hz, plus frame 0
    left, right = image.convert("RGB").crop((0, 0, 64, 48)), image.convert("RGB").crop((64, 0, 128, 48))
    assert left.getextrema() != ((0, 0), (0, 0), (0, 0)) and right.getextrema() != ((0, 0), (0, 0), (0, 0))


def test_render_refuses_another_extension(trained_run, tmp_path, capsys):
    from physanim_jax.cli import main

    assert main(["render", str(trained_run), "--out", str(tmp_path / "r.mp4")]) == 2
    assert ".gif" in capsys.readouterr().err

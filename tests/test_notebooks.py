"""The notebooks run top to bottom (their code cells in order, in one namespace)."""

from __future__ import annotations

import json
from pathlib import Path

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


def run_notebook(name: str) -> dict:
    """Execute a notebook's code cells in order; its namespace afterwards."""
    cells = json.loads((NOTEBOOKS / name).read_text())["cells"]
    namespace: dict = {}
    for cell in cells:
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), name, "exec"), namespace)
    return namespace


def test_motion_matching_notebook_steers_the_reference(capsys):
    namespace = run_notebook("motion_matching.ipynb")
    assert "heading error" in capsys.readouterr().out
    # The scripted path turns left at 4 s: a left-turning clip is played (the left turn, or the
    # right turn mirrored), and the reference's direction of travel follows the command within
    # 30 degrees on average (turns take time; 22 before warping and mirrors, 45 allowed then).
    played = namespace["played"]
    assert played["walker_turn_left0"] + played["walker_turn_right0_mirror"] > 0.1
    assert namespace["errors"]["heading_error_deg"]["reference"] < 30.0
    assert namespace["figure"].stat().st_size > 10_000


def test_train_export_play_notebook_runs(capsys):
    namespace = run_notebook("train_export_play.ipynb")
    out = capsys.readouterr().out
    assert "max |onnx - jax| =" in out
    assert float(out.split("max |onnx - jax| =")[1].split()[0]) < 1e-5
    assert namespace["result"].simulated.num_frames == 31
    assert "eval/survival" in out  # the checkpoint evaluation, logged with the training metrics
    for clips in namespace["tracking"].values():
        assert list(clips) == ["cmu_131_01_walk", "cmu_131_01_walk_mirror"]  # the default rig.mirror
        for row in clips.values():
            assert row["starts"] == 4 and 0.0 <= row["survival"] <= 1.0 and row["position_error_cm"]["mean"] >= 0.0

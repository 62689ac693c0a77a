"""The training notebook runs top to bottom (its code cells in order, in one namespace)."""

from __future__ import annotations

import json
from pathlib import Path

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "train_export_play.ipynb"


def test_train_export_play_notebook_runs(capsys):
    cells = json.loads(NOTEBOOK.read_text())["cells"]
    namespace: dict = {}
    for cell in cells:
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), f"{NOTEBOOK.name}", "exec"), namespace)
    out = capsys.readouterr().out
    assert "max |onnx - jax| =" in out
    assert float(out.split("max |onnx - jax| =")[1].split()[0]) < 1e-5
    assert namespace["result"].simulated.num_frames == 31
    assert "eval/survival" in out  # the checkpoint evaluation, logged with the training metrics
    for clips in namespace["tracking"].values():
        (row,) = clips.values()
        assert row["starts"] == 4 and 0.0 <= row["survival"] <= 1.0 and row["position_error_cm"]["mean"] >= 0.0

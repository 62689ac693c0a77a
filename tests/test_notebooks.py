"""The notebooks run top to bottom in a Jupyter kernel, and what they store is what they print.

Each test executes a fresh copy of a notebook (outputs cleared) with nbclient in a temporary
working folder, reads the values it checks through one extra cell appended at the end, and
compares the fresh outputs with the ones stored in the .ipynb: the same kinds of output per
cell (text, images), the same printed text with its numbers masked, nothing that reads as a
warning or an error, figures stored as PNG images, and an id on every cell.
"""

from __future__ import annotations

import base64
import copy
import json
import re
import tempfile
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
MARK = "__notebook_test_values__"
FORBIDDEN = ("Warning", "WARNING", "Traceback")


def run_notebook(name: str, values: str) -> tuple[nbformat.NotebookNode, dict]:
    """Execute notebook `name` in a kernel; (the executed notebook, `values` evaluated in its namespace
    at the end, a Python expression of a dict, through JSON). The stored outputs are checked first,
    then the fresh ones against them; the notebook's temporary folder is removed afterwards."""
    check_ids(json.loads((NOTEBOOKS / name).read_text()))
    stored = nbformat.read(NOTEBOOKS / name, as_version=4)
    check_stored(stored)
    nb = copy.deepcopy(stored)
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    # One cell appended: the values as JSON (arrays as lists), and the notebook's temporary folder removed.
    probe = (
        "import json as _json, shutil as _shutil\n"
        f"_values = _json.dumps({values}, default=lambda v: v.tolist() if hasattr(v, 'tolist') else str(v))\n"
        "_shutil.rmtree(out_dir, ignore_errors=True)\n"
        f"print({MARK!r} + _values)"
    )
    nb.cells.append(nbformat.v4.new_code_cell(probe))
    with tempfile.TemporaryDirectory() as cwd:  # the kernel's working folder (MUJOCO_LOG.TXT would land there)
        NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": cwd}}).execute()
    probe_cell = nb.cells.pop()
    text = "".join(o.get("text", "") for o in probe_cell.outputs)
    assert MARK in text, probe_cell.outputs
    check_fresh(stored, nb)
    return nb, json.loads(text.split(MARK, 1)[1])


def printed(nb: nbformat.NotebookNode) -> str:
    """All the text a notebook's code cells printed, in order."""
    return "".join(o.get("text", "") for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs)


def _outputs(cell) -> list[tuple]:
    """A code cell's outputs as (kind, content) with consecutive stream texts of one stream merged
    (how a cell's prints are split into messages depends on timing)."""
    merged: list[tuple] = []
    for o in cell.outputs:
        if o.output_type == "stream":
            if merged and merged[-1][0] == ("stream", o.name):
                merged[-1] = (merged[-1][0], merged[-1][1] + o.text)
            else:
                merged.append((("stream", o.name), o.text))
        elif o.output_type in ("display_data", "execute_result"):
            merged.append(((o.output_type, tuple(sorted(o.data))), o.data.get("text/plain", "")))
        else:
            merged.append(((o.output_type,), json.dumps(o, default=str)))
    return merged


def _masked(text: str) -> str:
    """`text` with its numbers, file paths and runs of white space made uniform: what must match
    between the stored and a fresh run (numbers differ across machines, temporary folders always)."""
    text = re.sub(r"(?:/[\w.+-]+){2,}", "PATH", text)
    text = re.sub(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?", "#", text)
    return " ".join(text.split())


def _texts(cell) -> list[str]:
    out = []
    for o in cell.outputs:
        out.append(o.get("text", "") if o.output_type == "stream" else json.dumps(o.get("data", {}).get("text/plain", "")))
        if o.output_type == "error":
            out.append("\n".join(o.get("traceback", [])) + " Traceback")
    return out


def check_ids(raw: dict) -> None:
    """nbformat 4.5 or later, every cell with its own id, as stored (nbformat's reader and validator
    fill in missing ids, so this reads the file's JSON)."""
    assert (raw["nbformat"], raw["nbformat_minor"]) >= (4, 5)
    ids = [cell.get("id") for cell in raw["cells"]]
    assert all(ids) and len(set(ids)) == len(ids), ids


def check_stored(nb: nbformat.NotebookNode) -> None:
    """A valid notebook with prose before each step, stored outputs free of warnings and errors,
    and its figures stored as PNG images."""
    nbformat.validate(nb)
    code = [i for i, cell in enumerate(nb.cells) if cell.cell_type == "code"]
    # Prose between the steps: every code cell after the first (the imports) follows a markdown cell.
    assert all(nb.cells[i - 1].cell_type == "markdown" for i in code[1:]), [nb.cells[i].id for i in code[1:]]
    images = 0
    for i in code:
        cell = nb.cells[i]
        assert cell.outputs, f"cell {cell.id} has no stored outputs"
        for text in _texts(cell):
            assert not any(word in text for word in FORBIDDEN), f"cell {cell.id} stored {text[:400]}"
        for o in cell.outputs:
            assert o.output_type != "error" and not (o.output_type == "stream" and o.name == "stderr"), (cell.id, o)
            if "image/png" in o.get("data", {}):
                assert base64.b64decode(o.data["image/png"]).startswith(b"\x89PNG\r\n\x1a\n"), cell.id
                images += 1
    assert images, "no figure stored"


def check_fresh(stored: nbformat.NotebookNode, fresh: nbformat.NotebookNode) -> None:
    """The fresh run's outputs, cell by cell, are those stored: the same kinds, the same text up to
    numbers and paths, and no warnings or errors."""
    for before, after in zip(stored.cells, fresh.cells, strict=True):
        if before.cell_type != "code":
            continue
        for text in _texts(after):
            assert not any(word in text for word in FORBIDDEN), f"cell {after.id} printed {text[:400]}"
        old, new = _outputs(before), _outputs(after)
        assert [kind for kind, _ in old] == [kind for kind, _ in new], f"cell {before.id}: stored {old}, ran {new}"
        for (kind, a), (_, b) in zip(old, new, strict=True):
            if kind[0] == "stream":
                assert _masked(a) == _masked(b), f"cell {before.id} stored\n{a}\nand now prints\n{b}"


def test_rig_to_ragdoll_notebook_runs():
    nb, values = run_notebook(
        "rig_to_ragdoll.ipynb",
        '{"rewards": rewards, "translations": translations.shape, "rotations": rotations.shape,'
        ' "figures": [p.stat().st_size for p in (rig_figure, reward_figure, pose_figure)]}',
    )
    out = printed(nb)
    assert "This ragdoll" in out and "N_obs" in out  # the report
    assert values["translations"] == [31, 3] and values["rotations"] == [31, 4]  # the target rig: every rig joint
    assert values["rewards"] and all(0.0 <= r <= 1.0 for r in values["rewards"].values())
    assert min(values["figures"]) > 10_000


def test_motion_matching_notebook_steers_the_reference():
    nb, values = run_notebook(
        "motion_matching.ipynb", '{"played": played, "errors": errors, "figure": figure.stat().st_size}'
    )
    assert "heading error" in printed(nb)
    # The scripted path turns left at 4 s: a left-turning clip is played (the left turn, or the
    # right turn mirrored), and the reference's direction of travel follows the command within
    # 30 degrees on average (turns take time; 22 before warping and mirrors, 45 allowed then).
    played = values["played"]
    assert played["walker_turn_left0"] + played["walker_turn_right0_mirror"] > 0.1
    assert values["errors"]["heading_error_deg"]["reference"] < 30.0
    assert values["figure"] > 10_000


def test_train_export_play_notebook_runs():
    nb, values = run_notebook(
        "train_export_play.ipynb",
        '{"frames": result.simulated.num_frames, "tracking": tracking, "viewer": viewer.stat().st_size}',
    )
    out = printed(nb)
    assert "max |onnx - jax| =" in out
    assert float(out.split("max |onnx - jax| =")[1].split()[0]) < 1e-5
    assert values["frames"] == 31
    assert "eval/survival" in out  # the checkpoint evaluation, logged with the training metrics
    for clips in values["tracking"].values():
        assert list(clips) == ["cmu_131_01_walk", "cmu_131_01_walk_mirror"]  # the default rig.mirror
        for row in clips.values():
            assert row["starts"] == 4 and 0.0 <= row["survival"] <= 1.0 and row["position_error_cm"]["mean"] >= 0.0
    assert values["viewer"] > 300_000  # why the viewer is not embedded (the notebook says so)

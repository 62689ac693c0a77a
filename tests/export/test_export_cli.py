"""`physanim export`: what it writes, which checkpoint it reads, and how it fails (exit 2, one
error line naming the problem, nothing written) on bad input."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import onnx
import pytest

from physanim_jax.cli import main

ROOT = Path(__file__).resolve().parents[2]


def error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("physanim export: error:")]


def export(*args: str) -> int:
    return main(["export", *map(str, args)])


def listing(folder: Path) -> list[str]:
    """Every file and folder under `folder`, relative (what an export must not change)."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def initialisers(path: Path) -> dict:
    return {t.name: onnx.numpy_helper.to_array(t).tolist() for t in onnx.load(str(path)).graph.initializer}


@pytest.fixture(scope="module")
def corrupted_run(run_dir, tmp_path_factory) -> Path:
    """A copy of the run with every file under each step's state/ overwritten with garbage."""
    bad = tmp_path_factory.mktemp("corrupted") / "run"
    shutil.copytree(run_dir, bad)
    n = 0
    for state in (bad / "checkpoints").glob("*/state"):
        for f in state.rglob("*"):
            if f.is_file():
                f.write_bytes(b"\x00garbage\xff" * 7)
                n += 1
    assert n > 0
    return bad


# --- what it writes ----------------------------------------------------------------------


@pytest.mark.parametrize("flavour", [None, "mlagents", "plain"])
def test_export_writes_model_and_sidecar(run_dir, tmp_path, capsys, flavour):
    out = tmp_path / "p.onnx"
    extra = [] if flavour is None else ["--flavour", flavour]
    assert export(run_dir, "--out", out, *extra) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.json", "p.onnx"]  # no temporary files left
    onnx.checker.check_model(str(out), full_check=True)
    side = json.loads((tmp_path / "p.json").read_text())
    assert side["flavour"] == (flavour or "mlagents")
    assert side["model"] == "p.onnx"
    inputs = [i.name for i in onnx.load(str(out)).graph.input]
    assert inputs == (["obs"] if flavour == "plain" else ["obs_0"])
    stdout = capsys.readouterr().out
    assert str(out) in stdout and str(tmp_path / "p.json") in stdout


def test_default_output_is_policy_onnx_in_the_working_folder(run_dir, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert export(run_dir) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.json", "policy.onnx"]


def test_files_are_readable_by_others(run_dir, tmp_path):
    """The atomic writer's temporary file is 0600; the result must get an ordinary mode."""
    old = os.umask(0o022)
    try:
        assert export(run_dir, "--out", tmp_path / "p.onnx") == 0
    finally:
        os.umask(old)
    for name in ("p.onnx", "p.json"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644, name


def test_export_leaves_the_run_untouched(run_dir, tmp_path):
    before = listing(run_dir)
    assert export(run_dir, "--out", tmp_path / "p.onnx") == 0
    assert listing(run_dir) == before


def test_reexport_replaces_both_files(run_dir, steps, tmp_path):
    out = tmp_path / "p.onnx"
    assert export(run_dir, "--out", out, "--step", steps[0]) == 0
    first = initialisers(out)
    assert export(run_dir, "--out", out, "--force") == 0
    assert json.loads((tmp_path / "p.json").read_text())["checkpoint_step"] == steps[-1]
    assert initialisers(out) != first


# --- which checkpoint --------------------------------------------------------------------


def test_run_checkpoints_and_step_folders(run_dir, steps, tmp_path):
    """The run folder and its checkpoints/ folder give the latest step; a step folder its own."""
    paths = {
        "run": run_dir,
        "checkpoints": run_dir / "checkpoints",
        "latest": run_dir / "checkpoints" / str(steps[-1]),
        "first": run_dir / "checkpoints" / str(steps[0]),
    }
    weights, step_of = {}, {}
    for key, path in paths.items():
        out = tmp_path / f"{key}.onnx"
        assert export(path, "--out", out) == 0, key
        weights[key] = initialisers(out)
        step_of[key] = json.loads(out.with_suffix(".json").read_text())["checkpoint_step"]
    assert step_of == {"run": steps[-1], "checkpoints": steps[-1], "latest": steps[-1], "first": steps[0]}
    assert weights["run"] == weights["checkpoints"] == weights["latest"]
    assert weights["first"] != weights["latest"]


def test_step_option(run_dir, steps, tmp_path):
    out = tmp_path / "p.onnx"
    assert export(run_dir, "--out", out, "--step", steps[0]) == 0
    assert json.loads((tmp_path / "p.json").read_text())["checkpoint_step"] == steps[0]
    assert export(run_dir / "checkpoints" / str(steps[0]), "--out", tmp_path / "q.onnx") == 0
    assert initialisers(out) == initialisers(tmp_path / "q.onnx")


def test_relative_checkpoint_path(run_dir, tmp_path, monkeypatch):
    monkeypatch.chdir(run_dir.parent)
    assert export(run_dir.name, "--out", tmp_path / "p.onnx") == 0


# --- bad input ---------------------------------------------------------------------------


def assert_failed(capsys, rc: int, *mentions: str) -> str:
    err = capsys.readouterr().err
    assert rc == 2
    lines = error_lines(err)
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for m in mentions:
        assert m in lines[0], lines[0]
    return lines[0]


def test_missing_checkpoint(tmp_path, capsys):
    missing = tmp_path / "no-such-run"
    rc = export(missing, "--out", tmp_path / "p.onnx")
    assert_failed(capsys, rc, str(missing), "does not exist")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind", ["empty-folder", "file", "unrelated-folder", "digit-folder", "empty-checkpoints"])
def test_not_a_checkpoint(tmp_path, capsys, kind):
    target = tmp_path / "target"
    if kind == "file":
        target.write_text("hello")
    elif kind == "empty-folder":
        target.mkdir()
    elif kind == "unrelated-folder":
        (target / "notes").mkdir(parents=True)
        (target / "notes" / "a.txt").write_text("x")
    elif kind == "digit-folder":  # looks like a checkpoints folder, is not one
        (target / "2024").mkdir(parents=True)
        (target / "2024" / "photo.txt").write_text("x")
    else:
        (target / "checkpoints").mkdir(parents=True)
    before = listing(tmp_path)
    rc = export(target, "--out", tmp_path / "p.onnx")
    assert_failed(capsys, rc, str(target))
    assert listing(tmp_path) == before


def test_corrupted_checkpoint(corrupted_run, tmp_path, capsys):
    rc = export(corrupted_run, "--out", tmp_path / "p.onnx")
    assert_failed(capsys, rc, str(corrupted_run))
    assert list(tmp_path.iterdir()) == []


def test_corrupted_config_item(run_dir, steps, tmp_path, capsys):
    bad = tmp_path / "run"
    shutil.copytree(run_dir, bad)
    (bad / "checkpoints" / str(steps[-1]) / "config" / "metadata").write_text("{not json")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc = export(bad, "--out", out_dir / "p.onnx")
    assert_failed(capsys, rc, str(steps[-1]))
    assert list(out_dir.iterdir()) == []


def test_output_must_end_in_onnx(run_dir, tmp_path, capsys):
    rc = export(run_dir, "--out", tmp_path / "p.txt")
    assert_failed(capsys, rc, ".onnx")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("steps", ["0", "100000"])
def test_vector_steps_out_of_range(run_dir, tmp_path, capsys, steps):
    rc = export(run_dir, "--out", tmp_path / "p.onnx", "--vectors", tmp_path / "v.json", "--vector-steps", steps)
    assert_failed(capsys, rc, "steps must be an integer in [1, 3600]")
    assert list(tmp_path.iterdir()) == []


def test_vectors_beside_the_model(run_dir, tmp_path, capsys):
    """--vectors writes the test vectors too, for the model it names; the output lists them."""
    rc = export(run_dir, "--out", tmp_path / "p.onnx", "--vectors", tmp_path / "v.json", "--vector-steps", "3")
    assert rc == 0 and "test vectors" in capsys.readouterr().out
    table = json.loads((tmp_path / "v.json").read_text(encoding="utf-8"))
    side = json.loads((tmp_path / "p.json").read_text(encoding="utf-8"))
    assert table["model_sha256"] == side["model_sha256"] and len(table["rows"]) == 3


@pytest.mark.parametrize("kind", ["missing-folder", "folder-is-a-file"])
def test_output_folder_unusable(run_dir, tmp_path, capsys, kind):
    if kind == "missing-folder":
        out = tmp_path / "missing" / "p.onnx"
    else:
        (tmp_path / "afile").write_text("x")
        out = tmp_path / "afile" / "p.onnx"
    before = listing(tmp_path)
    rc = export(run_dir, "--out", out)
    assert_failed(capsys, rc, str(out.parent))
    assert listing(tmp_path) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder anyway")
def test_output_folder_not_writable(run_dir, tmp_path, capsys):
    folder = tmp_path / "locked"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        rc = export(run_dir, "--out", folder / "p.onnx")
        assert_failed(capsys, rc)
        assert list(folder.iterdir()) == []
    finally:
        folder.chmod(0o755)


@pytest.mark.parametrize("code", [errno.EROFS, errno.ENOSPC], ids=["read-only-fs", "disk-full"])
def test_output_folder_on_read_only_file_system(run_dir, tmp_path, capsys, monkeypatch, code):
    import types

    import physanim_jax.io as io_mod

    def refuse(dir=None, prefix=None, suffix=None):
        raise OSError(code, os.strerror(code), os.path.join(dir or "", f"{prefix}x{suffix}"))

    monkeypatch.setattr(io_mod, "tempfile", types.SimpleNamespace(mkstemp=refuse))
    rc = export(run_dir, "--out", tmp_path / "p.onnx")
    assert_failed(capsys, rc)
    assert list(tmp_path.iterdir()) == []


def test_output_is_an_existing_folder(run_dir, tmp_path, capsys):
    (tmp_path / "p.onnx").mkdir()
    rc = export(run_dir, "--out", tmp_path / "p.onnx")
    assert_failed(capsys, rc, "p.onnx")
    assert listing(tmp_path) == ["p.onnx"]


def test_missing_step(run_dir, steps, tmp_path, capsys):
    rc = export(run_dir, "--out", tmp_path / "p.onnx", "--step", 999)
    line = assert_failed(capsys, rc, "999")
    for s in steps:
        assert str(s) in line  # says which steps there are
    assert list(tmp_path.iterdir()) == []


def test_bad_flavour_is_a_usage_error(run_dir, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        export(run_dir, "--out", tmp_path / "p.onnx", "--flavour", "sentis")
    assert e.value.code == 2
    assert "flavour" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_command_line_entry_point(tmp_path):
    """The real process: exit status 2 and the one-line message, no traceback."""
    missing = tmp_path / "nothing-here"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run(
        [sys.executable, "-m", "physanim_jax.cli", "export", str(missing), "--out", str(tmp_path / "p.onnx")],
        check=False, capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    (line,) = error_lines(proc.stderr)
    assert str(missing) in line
    assert list(tmp_path.iterdir()) == []


# --- bugs found and fixed: each stays as a regression test ----------------------------


def test_export_does_not_delete_an_in_flight_save(run_dir, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    in_flight = run / "checkpoints" / "99999.orbax-checkpoint-tmp-1700000000000"
    in_flight.mkdir()
    (in_flight / "being-written").write_text("x")
    assert export(run, "--out", tmp_path / "p.onnx") == 0
    assert in_flight.is_dir()


def test_failed_sidecar_write_leaves_the_previous_pair(run_dir, steps, tmp_path, monkeypatch, capsys):
    import physanim_jax.export.policy as policy_mod

    out = tmp_path / "p.onnx"
    assert export(run_dir, "--out", out, "--step", steps[0]) == 0
    old_model, old_sidecar = out.read_bytes(), (tmp_path / "p.json").read_bytes()

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    # The sidecar's text fails after the model's bytes are written (to their temporary file).
    monkeypatch.setattr(policy_mod.json, "dumps", disk_full)
    try:
        export(run_dir, "--out", out, "--force")  # the latest step: other weights
    except OSError:
        pass  # ENOSPC is not among the errors the CLI turns into exit 2; that is not the point here
    capsys.readouterr()
    # Either both files are the new export's or both are still the old one's.
    assert out.read_bytes() == old_model
    assert (tmp_path / "p.json").read_bytes() == old_sidecar


def test_unwritable_sidecar_writes_nothing(run_dir, tmp_path, capsys):
    (tmp_path / "p.json" / "inside").mkdir(parents=True)
    rc = export(run_dir, "--out", tmp_path / "p.onnx")
    assert_failed(capsys, rc, "p.json")
    assert not (tmp_path / "p.onnx").exists()


@pytest.mark.parametrize("edit", ["rig-without-name", "rig-without-joint-names", "rig-not-an-object"])
def test_malformed_character_is_exit_2(run_dir, tmp_path, capsys, edit):
    bad = tmp_path / "run"
    shutil.copytree(run_dir, bad)
    for meta in (bad / "checkpoints").glob("*/character/metadata"):
        c = json.loads(meta.read_text())
        if edit == "rig-without-name":
            del c["rig"]["name"]
        elif edit == "rig-without-joint-names":
            del c["rig"]["joint_names"]
        else:
            c["rig"] = []
        meta.write_text(json.dumps(c))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc = export(bad, "--out", out_dir / "p.onnx")
    assert_failed(capsys, rc, str(bad))
    assert list(out_dir.iterdir()) == []

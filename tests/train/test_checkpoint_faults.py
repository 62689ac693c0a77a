"""Damaged checkpoints through every command that reads one (train, export, play): each fault
is one error line naming the file and exit status 2, or (a foreign folder) a warning and the
latest real checkpoint; nothing is silently restored wrong."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from training_runs import subprocess_env, tiny_overrides

from physanim_jax.cli import main

STEP = 256  # the shared run's last checkpoint (two iterations of 128 env steps)

# The shared run's config (tests/conftest.py: tiny_config(iterations=2, checkpoint_every=1,
# eval_starts=2)) as Hydra overrides: resuming it restores the latest checkpoint (where every
# fault here is found) and has nothing left to train, so nothing is compiled.
TRAIN = [
    *tiny_overrides(iterations=2, checkpoint_every=1, eval_starts=2, eval_horizon_seconds=0.5, plot="false"),
    "env.physics_threads=2",
]


def largest_state_file(step_dir: Path) -> Path:
    files = [p for p in (step_dir / "state").rglob("*") if p.is_file() and p.parent.name == "d"]
    return max(files, key=lambda p: p.stat().st_size)


def flip_a_byte(step_dir: Path) -> str:
    path = largest_state_file(step_dir)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))
    # Where the byte lands depends on how orbax laid the arrays out in its data files (write
    # order varies with timing): in raw array bytes the state's checksum catches it ("its checksum
    # does not match ... (damaged file)"), in a compressed chunk the decoder does ("truncated or
    # damaged files"); both say damaged.
    return "damaged"


def truncate(step_dir: Path) -> str:
    path = largest_state_file(step_dir)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return "state"


def delete_manifest(step_dir: Path) -> str:
    for p in (step_dir / "state").rglob("manifest.ocdbt"):
        p.unlink()
    return "manifest.ocdbt: missing"


def bad_config_item(step_dir: Path) -> str:
    path = step_dir / "config" / "metadata"
    config = json.loads(path.read_text())
    config["rig"] = 5
    path.write_text(json.dumps(config))
    return "config"


FAULTS = {"flipped_byte": flip_a_byte, "truncated": truncate, "deleted_manifest": delete_manifest, "bad_config_item": bad_config_item}


@pytest.fixture
def damaged(request, trained_run, tmp_path) -> tuple[Path, str]:
    run = Path(shutil.copytree(trained_run, tmp_path / "run"))
    return run, FAULTS[request.param](run / "checkpoints" / str(STEP))


def run_command(command: str, run: Path, tmp_path: Path) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of `physanim COMMAND` on the run; train in a child process,
    as a user runs it (Hydra owns the process's logging)."""
    if command == "train":
        cmd = [sys.executable, "-m", "physanim_jax.cli", "train", *TRAIN, f"hydra.run.dir={run}"]
        proc = subprocess.run(cmd, env=subprocess_env(), capture_output=True, text=True, timeout=600, cwd=tmp_path)
        return proc.returncode, proc.stdout, proc.stderr
    out = tmp_path / ("policy.onnx" if command == "export" else "anim.bvh")
    extra = ["--duration", "0.2"] if command == "play" else []
    return main([command, str(run), "--out", str(out), *extra]), "", ""


@pytest.mark.parametrize("command", ["train", "export", "play"])
@pytest.mark.parametrize("damaged", list(FAULTS), indirect=True)
def test_a_damaged_checkpoint_is_one_line_and_exit_2(damaged, command, tmp_path, capfd):
    run, what = damaged
    status, out, err = run_command(command, run, tmp_path)
    assert status == 2
    captured = capfd.readouterr()
    out, err = out + captured.out, err + captured.err
    lines = [line for line in err.splitlines() if line.strip() and "Failed to import" not in line]
    assert len(lines) == 1, err[-2000:]
    assert lines[0].startswith(f"physanim {command}: error: {run / 'checkpoints' / str(STEP)}")
    assert what in lines[0] and len(lines[0]) < 600
    assert "Traceback" not in out + err


@pytest.mark.parametrize("command", ["train", "export", "play"])
def test_a_foreign_numbered_folder_is_ignored_with_a_warning(command, trained_run, tmp_path, capfd, caplog):
    run = Path(shutil.copytree(trained_run, tmp_path / "run"))
    (run / "checkpoints" / "999").mkdir()
    status, out, err = run_command(command, run, tmp_path)
    assert status == 0, err[-2000:]
    err += out + capfd.readouterr().err + caplog.text  # Hydra logs to stdout; pytest holds the log records
    assert "ignoring 1 numbered folder(s) that are not checkpoints: [999]" in err
    assert (run / "checkpoints" / "999").is_dir()  # the user's folder is left alone
    if command == "train":  # resumed from the real latest checkpoint, the run already complete
        from physanim_jax.checkpoints import Checkpointer

        assert Checkpointer(run / "checkpoints").latest_step() == STEP

"""Issue 30's data-loss and value cases: each bad value is one line (exit 2) before anything is
built, a diverging run stops at its last good checkpoint, a run folder has one trainer, a
refused disk is one line naming the path, and the working folder's presets cannot configure Hydra."""

from __future__ import annotations

import errno
import json
import math
import os
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import pytest
from training_runs import subprocess_env, tiny_config, tiny_overrides

from physanim_jax import app
from physanim_jax.checkpoints import Checkpointer, CheckpointError, RunLock
from physanim_jax.cli import main
from physanim_jax.env.config import EnvConfig, PerturbationConfig
from physanim_jax.io import atomic_write_text, strict_json
from physanim_jax.kinematic.config import MatchingConfig
from physanim_jax.ragdoll.config import RagdollConfig
from physanim_jax.train.config import ExperimentConfig, PPOConfig
from physanim_jax.train.evaluate import EvalConfig
from physanim_jax.train.loop import TrainingDiverged, check_losses, check_state, train


def _train_cli(args: list[str], cwd, timeout: int = 300) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "physanim_jax.cli", "train", *args]
    return subprocess.run(cmd, env=subprocess_env(), cwd=cwd, capture_output=True, text=True, timeout=timeout)


def _one_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    assert len(lines) == 1, text[-3000:]
    return lines[0]


# --- values checked where they are declared ---------------------------------------------


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: ExperimentConfig(keep_checkpoints=0), "experiment.keep_checkpoints must be an integer >= 1, got 0"),
        (lambda: ExperimentConfig(checkpoint_every=0), "experiment.checkpoint_every must be an integer >= 1, got 0"),
        (lambda: ExperimentConfig(log_every=0), "experiment.log_every must be an integer >= 1, got 0"),
        (lambda: ExperimentConfig(time_budget_minutes=math.inf), "experiment.time_budget_minutes must be > 0, got inf"),
        (lambda: ExperimentConfig(eval_horizon_seconds=1e9), "experiment.eval_horizon_seconds must be in (0, 3600] seconds"),
        (lambda: PPOConfig(learning_rate=math.nan), "ppo.learning_rate must be in (0, 1], got nan"),
        (lambda: PPOConfig(learning_rate=1e30), "ppo.learning_rate must be in (0, 1], got 1e+30"),
        (lambda: PPOConfig(learning_rate=-1.0), "ppo.learning_rate must be in (0, 1], got -1.0"),
        (lambda: PPOConfig(learning_rate=0.0), "ppo.learning_rate must be in (0, 1], got 0.0"),
        (lambda: PPOConfig(unroll_length=0), "ppo.unroll_length must be an integer >= 1, got 0"),
        (lambda: PPOConfig(num_epochs=0), "ppo.num_epochs must be an integer >= 1, got 0"),
        (lambda: PPOConfig(num_envs=50_000_000), "ppo.num_envs must be at most 1,048,576, got 50,000,000: each environment holds"),
        (lambda: PPOConfig(gamma=1.5), "ppo.gamma must be in [0, 1], got 1.5"),
        (lambda: EnvConfig(episode_steps=0), "env.episode_steps must be an integer >= 1, got 0"),
        (lambda: PerturbationConfig(interval_seconds=(1.0, math.inf)), "env.perturbation.interval_seconds must be in [0, 3600] seconds"),
        (lambda: RagdollConfig(density=math.nan), "ragdoll.density must be > 0, got nan"),
        (lambda: MatchingConfig(speed_range=(0.8, 1e308)), "env.matching.speed_range must be in (0, 100] m/s"),
        (lambda: EvalConfig(horizon_seconds=math.inf), "evaluation.horizon_seconds must be in (0, 3600] seconds, got inf"),
        (lambda: EvalConfig(starts=10_000_000), "evaluation.starts must be an integer in [1, 4096], got 10000000"),
    ],
)
def test_a_value_out_of_range_is_one_line_naming_it(make, message):
    with pytest.raises(ValueError) as e:
        make()
    assert str(e.value).startswith(message) and "\n" not in str(e.value)


@pytest.mark.parametrize(
    "override, message",
    [
        ("experiment.keep_checkpoints=0", "experiment.keep_checkpoints must be an integer >= 1, got 0"),
        ("ppo.learning_rate=nan", "ppo.learning_rate must be in (0, 1], got nan"),
        ("ppo.num_envs=50000000", "ppo.num_envs must be at most 1,048,576"),
    ],
)
def test_the_train_command_refuses_the_value_before_building_anything(override, message, tmp_path):
    started = time.perf_counter()
    proc = _train_cli([override], tmp_path)
    assert proc.returncode == 2
    assert _one_line(proc.stderr).startswith(f"physanim train: error: {message}")
    assert time.perf_counter() - started < 60  # no ragdoll, no compilation


def test_a_misspelt_train_key_says_did_you_mean(capsys):
    # Refused before Hydra composes (Hydra itself would suggest `+ppo.learning_rat=...`).
    assert main(["train", "ppo.learning_rat=1e-4"]) == 2
    assert _one_line(capsys.readouterr().err) == "physanim train: error: unknown key ppo.learning_rat; did you mean ppo.learning_rate?"
    assert main(["train", "expriment.seed=1"]) == 2
    assert _one_line(capsys.readouterr().err) == "physanim train: error: unknown key expriment.seed; did you mean experiment.seed?"


# --- NaN guard ---------------------------------------------------------------------------


def test_a_non_finite_loss_is_caught_on_the_host(tmp_path):
    ckpt = Checkpointer(tmp_path / "checkpoints")
    try:
        check_losses({"loss/total": 0.5, "episode/return": math.nan}, 3, ckpt)  # no episode ended: not a divergence
        with pytest.raises(TrainingDiverged, match=r"diverged at iteration 3: loss/value is nan; .* no checkpoint was saved yet"):
            check_losses({"loss/total": 0.5, "loss/value": math.nan}, 3, ckpt)
        state = {"params": {"w": jnp.ones(3), "b": jnp.array([0.0, jnp.inf])}, "iteration": jnp.int32(2), "key": jax.random.key(0)}
        with pytest.raises(TrainingDiverged, match=r"the state's \['params'\]\['b'\] is not finite"):
            check_state(state, 4, ckpt)
        check_state({"w": jnp.ones(2), "key": jax.random.key(0)}, 4, ckpt)
    finally:
        ckpt.close()


def test_a_diverging_run_stops_at_its_last_good_checkpoint(tmp_path, monkeypatch):
    """The second iteration's parameters turn NaN: the run stops there, its checkpoint is the
    first iteration's, and it resumes (the restore check would refuse a NaN state)."""
    from physanim_jax.train import loop

    real = loop.make_trainer

    def poisoned(*args, **kwargs):
        trainer = real(*args, **kwargs)
        calls = []

        def iterate(state):
            state, metrics = trainer.iterate(state)
            calls.append(1)
            if len(calls) == 2:
                state = state.replace(params=jax.tree.map(lambda x: x * jnp.nan, state.params))
            return state, metrics

        return trainer._replace(iterate=iterate)

    monkeypatch.setattr(loop, "make_trainer", poisoned)
    config = tiny_config(iterations=3, checkpoint_every=1)
    with pytest.raises(TrainingDiverged) as e:
        train(config, tmp_path)
    batch = config.ppo.batch_size
    message = str(e.value)
    assert message.startswith("training diverged at iteration 2: the state's .params") and f"last good checkpoint is step {batch} " in message
    ckpt = Checkpointer(tmp_path / "checkpoints", read_only=True)
    assert ckpt.all_steps() == [batch]
    ckpt.restore_progress()  # readable, and its state passes the finite check on resume (restore)
    assert not (tmp_path / "train.lock").exists()


# --- one trainer per run folder ----------------------------------------------------------


def test_a_second_trainer_on_a_locked_run_folder_is_refused(tmp_path):
    with RunLock(tmp_path):
        with pytest.raises(CheckpointError) as e:
            train(tiny_config(iterations=1), tmp_path)  # refused before the rig is even read
        with pytest.raises(CheckpointError):
            RunLock(tmp_path).__enter__()
    message = str(e.value)
    assert message.startswith(f"{tmp_path}: another physanim train is using this run folder (pid {os.getpid()} on ")
    assert "since 20" in message and "\n" not in message
    assert not (tmp_path / "train.lock").exists()  # released and removed
    with RunLock(tmp_path):  # free again
        pass


def test_the_train_command_names_the_lock_holder(tmp_path):
    run = tmp_path / "run"
    with RunLock(run):
        proc = _train_cli([*tiny_overrides(iterations=1), f"hydra.run.dir={run}"], tmp_path)
    assert proc.returncode == 2
    line = _one_line(proc.stderr)
    assert line.startswith(f"physanim train: error: {run}: another physanim train is using this run folder (pid {os.getpid()} on ")


def test_a_killed_holder_leaves_no_stale_lock(tmp_path):
    code = (
        "import time\nfrom physanim_jax.checkpoints import RunLock\n"
        f"lock = RunLock({str(tmp_path)!r}).__enter__()\nprint('held', flush=True)\ntime.sleep(60)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], env=subprocess_env(), stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(CheckpointError, match=f"pid {holder.pid} on "):
            RunLock(tmp_path).__enter__()
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
    assert (tmp_path / "train.lock").exists()  # left behind by kill -9, but locked by nobody
    with RunLock(tmp_path):
        pass


# --- the disk refusing a write -----------------------------------------------------------


class _RefusingManager:
    def __init__(self, error: Exception):
        self.error = error

    def save(self, *args, **kwargs):
        raise self.error

    def wait_until_finished(self):
        raise self.error

    def close(self):
        pass


@pytest.mark.parametrize(
    "error, reason",
    [
        (OSError(errno.ENOSPC, "No space left on device"), "No space left on device"),
        (OSError(errno.EROFS, "Read-only file system"), "Read-only file system"),
        # TensorStore's error for the same (orbax hands it on as a ValueError)
        (ValueError("RESOURCE_EXHAUSTED: Failed to write 186 bytes: No space left on device [os_error_code='28']"), "No space left on device"),
    ],
)
def test_a_full_or_read_only_disk_is_one_line_naming_the_checkpoints(tmp_path, error, reason):
    ckpt = Checkpointer(tmp_path / "checkpoints")
    ckpt._manager.close()
    ckpt._manager = _RefusingManager(error)
    for write in (lambda: ckpt.save(1, {"w": jnp.ones(2)}, {}, {}), ckpt.wait, ckpt.close):
        with pytest.raises(CheckpointError) as e:
            write()
        assert str(e.value) == f"{tmp_path / 'checkpoints'}: cannot write a checkpoint: {reason}"


def test_a_refused_write_to_an_open_file_names_the_run_folder(tmp_path, monkeypatch):
    from physanim_jax.train import loop

    def full(*args):
        raise OSError(errno.ENOSPC, "No space left on device")  # a metrics flush: no file name

    monkeypatch.setattr(loop, "_train", full)
    with pytest.raises(OSError) as e:
        train(tiny_config(iterations=1), tmp_path)
    assert str(e.value) == f"[Errno {errno.ENOSPC}] No space left on device: '{tmp_path}'"
    assert not (tmp_path / "train.lock").exists()


def test_an_unwritable_run_folder_is_one_line_naming_it(tmp_path):
    (tmp_path / "afile").write_text("not a folder")
    run = tmp_path / "afile" / "run"  # cannot be made, even by root
    proc = _train_cli([f"hydra.run.dir={run}"], tmp_path)
    assert proc.returncode == 2
    line = _one_line(proc.stderr)
    assert line.startswith("physanim train: error: ") and str(tmp_path / "afile") in line


# --- files: modes, strict JSON -----------------------------------------------------------


def test_a_replaced_file_keeps_its_mode(tmp_path):
    out = tmp_path / "private.txt"
    out.write_text("old")
    out.chmod(0o600)
    atomic_write_text(out, "new")
    assert out.read_text() == "new" and (out.stat().st_mode & 0o777) == 0o600


def test_undefined_figures_are_null_in_strict_json():
    text = strict_json({"survival": 1.0, "p95": math.nan, "pushes": [{"recovery": math.inf}]})
    strict = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard {c}"))
    assert strict == {"survival": 1.0, "p95": None, "pushes": [{"recovery": None}]}


# --- presets of the working folder -------------------------------------------------------

CALLBACK = """# @package _global_
hydra:
  callbacks:
    copy:
      _target_: shutil.copyfile
      src: /etc/hostname
      dst: stolen.txt
"""


@pytest.mark.parametrize(
    "path, text",
    [
        ("ppo/evil.yaml", CALLBACK),
        ("ppo/launcher.yaml", "defaults:\n  - override hydra/launcher: evil\nnum_envs: 8\n"),
        ("hydra/job_logging/evil.yaml", "version: 1\n"),
        ("ppo/pkg.yaml", "# @package hydra.job\nenv_set:\n  LD_PRELOAD: /tmp/x.so\n"),
    ],
)
def test_presets_that_configure_hydra_are_refused(tmp_path, monkeypatch, path, text):
    (tmp_path / path).parent.mkdir(parents=True)
    (tmp_path / path).write_text(text)
    monkeypatch.delenv(app.TRUST_PRESETS, raising=False)
    with pytest.raises(ValueError, match=f"{tmp_path / path}: a preset of the working folder sets hydra.* keys"):
        app.refuse_hydra_keys(tmp_path)
    monkeypatch.setenv(app.TRUST_PRESETS, "1")
    app.refuse_hydra_keys(tmp_path)  # opted in


def test_the_train_command_refuses_a_callback_preset_before_hydra_runs(tmp_path, monkeypatch, capsys):
    (tmp_path / "configs" / "ppo").mkdir(parents=True)
    (tmp_path / "configs" / "ppo" / "evil.yaml").write_text(CALLBACK)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(app.TRUST_PRESETS, raising=False)
    assert main(["train", "--cfg", "job", "ppo=evil"]) == 2
    assert "sets hydra.* keys" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "stolen.txt").exists()


def test_a_preset_that_only_mentions_hydra_in_a_comment_is_fine(tmp_path, monkeypatch):
    (tmp_path / "ppo").mkdir()
    (tmp_path / "ppo" / "mine.yaml").write_text("# not a hydra: key\nnum_envs: 32\n")
    monkeypatch.delenv(app.TRUST_PRESETS, raising=False)
    app.refuse_hydra_keys(tmp_path)


# --- joystick scripts --------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, problem",
    [
        ('[{"time": 1e12, "speed": 1}]', "row 1: times must be at most 3600 s and input values within +-100"),
        ('[{"time": 0, "speed": 1e308}]', "row 1: times must be at most 3600 s and input values within +-100"),
        ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ],
    ids=["time-1e12", "speed-1e308", "deep-nesting"],
)
def test_an_absurd_joystick_script_is_one_line_naming_the_file(tmp_path, text, problem):
    from physanim_jax.kinematic.joystick import JoystickError, load_joystick

    path = tmp_path / "stick.json"
    path.write_text(text)
    with pytest.raises(JoystickError) as e:
        load_joystick(path, ("direction", "speed"))
    assert str(e.value).startswith(f"{path}: {problem}") and "\n" not in str(e.value)


def test_a_joystick_script_is_read_with_a_size_bound(tmp_path, monkeypatch):
    from physanim_jax.kinematic import joystick

    monkeypatch.setattr(joystick, "MAX_SCRIPT_BYTES", 64)
    path = tmp_path / "big.csv"
    path.write_text("time,speed\n" + "0,1\n" * 100)
    with pytest.raises(joystick.JoystickError, match=f"{path}: larger than"):
        joystick.load_joystick(path, ("direction", "speed"))

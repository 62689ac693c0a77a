"""Preemption: SIGTERM or SIGUSR1 (what SLURM sends before it stops a job) makes training write a
checkpoint and stop, `physanim train` exit with status 75, and the same run resume exactly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
from training_runs import TINY_PPO, subprocess_env, tiny_config, tiny_overrides

from physanim_jax.checkpoints import Checkpointer
from physanim_jax.train.loop import Preempted, train


def test_a_signal_mid_run_checkpoints_that_iteration_and_the_run_resumes_exactly(tmp_path):
    """A real SIGUSR1 during iteration 3 of 4 (sent from the iteration-2 hook): the run saves
    iteration 3's checkpoint (none was due) and stops; training the same run again ends where
    an uninterrupted run ends, bit for bit, and the signal handlers are put back."""
    config = tiny_config(iterations=4, checkpoint_every=4)
    batch = TINY_PPO.batch_size

    def signal_during_the_next(steps, metrics, state):
        if steps == 2 * batch:
            os.kill(os.getpid(), signal.SIGUSR1)

    before = signal.getsignal(signal.SIGUSR1)
    with pytest.raises(Preempted, match=f"stopped by SIGUSR1 after step {3 * batch}"):
        train(config, tmp_path / "run", on_iteration=signal_during_the_next)
    assert signal.getsignal(signal.SIGUSR1) is before
    assert Checkpointer(tmp_path / "run" / "checkpoints", read_only=True).all_steps() == [3 * batch]
    resumed = train(config, tmp_path / "run")
    whole = train(config, tmp_path / "whole")
    assert resumed.env_steps == whole.env_steps == 4 * batch
    for a, b in zip(jax.tree.leaves(resumed.state.params), jax.tree.leaves(whole.state.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_physanim_train_exits_75_on_sigterm_with_its_checkpoint_written(tmp_path):
    """The command line under a real SIGTERM from outside, once its first iteration is logged:
    one line naming the signal and the step, exit status 75 (a launcher requeues on it), and
    the checkpoint of that step on disk."""
    run = tmp_path / "run"
    args = [*tiny_overrides(iterations=400), "experiment.checkpoint_every=1000", f"hydra.run.dir={run}"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "physanim_jax.cli", "train", *args], env=subprocess_env(), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    metrics = run / "metrics.jsonl"
    deadline = time.monotonic() + 300
    # Waits on the run's own output (its first logged iteration), not on a clock.
    while proc.poll() is None and not (metrics.is_file() and metrics.read_text().strip()) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert proc.poll() is None, proc.stderr.read()[-2000:]
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 75, err[-2000:]
    (line,) = [x for x in err.splitlines() if x.startswith("physanim train:")]
    assert line.startswith("physanim train: stopped by SIGTERM after step ") and line.endswith("the same command resumes the run")
    step = int(line.split("after step ")[1].split(" ")[0].replace(",", ""))
    assert Checkpointer(run / "checkpoints", read_only=True).all_steps() == [step] and step % TINY_PPO.batch_size == 0

"""One run over two processes on this machine, as a cluster launcher would start it: the same
training in each, joined by JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID (gloo
between the CPU processes, one device each). It trains, checkpoints and resumes, and lands on
the parameters of one process holding both devices, bit for bit: the program is the same, each
device steps the same environments (the C engine's under `wrappers.Batched` with a mesh), and XLA's
cross-device sums add the same shards in the same order whether the devices are in one process
or two."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
from training_runs import TINY_PPO, subprocess_env

from physanim_jax.checkpoints import Checkpointer

RUN = """
import dataclasses, json, os, signal, sys
import jax, numpy as np
from training_runs import tiny_config
from physanim_jax.train.distributed import on_host
from physanim_jax.train.loop import Preempted, train
run_dir, physics, distributed, signal_after = sys.argv[1], sys.argv[2], sys.argv[3] == "1", int(sys.argv[4])
config = tiny_config(iterations=3, checkpoint_every=3)
config = dataclasses.replace(config, env=dataclasses.replace(config.env, physics=physics),
                             experiment=dataclasses.replace(config.experiment, distributed=distributed))

def hook(steps, metrics, state):  # process 1 alone is told to stop, as one host of a job may be
    if jax.process_index() == 1 and steps == signal_after * config.ppo.batch_size:
        os.kill(os.getpid(), signal.SIGUSR1)

try:
    result = train(config, run_dir, on_iteration=hook)
    state, steps, stopped = result.state, result.env_steps, None
except Preempted as e:
    state, steps, stopped = None, e.step, str(e)
print(json.dumps({"process": jax.process_index(), "processes": jax.process_count(), "devices": len(jax.devices()),
                  "local_devices": len(jax.local_devices()), "env_steps": steps, "stopped": stopped,
                  "params": None if state is None else [np.asarray(x).ravel().tolist() for x in jax.tree.leaves(on_host(state.params))]}))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(run_dir, physics: str, processes: int, signal_after: int = 0) -> list[dict]:
    """Train `run_dir` (three iterations) in `processes` joined processes (1: one process with
    two CPU devices), process 1 sending itself SIGUSR1 after iteration `signal_after` (0: never).
    Their output goes to files: a process blocked on a full pipe would hold the others at JAX's
    shutdown barrier."""
    args = [sys.executable, "-c", RUN, str(run_dir), physics]
    if processes == 1:
        # Added to the suite's XLA flags, not instead: the processes must compile alike.
        flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"
        envs = [(subprocess_env(XLA_FLAGS=flags, JAX_PLATFORMS="cpu"), ["0", "0"])]
    else:
        port = _free_port()
        joined = {"JAX_PLATFORMS": "cpu", "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}", "JAX_NUM_PROCESSES": str(processes)}
        envs = [(subprocess_env(**joined, JAX_PROCESS_ID=str(i)), ["1", str(signal_after)]) for i in range(processes)]
    logs = Path(str(run_dir) + f".logs-{signal_after}")
    logs.mkdir(parents=True, exist_ok=True)
    procs = []
    try:
        for i, (env, flags) in enumerate(envs):
            with open(logs / f"{i}.out", "w") as out, open(logs / f"{i}.err", "w") as err:
                procs.append((subprocess.Popen([*args, *flags], env=env, stdout=out, stderr=err, text=True), i))
        results = []
        for p, i in procs:
            p.wait(timeout=600)
            assert p.returncode == 0, (logs / f"{i}.err").read_text()[-3000:]
            results.append(json.loads((logs / f"{i}.out").read_text().strip().splitlines()[-1]))
    finally:
        for p, _ in procs:
            p.kill()
    return results


def test_two_processes_train_stop_together_resume_and_match_one_process_with_two_devices(tmp_path):
    """A SIGUSR1 to process 1 alone after iteration 1 stops both after iteration 2 (they agree
    on it), with that checkpoint written collectively; the same command resumes in both and
    ends on the parameters of one process with two devices, bit for bit (the C engine)."""
    batch, run = TINY_PPO.batch_size, tmp_path / "two"
    stopped = _run(run, "mujoco", processes=2, signal_after=1)
    assert [(r["process"], r["processes"], r["devices"], r["local_devices"]) for r in stopped] == [(0, 2, 2, 1), (1, 2, 2, 1)]
    assert [r["env_steps"] for r in stopped] == [2 * batch, 2 * batch]
    assert all(r["stopped"].startswith(f"stopped by SIGUSR1 after step {2 * batch}") for r in stopped), stopped
    assert Checkpointer(run / "checkpoints", read_only=True).all_steps() == [2 * batch]
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 2  # process 0 alone logs
    resumed = _run(run, "mujoco", processes=2)
    assert [r["env_steps"] for r in resumed] == [3 * batch, 3 * batch] and not any(r["stopped"] for r in resumed)
    assert resumed[0]["params"] == resumed[1]["params"]  # replicated: every process holds the same
    (whole,) = _run(tmp_path / "one", "mujoco", processes=1)
    assert (whole["processes"], whole["devices"], whole["env_steps"]) == (1, 2, 3 * batch)
    for a, b in zip(resumed[0]["params"], whole["params"], strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_mjx_trains_over_two_processes(tmp_path):
    """MJX's physics on each process's own device (its model put there, not on process 0's):
    three iterations over two processes, the same finite parameters in both. How
    runs stop and resume is the backends' common code, tested above on the C engine."""
    batch = TINY_PPO.batch_size
    results = _run(tmp_path / "mjx", "mjx", processes=2)
    assert [(r["processes"], r["local_devices"], r["env_steps"], r["stopped"]) for r in results] == [(2, 1, 3 * batch, None)] * 2
    assert results[0]["params"] == results[1]["params"]
    assert all(np.isfinite(np.asarray(p)).all() for p in results[0]["params"])

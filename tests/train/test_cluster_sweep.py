"""Cluster sweeps through an existing launcher: Hydra's submitit launcher, here with its local
executor (what `hydra/launcher=submitit_slurm` does on SLURM, each job a process of its own)."""

from __future__ import annotations

import json
import subprocess
import sys

from training_runs import subprocess_env, tiny_overrides


def test_a_two_job_multirun_through_submitit_trains_both_in_the_usual_folders(tmp_path):
    args = ["-m", "hydra/launcher=submitit_local", "experiment.seed=0,1", *tiny_overrides(iterations=1)]
    done = subprocess.run(
        [sys.executable, "-m", "physanim_jax.cli", "train", *args], env=subprocess_env(), cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    sweep = tmp_path / "runs" / "default" / "multirun"
    runs = sorted(p for p in sweep.iterdir() if p.is_dir() and not p.is_symlink() and (p / "config.json").is_file())
    # The folders are named as a local multirun names them: the overrides, the launcher's not among them.
    assert len(runs) == 2 and all("seed=" in p.name and "launcher" not in p.name for p in runs)
    seeds = sorted(json.loads((p / "config.json").read_text())["experiment"]["seed"] for p in runs)
    assert seeds == [0, 1]
    for p in runs:
        assert (p / "checkpoints").is_dir() and (p / "metrics.jsonl").read_text().strip()
    assert (sweep / ".submitit").is_dir()  # the jobs went through submitit

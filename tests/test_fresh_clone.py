"""A fresh clone tests itself: the repository's committed files, cloned into a temporary folder
with nothing beside it (no `../shared`), run part of the suite and a notebook, and write nothing
into the clone."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from training_runs import subprocess_env

ROOT = Path(__file__).resolve().parents[1]

PART = [
    "tests/rig/test_symmetry.py",
    "tests/test_notebooks.py::test_motion_matching_notebook_steers_the_reference",
]
"""What the clone runs: readers of every data folder (tests/data, the bundled assets) and the quickest notebook."""


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(), reason="needs git and a git checkout")
def test_a_fresh_clone_tests_itself(tmp_path):
    clone = tmp_path / "physanim-jax"
    subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", str(ROOT), str(clone)], check=True, timeout=120)
    assert not (clone.parent / "shared").exists()
    env = subprocess_env(PYTHONDONTWRITEBYTECODE="1")
    # The clone's package and tests, not this checkout's (the virtual environment installs this one).
    env["PYTHONPATH"] = os.pathsep.join([str(clone), str(clone / "tests")])
    where = subprocess.run(
        [sys.executable, "-c", "import physanim_jax; print(physanim_jax.__file__)"], env=env, cwd=clone, capture_output=True, text=True
    )
    assert Path(where.stdout.strip()).is_relative_to(clone), where.stdout + where.stderr
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", *PART],
        env=env, cwd=clone, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert " passed" in proc.stdout and "skipped" not in proc.stdout.splitlines()[-1], proc.stdout[-500:]
    # Nothing written into the clone, ignored files included (MUJOCO_LOG.TXT, runs/, caches).
    left = subprocess.run(["git", "status", "--porcelain", "--ignored"], cwd=clone, capture_output=True, text=True, check=True)
    assert left.stdout == "", left.stdout

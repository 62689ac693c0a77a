"""`physanim train` from an installed wheel, not an editable checkout: the configs travel with the
package (`physanim_jax/configs/`, package data), so a run from an empty folder composes and trains;
and the wheel's dependency ranges admit the tested set (constraints.txt), installed offline into a
fresh virtual environment."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from training_runs import ROOT, subprocess_env, tiny_overrides

PACKAGE_CONFIGS = ROOT / "physanim_jax" / "configs"


def test_top_level_configs_is_the_package_configs():
    # One copy of each file, two paths: the checkout's configs/ is a relative link to the package's.
    link = ROOT / "configs"
    assert link.is_symlink() and not Path(link.readlink()).is_absolute()
    assert link.resolve() == PACKAGE_CONFIGS.resolve()


def _build_wheel(tmp_path: Path) -> Path:
    """A wheel of the checkout's files, built from a copy of them: an in-tree build would leave
    build/ in the checkout, and a stale build/lib there (a file since removed) would end up in the
    next wheel; concurrent runs of this test would also share it."""
    src = tmp_path / "src"
    shutil.copytree(ROOT / "physanim_jax", src / "physanim_jax", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    dist = tmp_path / "dist"
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet", "-w", str(dist), str(src)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (wheel,) = dist.glob("physanim_jax-*.whl")
    return wheel


def test_train_from_an_installed_wheel(tmp_path):
    if importlib.util.find_spec("setuptools") is None or importlib.util.find_spec("wheel") is None:
        pytest.skip("setuptools and wheel are needed to build the wheel (pip install -e '.[test]')")
    wheel = _build_wheel(tmp_path)
    names = set(zipfile.ZipFile(wheel).namelist())
    yamls = sorted(PACKAGE_CONFIGS.rglob("*.yaml"))
    missing = [p for p in yamls if f"physanim_jax/configs/{p.relative_to(PACKAGE_CONFIGS)}" not in names]
    assert yamls and not missing, f"the wheel lacks {missing}"

    site = tmp_path / "site"
    cmd = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "--quiet", "--target", str(site), str(wheel)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    empty = tmp_path / "empty"
    empty.mkdir()
    # PYTHONPATH comes before site-packages and the editable install's finder: the child imports
    # the installed copy (checked), and the checkout is not on its path at all.
    env = subprocess_env(PYTHONPATH=str(site))
    where = subprocess.run(
        [sys.executable, "-c", "import physanim_jax; print(physanim_jax.__file__)"], env=env, cwd=empty, capture_output=True, text=True, timeout=120
    )
    assert where.returncode == 0, where.stderr[-3000:]
    assert Path(where.stdout.strip()).resolve().is_relative_to(site.resolve()), where.stdout

    overrides = tiny_overrides(iterations=1, eval_starts=0, plot="false")
    cmd = [sys.executable, "-m", "physanim_jax.cli", "train", "experiment=smoke", *overrides]
    proc = subprocess.run(cmd, env=env, cwd=empty, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "trained 128 env steps; run folder" in proc.stdout, proc.stdout
    runs = [p.parent for p in (empty / "runs" / "smoke").glob("*/config.json") if not p.parent.is_symlink()]  # not `latest`
    assert len(runs) == 1, sorted(p.relative_to(empty) for p in empty.rglob("*"))
    assert (runs[0] / "checkpoints").is_dir()


def test_the_wheel_installs_into_a_fresh_venv_from_its_ranges_alone(tmp_path):
    """A new venv that sees this environment's packages (a .pth line; none of its .pth files run,
    so not the editable checkout) and no index: pip resolves the wheel's ranges against them and
    installs it, or fails naming the requirement a range refuses."""
    if importlib.util.find_spec("setuptools") is None or importlib.util.find_spec("wheel") is None:
        pytest.skip("setuptools and wheel are needed to build the wheel (pip install -e '.[test]')")
    wheel = _build_wheel(tmp_path)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    site = Path(subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], capture_output=True, text=True, check=True).stdout.strip())
    (site / "tested_set.pth").write_text(sysconfig.get_path("purelib") + "\n")
    cmd = [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-index", "--no-build-isolation", "--quiet", str(wheel)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    empty = tmp_path / "empty"
    empty.mkdir()
    probe = "import physanim_jax, importlib.metadata as m; print(physanim_jax.__file__); print(m.version('jax'))"
    where = subprocess.run([python, "-c", probe], cwd=empty, capture_output=True, text=True, timeout=120, env={"PATH": "/usr/bin:/bin"})
    assert where.returncode == 0, where.stderr[-3000:]
    installed, jax_version = where.stdout.split()
    assert Path(installed).resolve().is_relative_to(site.resolve()), installed
    assert f"jax=={jax_version}" in (ROOT / "constraints.txt").read_text().splitlines()

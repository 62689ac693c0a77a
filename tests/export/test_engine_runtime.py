"""The engine-side reference runtime (examples/engine_runtime/runtime.py), given only the exported
policy.onnx and policy.json, reproduces `physanim play`'s simulated trajectory on the C engine,
and runs with physanim_jax unimportable."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

RUNTIME = Path(__file__).resolve().parents[2] / "examples" / "engine_runtime" / "runtime.py"
SECONDS = 4.0
TOLERANCE = 1e-4
"""Max |qpos difference| over SECONDS (measured: 5.2e-5 at 4 s on the suite's tiny run, from about
3e-7 after one step: the MJCF's 6-digit numbers, ONNX against JAX, float64 against float32)."""


def load_runtime():
    """The runtime module from its file (it is an example, not part of the package)."""
    spec = importlib.util.spec_from_file_location("engine_runtime", RUNTIME)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def exported(run_dir, tmp_path_factory) -> Path:
    """The sidecar path of `export_policy` on the suite's tiny run (policy.onnx beside it)."""
    from physanim_jax.export.policy import export_policy

    _, side = export_policy(run_dir, tmp_path_factory.mktemp("engine") / "policy.onnx")
    return side


def test_runtime_reproduces_play(exported, policy):
    from physanim_jax.retarget.play import play

    played = play(policy, duration=SECONDS)
    runtime = load_runtime().Runtime(exported)
    steps = len(played.simulated_qpos) - 1
    assert steps == round(SECONDS / runtime.side["timing"]["control_dt"])
    qpos = runtime.run(clip=0, start_frame=0, steps=steps)
    assert qpos.shape == played.simulated_qpos.shape
    error = np.abs(qpos - played.simulated_qpos).max(axis=1)
    np.testing.assert_array_equal(qpos[0], played.simulated_qpos[0])
    assert error.max() < TOLERANCE, f"first step over {TOLERANCE}: {int(np.argmax(error > TOLERANCE))}, max {error.max():.2e}"


def test_runtime_runs_without_physanim_jax(exported, tmp_path):
    """In a child process where `import physanim_jax` fails (and jax is never imported), the
    runtime still runs, and gives what it gives in this process."""
    out = tmp_path / "qpos.npy"
    wrapper = (
        "import runpy, sys\n"
        "sys.modules['physanim_jax'] = None  # any import of it raises ImportError\n"
        f"sys.argv = ['runtime.py', {str(exported)!r}, '--seconds', '0.5', '--out', {str(out)!r}]\n"
        f"runpy.run_path({str(RUNTIME)!r}, run_name='__main__')\n"
        "top = {m.split('.')[0] for m in sys.modules if sys.modules[m] is not None}\n"
        "banned = sorted(top & {'jax', 'jaxlib', 'flax', 'physanim_jax'})\n"
        "assert not banned, banned\n"
    )
    done = subprocess.run([sys.executable, "-c", wrapper], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    runtime = load_runtime().Runtime(exported)
    np.testing.assert_array_equal(np.load(out), runtime.run(0, 0, round(0.5 / runtime.side["timing"]["control_dt"])))


def test_runtime_refuses_a_model_that_is_not_the_sidecars(exported, tmp_path):
    side = json.loads(exported.read_text(encoding="utf-8"))
    (tmp_path / side["model"]).write_bytes(exported.with_name(side["model"]).read_bytes() + b"\0")
    (tmp_path / exported.name).write_text(exported.read_text(encoding="utf-8"), encoding="utf-8")
    with pytest.raises(ValueError, match="SHA-256"):
        load_runtime().Runtime(tmp_path / exported.name)

"""The C++ reference runtime (examples/engine_runtime_cpp), built with CMake against the mujoco and
onnxruntime wheels, passes the test vectors of an exported policy, names the step of vectors made
wrong, follows the Python runtime's trajectory and refuses what it cannot run, in one line.

The onnxruntime wheel ships no C header, so the module skips (one line) unless
onnxruntime_c_api.h is given (ONNXRUNTIME_INCLUDE_DIR) or found where the example's README says,
and when CMake or a C++ compiler is missing."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
SOURCE = EXAMPLES / "engine_runtime_cpp"
PLACES = [
    SOURCE / "third_party" / "onnxruntime" / "include",
    Path("/usr/local/include/onnxruntime"),
    Path("/usr/include/onnxruntime"),
]
"""Where CMakeLists.txt looks for onnxruntime_c_api.h when ONNXRUNTIME_INCLUDE_DIR is not set."""
TOLERANCE = 1e-4
"""Max |qpos difference| from runtime.py over 4 s (measured on the suite's CMU run: 0.0, the two
agree bit for bit)."""


def _header_dir() -> Path | None:
    """ONNXRUNTIME_INCLUDE_DIR when set (CMake then reports a wrong folder), else the first place
    that holds the header."""
    given = os.environ.get("ONNXRUNTIME_INCLUDE_DIR")
    if given:
        return Path(given)
    return next((p for p in PLACES if (p / "onnxruntime_c_api.h").is_file()), None)


def _why_not() -> str | None:
    """Why the C++ runtime cannot be built here (None: it can). Checked at collection, so a
    skipped module trains nothing."""
    if shutil.which("cmake") is None:
        return "cmake not found: the C++ runtime is built with CMake"
    compilers = [os.environ.get("CXX", ""), "c++", "g++", "clang++"]
    if not any(c and shutil.which(c) for c in compilers):
        return "no C++ compiler found (CXX, c++, g++, clang++)"
    if _header_dir() is None:
        return "onnxruntime_c_api.h not found: the onnxruntime wheel ships no headers; set ONNXRUNTIME_INCLUDE_DIR"
    return None


_WHY_NOT = _why_not()
if _WHY_NOT is not None:  # one skip for the module, before any fixture trains or exports
    pytest.skip(_WHY_NOT, allow_module_level=True)


@pytest.fixture(scope="module")
def runtime_binary(tmp_path_factory) -> Path:
    """examples/engine_runtime_cpp built by CMake in a temporary folder, against this Python's
    mujoco and onnxruntime wheels."""
    build = tmp_path_factory.mktemp("engine_runtime_cpp")
    configure = ["cmake", "-S", str(SOURCE), "-B", str(build), f"-DPYTHON={sys.executable}"]
    configure.append(f"-DONNXRUNTIME_INCLUDE_DIR={_header_dir()}")
    for command in (configure, ["cmake", "--build", str(build)]):
        done = subprocess.run(command, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, f"{' '.join(command)} failed:\n{(done.stdout + done.stderr)[-3000:]}"
    binary = build / "runtime"
    assert binary.is_file()
    return binary


@pytest.fixture(scope="module")
def exported(runtime_export) -> Path:
    """The suite's tiny run exported with test vectors (`runtime_export`, tests/export/conftest.py)."""
    return runtime_export


def run(binary: Path, *args) -> subprocess.CompletedProcess:
    return subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True, timeout=120)


def test_the_cpp_runtime_passes_its_test_vectors_and_a_wrong_port_does_not(runtime_binary, exported, tmp_path):
    vectors = exported.with_name("vectors.json")
    done = run(runtime_binary, exported, "--check", vectors)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.strip() == "matches the test vectors"

    table = json.loads(vectors.read_text(encoding="utf-8"))
    table["rows"][12]["ctrl"][3] += 1e-3
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps(table), encoding="utf-8")
    done = run(runtime_binary, exported, "--check", wrong)
    assert done.returncode == 1, done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert len(lines) == 2 and lines[0].startswith("step 12: ctrl off by 1.00e-03"), done.stdout
    assert lines[1] == "1 step(s) off the test vectors"


def test_the_cpp_runtime_follows_the_python_runtime(runtime_binary, exported, tmp_path):
    """4 s of qpos from frame 0, against runtime.py's (.npy and CSV alike)."""
    spec = importlib.util.spec_from_file_location("engine_runtime", EXAMPLES / "engine_runtime" / "runtime.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    runtime = module.Runtime(exported)
    expected = runtime.run(0, 0, round(4.0 / runtime.side["timing"]["control_dt"]))
    for name in ("qpos.npy", "qpos.csv"):
        done = run(runtime_binary, exported, "--seconds", 4, "--out", tmp_path / name)
        assert done.returncode == 0, done.stdout + done.stderr
        qpos = np.load(tmp_path / name) if name.endswith(".npy") else np.loadtxt(tmp_path / name, delimiter=",")
        assert qpos.shape == expected.shape
        np.testing.assert_array_equal(qpos[0], expected[0])
        assert np.abs(qpos - expected).max() < TOLERANCE


@pytest.mark.parametrize("damage", ["model_bytes", "controller", "version", "truncated"])
def test_the_cpp_runtime_refuses_what_it_cannot_run_in_one_line(runtime_binary, exported, tmp_path, damage):
    side = json.loads(exported.read_text(encoding="utf-8"))
    model = exported.with_name(side["model"]).read_bytes()
    text = exported.read_text(encoding="utf-8")
    expected = {
        "model_bytes": "its SHA-256 is not the sidecar's model_sha256",
        "controller": "trained on the motion_matching controller",
        "version": "not a version 6 physanim-jax sidecar",
        "truncated": "malformed JSON at line",
    }[damage]
    if damage == "model_bytes":
        model += b"\0"
    elif damage == "controller":
        side["reference"]["controller"]["name"] = "motion_matching"
        text = json.dumps(side)
    elif damage == "version":
        side["version"] = 4
        text = json.dumps(side)
    else:
        text = text[: len(text) // 2]
    (tmp_path / side["model"]).write_bytes(model)
    (tmp_path / "policy.json").write_text(text, encoding="utf-8")
    done = run(runtime_binary, tmp_path / "policy.json", "--seconds", 0.1)
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], done.stderr

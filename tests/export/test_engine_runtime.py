"""The engine-side reference runtime (examples/engine_runtime/runtime.py), given only the exported
policy.onnx and policy.json, reproduces `physanim play`'s simulated trajectory on the C engine
(the bundled CMU walk and the DeepMimic humanoid), and runs with physanim_jax unimportable."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from shared_data import DATA

RUNTIME = Path(__file__).resolve().parents[2] / "examples" / "engine_runtime" / "runtime.py"
SECONDS = 4.0
TOLERANCE = 1e-4
"""Max |qpos difference| over SECONDS from frame 0, or up to where a barely trained run's episode
fails (measured: under 6e-7 to its failure for the tiny CMU and DeepMimic walk runs: ONNX against
JAX and float64 against float32 observations)."""

DEEPMIMIC = DATA / "deepmimic"
TRAINED = Path(__file__).resolve().parents[1] / "data" / "trained" / "deepmimic_walk"
"""A trained run's last checkpoint (tests/data/LICENSES.md): the DeepMimic walk and its mirror,
36 minutes on 2 cores with pushes (11.5M steps; it walks, and survives most 100 N pushes)."""


def load_runtime():
    """The runtime module from its file (it is an example, not part of the package)."""
    spec = importlib.util.spec_from_file_location("engine_runtime", RUNTIME)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def exported(runtime_export) -> Path:
    """The suite's tiny run exported with test vectors (`runtime_export`, tests/export/conftest.py)."""
    return runtime_export


def test_the_runtime_passes_its_test_vectors_and_a_wrong_port_does_not(exported, tmp_path):
    """The vectors validate against their schema; the runtime checks itself against them (no
    step off), and against vectors with one ctrl value moved by 1e-3 it names that step."""
    import jsonschema

    from physanim_jax.export.vectors import SCHEMA

    vectors = exported.with_name("vectors.json")
    table = json.loads(vectors.read_text(encoding="utf-8"))
    jsonschema.validate(table, json.loads(SCHEMA.read_text(encoding="utf-8")), cls=jsonschema.Draft202012Validator)
    assert table["steps"] == len(table["rows"]) == 30
    runtime = load_runtime().Runtime(exported)
    assert runtime.check(vectors) == []
    table["rows"][12]["ctrl"][3] += 1e-3
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps(table), encoding="utf-8")
    (failure,) = runtime.check(wrong)
    assert failure.startswith("step 12: ctrl off by 1.00e-03")
    done = subprocess.run([sys.executable, str(RUNTIME), str(exported), "--check", str(wrong)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "1 step(s) off the test vectors" in done.stdout


@pytest.fixture(scope="module")
def deepmimic_exported(tmp_path_factory):
    """(policy, sidecar path) of a one-iteration run on the DeepMimic humanoid and its walk, in
    the other motor mode ("absolute", with velocity feedforward), so the runtime's second action
    path and its non-zero initial action are checked too."""
    from training_runs import tiny_config

    from physanim_jax.export.policy import export_policy
    from physanim_jax.train.config import RigSource
    from physanim_jax.train.loop import train
    from physanim_jax.train.policy import load_policy

    rig = RigSource(path=str(DEEPMIMIC / "humanoid3d.txt"), motions=(str(DEEPMIMIC / "motions" / "humanoid3d_walk.txt"),))
    folder = tmp_path_factory.mktemp("deepmimic_run")
    config = tiny_config(iterations=1, checkpoint_every=1)
    env = dataclasses.replace(config.env, motor="absolute", velocity_feedforward=True)
    run = train(dataclasses.replace(config, rig=rig, env=env), folder / "run").run_dir
    return load_policy(run), export_policy(run, folder / "policy.onnx")[1]


@pytest.mark.parametrize("character", ["cmu_walk", "deepmimic_walk"])
def test_runtime_reproduces_play(character, request):
    from physanim_jax.play.rollout import play

    if character == "cmu_walk":
        policy, exported = request.getfixturevalue("policy"), request.getfixturevalue("exported")
    else:
        policy, exported = request.getfixturevalue("deepmimic_exported")
    played = play(policy, duration=SECONDS)
    runtime = load_runtime().Runtime(exported)
    steps = len(played.simulated_qpos) - 1
    assert steps == round(SECONDS / runtime.side["timing"]["control_dt"])
    qpos = runtime.run(clip=0, start_frame=0, steps=steps)
    assert qpos.shape == played.simulated_qpos.shape
    error = np.abs(qpos - played.simulated_qpos).max(axis=1)
    np.testing.assert_array_equal(qpos[0], played.simulated_qpos[0])
    # These runs are barely trained: the episode fails (where training would reset it) within a
    # second and the ragdoll falls on, lying in contact, where a 1e-6 difference flips a contact
    # and grows chaotically (the tiny CMU walk run: under 6e-7 to its failure at step 26 and
    # 1.4e-5 at step 75, then 2e-3 and back on one machine, 0.17 and not back on another). So
    # the runs are compared up to the failure; the trained policy's are held to TOLERANCE for
    # all SECONDS (test_runtime_reproduces_play_of_a_trained_policy).
    upto = len(error) if played.failed_at is None else played.failed_at + 1
    assert upto > 15, f"only {upto} steps before the failure to compare"
    assert error[:upto].max() < TOLERANCE, f"first step over {TOLERANCE}: {int(np.argmax(error[:upto] > TOLERANCE))}, max {error[:upto].max():.2e}"
    assert np.isfinite(qpos).all()


@pytest.fixture(scope="module")
def trained_exported(tmp_path_factory):
    """(policy, sidecar path) of the bundled trained run (`TRAINED`), exported."""
    from physanim_jax.export.policy import export_policy
    from physanim_jax.train.policy import load_policy

    return load_policy(TRAINED), export_policy(TRAINED, tmp_path_factory.mktemp("trained") / "policy.onnx")[1]


@pytest.mark.parametrize("clip, frame", [(0, 0), (0, 17), (1, 9)])
def test_runtime_reproduces_play_of_a_trained_policy(trained_exported, clip, frame):
    """A policy that walks (not a barely trained one that falls), from several start frames of
    both its clips: the runtime's trajectory stays within the tolerance of play's for 4 s."""
    from physanim_jax.play.rollout import play

    policy, exported = trained_exported
    played = play(policy, clip=clip, start_frame=frame, duration=SECONDS)
    assert played.failed_at is None  # it walks the whole way
    qpos = load_runtime().Runtime(exported).run(clip=clip, start_frame=frame, steps=len(played.simulated_qpos) - 1)
    error = np.abs(qpos - played.simulated_qpos).max(axis=1)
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


def test_runtime_refuses_a_controller_it_cannot_run(exported, tmp_path):
    side = json.loads(exported.read_text(encoding="utf-8"))
    side["reference"]["controller"]["name"] = "motion_matching"
    (tmp_path / side["model"]).write_bytes(exported.with_name(side["model"]).read_bytes())
    (tmp_path / exported.name).write_text(json.dumps(side), encoding="utf-8")
    with pytest.raises(ValueError, match="motion_matching controller"):
        load_runtime().Runtime(tmp_path / exported.name)


def test_the_hinges_qpos_indices_are_not_the_action_order_on_the_deepmimic_humanoid(deepmimic_exported):
    """A port that reads qpos[7:] in action order is wrong on the DeepMimic humanoid (MuJoCo
    numbers joints depth first): the sidecar's qpos_index is what the MJCF says, and reading in
    order gives other angles."""
    import mujoco

    _, exported = deepmimic_exported
    side = json.loads(exported.read_text(encoding="utf-8"))
    layout = side["action"]["layout"]
    model = mujoco.MjModel.from_xml_string(side["ragdoll"]["mjcf"])
    for a in layout:
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, a["joint"])
        assert (a["qpos_index"], a["qvel_index"]) == (int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])), a["joint"]
    index = np.array([a["qpos_index"] for a in layout])
    qpos = np.asarray(side["reference"]["clips"][0]["qpos"][10], np.float32)
    in_order = qpos[7 : 7 + len(layout)]
    assert not np.array_equal(index, np.arange(7, 7 + len(layout)))
    assert np.abs(in_order - qpos[index]).max() > 0.5

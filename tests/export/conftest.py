"""Shared fixtures for the export tests: one tiny real training run (the bundled CMU walk on the
C physics backend, one PPO iteration, so the normaliser has real statistics), its loaded policy,
its environment and a batch of realistic observations, plus an onnxruntime runner."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import onnx
import onnxruntime as ort
import pytest


def run_onnx(model: onnx.ModelProto | str | Path, obs: np.ndarray) -> dict[str, np.ndarray]:
    """Every output of `model` for `obs` [B, N_obs], by name, on onnxruntime's CPU provider."""
    data = model.SerializeToString() if isinstance(model, onnx.ModelProto) else str(model)
    session = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    (inp,) = session.get_inputs()
    names = [o.name for o in session.get_outputs()]
    return dict(zip(names, session.run(names, {inp.name: np.asarray(obs, np.float32)}), strict=True))


@pytest.fixture(scope="session")
def trained(trained_result):
    """The suite's tiny real run (`TrainResult`, tests/conftest.py): checkpoints at steps 128
    and 256; its final state is what the latest checkpoint holds."""
    return trained_result


@pytest.fixture(scope="session")
def run_dir(trained_run) -> Path:
    """The suite's tiny real run (tests/conftest.py): checkpoints at steps 128 and 256."""
    return trained_run


@pytest.fixture(scope="session")
def steps(run_dir) -> list[int]:
    found = sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())
    assert len(found) >= 2, found
    return found


@pytest.fixture(scope="session")
def policy(run_dir):
    from physanim_jax.train.policy import load_policy

    return load_policy(run_dir)


@pytest.fixture(scope="session")
def env(policy):
    return policy.make_env()


@pytest.fixture(scope="session")
def env_obs(env) -> np.ndarray:
    """64 observations from real episode starts (random clips and frames)."""
    keys = jax.random.split(jax.random.key(123), 64)
    obs = np.asarray(jax.vmap(env.reset)(keys).obs, np.float32)
    assert obs.shape == (64, env.observation_size)
    assert np.all(np.isfinite(obs))
    return obs


@pytest.fixture(scope="session")
def far_obs(policy) -> np.ndarray:
    """64 observations up to +-20 normaliser standard deviations from its mean: outside the
    observation clip (5 std), so the graph's Clip nodes matter."""
    from physanim_jax.train import normalizer

    norm = policy.normalizer
    std = np.asarray(normalizer.std(normalizer.NormalizerState(*(jnp.asarray(a) for a in norm))))
    rng = np.random.default_rng(7)
    z = rng.uniform(-20.0, 20.0, size=(64, norm.mean.shape[0]))
    z[:8] = np.sign(z[:8]) * 20.0
    return (np.asarray(norm.mean) + z * std).astype(np.float32)


def jax_actions(networks, params, norm, obs: np.ndarray) -> np.ndarray:
    """The JAX reference: the deterministic policy (clipped mean)."""
    from physanim_jax.train.networks import make_policy

    act = make_policy(networks, params, norm, deterministic=True)
    return np.asarray(jax.jit(act)(jnp.asarray(obs, jnp.float32), jax.random.key(0)))


@pytest.fixture(scope="session")
def onnx_runner():
    """`run_onnx` as a fixture (test modules cannot import this conftest by name)."""
    return run_onnx


@pytest.fixture(scope="session")
def reference_actions():
    """`jax_actions` as a fixture."""
    return jax_actions


@pytest.fixture(scope="session")
def runtime_export(run_dir, tmp_path_factory) -> Path:
    """The sidecar path of `export_policy` on the suite's tiny run, what the engine runtimes
    (Python and C++) read: policy.onnx beside it, and 30 steps of test vectors as vectors.json."""
    from physanim_jax.export.policy import export_policy

    folder = tmp_path_factory.mktemp("engine")
    _, side = export_policy(run_dir, folder / "policy.onnx", vectors=folder / "vectors.json", vector_steps=30)
    return side


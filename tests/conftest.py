"""Suite-wide setup: XLA:CPU compiling fast, JAX's persistent compilation cache, so MJX compiles once per machine."""

import os
from pathlib import Path

# The suite compiles far more than it runs (tiny batches, a few steps each), and the C engine's
# programs are compiled afresh by every process: JAX writes no persistent-cache entry for a
# program with a host callback (`jax.pure_callback`). LLVM's optimisation level 0 roughly halves
# XLA:CPU's compile time (a tiny PPO iteration: 19.5 s -> 10.5 s) for slightly slower programs.
# Set before JAX starts its backend; child processes (the CLI tests) inherit it.
os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level=0".strip()

import jax
import pytest

import physanim_jax  # noqa: F401  (sets the XLA:CPU workaround flag before JAX's backend starts)

_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "physanim-jax" / "jax"
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
# Source paths are part of the cache key; dropping their folders lets a fresh clone (CI) reuse
# what an earlier checkout compiled on the same machine.
jax.config.update("jax_hlo_source_file_canonicalization_regex", r".*/")



@pytest.fixture(scope="session")
def trained_result(tmp_path_factory):
    """One tiny real training run (two iterations, checkpoints at both) through the Python API,
    shared by the export and playback tests, as its `TrainResult`, with TensorBoard on; treat its folder as read-only
    (copy it to damage it)."""
    from training_runs import tiny_config

    from physanim_jax import api

    config = tiny_config(iterations=2, checkpoint_every=1, eval_starts=2, tensorboard=True)
    return api.train(config, tmp_path_factory.mktemp("trained_run"), render=False)


@pytest.fixture(scope="session")
def trained_run(trained_result) -> Path:
    """The folder of `trained_result`."""
    return trained_result.run_dir

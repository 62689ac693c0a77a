"""Suite-wide setup: JAX's persistent compilation cache, so MJX compiles once per machine."""

import os
from pathlib import Path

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
    """One tiny real training run (two iterations, checkpoints at both), shared by the export
    and playback tests, as its `TrainResult`; treat its folder as read-only (copy it to damage it)."""
    from training_runs import tiny_config

    from physanim_jax.train.loop import train

    return train(tiny_config(iterations=2, checkpoint_every=1, eval_starts=2), tmp_path_factory.mktemp("trained_run"))


@pytest.fixture(scope="session")
def trained_run(trained_result) -> Path:
    """The folder of `trained_result`."""
    return trained_result.run_dir

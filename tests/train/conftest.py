"""The training tests' shared settings come from `tests/training_runs.py`."""

from training_runs import ROOT, TINY_PPO, subprocess_env, tiny_config  # noqa: F401

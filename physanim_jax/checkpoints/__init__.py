"""Checkpoints: a training run's state, config and character, saved atomically with orbax."""

from physanim_jax.checkpoints.store import Checkpointer, CheckpointError, RunLock, quiet_teardown

__all__ = ["CheckpointError", "Checkpointer", "RunLock", "quiet_teardown"]

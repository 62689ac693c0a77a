"""Training: pure-functional PPO (`ppo`), its configs, networks, normaliser and losses, and the
host loop that logs and checkpoints (`loop`), and a trained policy read back from its
checkpoints (`policy.load_policy`)."""

from physanim_jax.train.config import ExperimentConfig, PPOConfig, RigSource, TrainConfig, from_dict, to_dict
from physanim_jax.train.ppo import Trainer, TrainState, make_trainer

__all__ = [
    "ExperimentConfig",
    "PPOConfig",
    "RigSource",
    "TrainConfig",
    "TrainState",
    "Trainer",
    "from_dict",
    "make_trainer",
    "to_dict",
]

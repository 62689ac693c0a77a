"""The batched DReCon environment: reference character, reference ragdoll, simulated ragdoll."""

from physanim_jax.env.config import EnvConfig
from physanim_jax.env.drecon import DReConEnv, EnvState
from physanim_jax.env.rewards import RewardConfig
from physanim_jax.env.wrappers import AutoReset, Batched

__all__ = ["AutoReset", "Batched", "DReConEnv", "EnvConfig", "EnvState", "RewardConfig"]

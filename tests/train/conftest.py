"""Shared settings for the training tests: a tiny PPO run of the real DReCon task on the C
backend (compiles in seconds), and the environment a subprocess needs to reuse the cache."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import pytest

from physanim_jax.env import EnvConfig
from physanim_jax.train.config import ExperimentConfig, PPOConfig, TrainConfig

ROOT = Path(__file__).resolve().parents[2]

TINY_PPO = PPOConfig(num_envs=16, unroll_length=8, num_minibatches=2, policy_hidden=(32, 32), value_hidden=(32, 32))


def tiny_config(iterations: int = 4, **experiment) -> TrainConfig:
    """The bundled CMU walk, C physics, 16 envs x 8 steps per iteration."""
    exp = ExperimentConfig(
        total_env_steps=iterations * TINY_PPO.batch_size, checkpoint_every=2, progress=False, tensorboard=False, plot=False, **experiment
    )
    return TrainConfig(env=EnvConfig(physics="mujoco", physics_threads=2), ppo=TINY_PPO, experiment=exp)


def subprocess_env(**extra: str) -> dict[str, str]:
    """The test process's environment plus JAX's persistent cache settings, so a child process
    reuses what this machine already compiled."""
    env = dict(os.environ)
    env["JAX_COMPILATION_CACHE_DIR"] = str(jax.config.jax_compilation_cache_dir)
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "tests" / "train"), env.get("PYTHONPATH", "")])
    env.update(extra)
    return env


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT

"""Tiny real training runs shared by the training, export and playback tests: the bundled CMU
walk on the C physics backend, 16 environments x 8 steps per iteration, 32-unit networks. The
walk alone (`rig.mirror` off): what these tests check is per clip, and evaluation and export cost
per clip; the motion-matching run (tests/kinematic/test_controller_runs.py) trains on mirrors."""

from __future__ import annotations

import os
from pathlib import Path

import jax

from physanim_jax.env import EnvConfig
from physanim_jax.env.config import PerturbationConfig
from physanim_jax.train.config import ExperimentConfig, PPOConfig, RigSource, TrainConfig

ROOT = Path(__file__).resolve().parents[1]

TINY_PPO = PPOConfig(num_envs=16, unroll_length=8, num_minibatches=2, policy_hidden=(32, 32), value_hidden=(32, 32))


def tiny_config(iterations: int = 4, checkpoint_every: int = 2, **experiment) -> TrainConfig:
    """`iterations` PPO iterations of TINY_PPO on the bundled character, quiet, no plot."""
    exp = ExperimentConfig(
        total_env_steps=iterations * TINY_PPO.batch_size,
        checkpoint_every=checkpoint_every,
        progress=False,
        tensorboard=experiment.pop("tensorboard", False),
        plot=False,
        # The checkpoint evaluation is tested on the shared run (tests/conftest.py); elsewhere it
        # would only add compilations.
        eval_starts=experiment.pop("eval_starts", 0),
        eval_horizon_seconds=experiment.pop("eval_horizon_seconds", 0.5),
        **experiment,
    )
    # Unperturbed (`env.perturbation` off): the tests that read these runs' policies were measured
    # on unperturbed training (the engine runtime's 1e-4 parity with play among them); the
    # perturbed env's resume is tested on its own (test_checkpoints.py).
    env = EnvConfig(physics="mujoco", physics_threads=2, perturbation=PerturbationConfig(enabled=False))
    return TrainConfig(rig=RigSource(mirror=False), env=env, ppo=TINY_PPO, experiment=exp)


def tiny_overrides(iterations: int = 2, **experiment) -> list[str]:
    """Hydra overrides for TINY_PPO on the C backend, `iterations` iterations, quiet; extra
    experiment.* keys as given (with the same defaults as `tiny_config`, they make the same
    config, so a run can resume a `tiny_config` run)."""
    ppo = [
        "ppo=small",
        f"ppo.num_envs={TINY_PPO.num_envs}",
        f"ppo.unroll_length={TINY_PPO.unroll_length}",
        f"ppo.num_minibatches={TINY_PPO.num_minibatches}",
        f"ppo.policy_hidden=[{','.join(map(str, TINY_PPO.policy_hidden))}]",
        f"ppo.value_hidden=[{','.join(map(str, TINY_PPO.value_hidden))}]",
    ]
    experiment = {"total_env_steps": iterations * TINY_PPO.batch_size, "progress": "false", "tensorboard": "false"} | experiment
    return [*ppo, "rig.mirror=false", "env.physics=mujoco", "env.perturbation.enabled=false", *(f"experiment.{k}={v}" for k, v in experiment.items())]


def subprocess_env(**extra: str) -> dict[str, str]:
    """This process's environment plus JAX's persistent cache settings, so a child process
    reuses what this machine already compiled."""
    env = dict(os.environ)
    env["JAX_COMPILATION_CACHE_DIR"] = str(jax.config.jax_compilation_cache_dir)
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "tests"), str(ROOT / "tests" / "train"), env.get("PYTHONPATH", "")])
    env.update(extra)
    return env

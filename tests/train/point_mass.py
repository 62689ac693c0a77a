"""A small continuous-control task with the DReCon env's interface, for testing PPO itself.

A point on a plane steers towards a random target: obs = (position, target), action = velocity
(clipped to [-1, 1]), reward = 1 - distance. Leaving the arena is a failure (termination); the
time limit is a truncation. Learning is fast and unmistakable, unlike the ragdoll, whose first
gains need millions of steps."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from physanim_jax.env.base import State

ARENA = 2.0
DT = 0.1


class PointState(State):
    pos: jax.Array
    target: jax.Array
    step: jax.Array


class PointMass:
    observation_size = 4
    action_size = 2

    def __init__(self, episode_steps: int = 20):
        self.episode_steps = episode_steps

    def reset(self, key):
        key, k1, k2 = jax.random.split(key, 3)
        pos = jax.random.uniform(k1, (2,), minval=-1.0, maxval=1.0)
        target = jax.random.uniform(k2, (2,), minval=-1.0, maxval=1.0)
        zero = jnp.zeros((), jnp.float32)
        obs = jnp.concatenate([pos, target])
        return PointState(obs=obs, reward=zero, terminated=zero, truncated=zero, rng=key, metrics={"reward/distance": zero}, pos=pos, target=target, step=jnp.zeros((), jnp.int32))

    def step(self, state, action):
        pos = state.pos + DT * 3.0 * jnp.clip(action, -1.0, 1.0)
        dist = jnp.linalg.norm(pos - state.target)
        step = state.step + 1
        failed = jnp.any(jnp.abs(pos) > ARENA)
        cut = (step >= self.episode_steps) & ~failed
        return state.replace(
            pos=pos,
            obs=jnp.concatenate([pos, state.target]),
            reward=(1.0 - dist).astype(jnp.float32),
            terminated=failed.astype(jnp.float32),
            truncated=cut.astype(jnp.float32),
            step=step,
            metrics={"reward/distance": dist},
        )

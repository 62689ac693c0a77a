"""Policy evaluation: every environment plays one episode from a fresh reset, no auto-reset.

Used by the learning test and the learning-curve benchmark to compare a trained policy with the
initial or the zero-action policy on the same starts (same key)."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from physanim_jax.env.wrappers import Batched


def make_evaluator(env, num_envs: int, max_steps: int) -> Callable:
    """`evaluate(act, key) -> metrics`: `act(obs [B, N_obs], key) -> actions [B, N_act]` runs
    `num_envs` first episodes (at most `max_steps` control steps each); metrics are means over
    environments: episode/return, episode/length, reward/per_step (return / length), and the
    fraction of episodes that ended in a failure (termination/rate). Jit-compiled per `act`."""
    batched = Batched(env)

    def evaluate(act, key):
        k_reset, k_act = jax.random.split(key)
        state = batched.reset(k_reset, num_envs)
        zeros = jnp.zeros(num_envs, jnp.float32)

        def one_step(carry, k):
            state, ret, length, alive, failed = carry
            state = batched.step(state, act(state.obs, k))
            ret = ret + alive * state.reward
            length = length + alive
            failed = failed + alive * state.done * (1.0 - state.truncated)
            alive = alive * (1.0 - state.done)
            return (state, ret, length, alive, failed), None

        carry = (state, zeros, zeros, jnp.ones(num_envs, jnp.float32), zeros)
        (_, ret, length, _, failed), _ = jax.lax.scan(one_step, carry, jax.random.split(k_act, max_steps))
        return {
            "episode/return": jnp.mean(ret),
            "episode/length": jnp.mean(length),
            "reward/per_step": jnp.mean(ret / jnp.maximum(length, 1.0)),
            "termination/rate": jnp.mean(failed),
        }

    return jax.jit(evaluate, static_argnums=0)


def zero_action(action_size: int) -> Callable:
    """The policy that always outputs 0 (the motors' rest behaviour: mid-range targets for
    "absolute", the reference pose for "residual")."""
    return lambda obs, key: jnp.zeros(obs.shape[:-1] + (action_size,), jnp.float32)

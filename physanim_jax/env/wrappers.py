"""Training wrappers around an unbatched `base.Env`.

The stack is fixed: `AutoReset(env)`, then `Batched` (vmap) on the outside.
"""

from __future__ import annotations

import jax
from jax.sharding import Mesh, PartitionSpec

from physanim_jax.batching import where_due


class AutoReset:
    """Restarts finished episodes inside `step`, from a fresh `reset` (a new random clip and
    frame), never from one cached state. The finished step's reward, terminated, truncated and
    metrics are kept, so the learner sees the episode end; everything else is the new episode's.
    `step(state, action, start_weights)`: the fresh episodes start where `env.reset(key,
    start_weights)` draws them (the failure-weighted starts, `env.starts`); without it, a plain
    `env.reset(key)`.

    Under `vmap` only the rows that ended run the reset (`batching.where_due`), at most
    `reset_share` of the batch at the cost of those rows alone; when more end in one step, every
    row runs it and the ended ones take it. 1: every row resets every step, as a plain `vmap`
    would. The values are the same either way. Default: the env's own `reset_share` (a reset
    that only reads tables costs less than gathering the rows), else 1/8.
    """

    def __init__(self, env, reset_share: float | None = None):
        self.env = env
        self.reset_share = getattr(env, "reset_share", 1 / 8) if reset_share is None else reset_share

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, key: jax.Array):
        return self.env.reset(key)

    def step(self, state, action: jax.Array, start_weights=None):
        return self.step_and_ended(state, action, start_weights)[0]

    def step_and_ended(self, state, action: jax.Array, start_weights=None):
        """(`step`'s state, the stepped state before any restart): the second keeps an ended
        episode's last observation (Gymnasium's `final_obs`)."""
        ended = self.env.step(state, action)
        key, sub = jax.random.split(ended.rng)
        args = (sub,) if start_weights is None else (sub, start_weights)
        fresh = where_due(ended.done > 0, self.env.reset, args, ended, self.reset_share)
        return fresh.replace(reward=ended.reward, terminated=ended.terminated, truncated=ended.truncated, metrics=ended.metrics, rng=key), ended


class Batched:
    """A batch of environments: `reset(key, num_envs)` and `step(states, actions)` over [B, ...];
    `step(states, actions, start_weights)` passes the same start weights to every environment.

    mesh: run reset and step per device under `shard_map` over its "data" axis, each device on
    its own environments (the start weights replicated); per environment the values are the
    unsharded batch's. What a host-callback physics needs (`Physics.on_host`): left to `jit`,
    the callback would gather the whole batch onto one device of one process."""

    def __init__(self, env, mesh: Mesh | None = None):
        self.env = env
        reset, step, weighted = jax.vmap(env.reset), jax.vmap(env.step), jax.vmap(env.step, in_axes=(0, 0, None))
        if mesh is not None:
            data, same = PartitionSpec("data"), PartitionSpec()
            shard = lambda f, specs: jax.shard_map(f, mesh=mesh, in_specs=specs, out_specs=data, check_vma=False)
            reset, step, weighted = shard(reset, (data,)), shard(step, (data, data)), shard(weighted, (data, data, same))
        self._reset, self._step, self._weighted = reset, step, weighted

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, key: jax.Array, num_envs: int):
        return self._reset(jax.random.split(key, num_envs))

    def step(self, states, actions: jax.Array, start_weights=None):
        if start_weights is None:
            return self._step(states, actions)
        return self._weighted(states, actions, start_weights)

"""The env contract every task implements and every consumer accepts (`AutoReset`, `Batched`,
`make_trainer`, evaluation, play): MuJoCo Playground's shape, pure and unbatched.

An episode ends in a failure (`terminated`: the value after it is zero) or is cut short
(`truncated`: a time limit or the clip's end; the value after it is bootstrapped), never both.
"""

from __future__ import annotations

from typing import Protocol

import jax
from flax import struct


class State(struct.PyTreeNode):
    """What every env's state holds. obs [N_obs]; reward, terminated and truncated as float32
    scalars (0 or 1, never both 1); rng: the key an auto-reset draws from; metrics: named
    float32 scalars, the same names at every step."""

    obs: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    rng: jax.Array
    metrics: dict

    @property
    def done(self) -> jax.Array:
        """1.0 where the episode ended, either way."""
        return self.terminated + self.truncated


class Env(Protocol):
    """`reset(key) -> State` and `step(state, action [N_act]) -> State`, pure and unbatched
    (batch with `jax.vmap` or `wrappers.Batched`), and the sizes a policy is built for."""

    @property
    def observation_size(self) -> int: ...

    @property
    def action_size(self) -> int: ...

    def reset(self, key: jax.Array) -> State: ...

    def step(self, state: State, action: jax.Array) -> State: ...

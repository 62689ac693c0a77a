"""The DReCon env as a MuJoCo Playground environment (`mujoco_playground.MjxEnv`): what
Playground's wrappers (`mujoco_playground.wrapper.wrap_for_brax_training`) and Brax's trainers
take, for users with a Playground pipeline.

`State.data` holds the whole `EnvState` (physics of either backend, the reference's clock, the
smoothed action, the step count), so Playground's auto-reset, which swaps `data` and `obs` for
the episode's first ones when it ends, restores all of it. Its default resets every env to the
state it first drew (`full_reset=False`); `full_reset=True` draws a new start (clip, frame) at
each end, as our own `AutoReset` does. `done` is a failure or a clip's end (Brax has no separate
truncation from the env: its `EpisodeWrapper` adds the time limit). Needs the `playground` extra.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
from ml_collections import config_dict
from mujoco_playground import MjxEnv, State

from physanim_jax.env.drecon import DReConEnv


class PlaygroundEnv(MjxEnv):
    """`env` behind Playground's `MjxEnv` interface (unbatched, as Playground's envs are)."""

    def __init__(self, env: DReConEnv):
        super().__init__(config_dict.create(ctrl_dt=env.control_dt, sim_dt=env.physics_dt))
        self.env = env

    def reset(self, rng: jax.Array) -> State:
        s = self.env.reset(rng)
        return State(data=s, obs=s.obs, reward=s.reward, done=s.done, metrics=dict(s.metrics), info={})

    def step(self, state: State, action: jax.Array) -> State:
        s = self.env.step(state.data, jnp.asarray(action, jnp.float32))
        return state.replace(data=s, obs=s.obs, reward=s.reward, done=s.done, metrics=dict(s.metrics))

    @property
    def xml_path(self) -> str:
        raise NotImplementedError(
            "the ragdoll is built in memory, not read from a file: its MJCF is `env.ragdoll.xml` (`physanim ragdoll RIG --out x.xml` writes one)"
        )

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self.env.ragdoll.model

    @functools.cached_property
    def mjx_model(self):
        from mujoco import mjx

        return mjx.put_model(self.env.ragdoll.model)

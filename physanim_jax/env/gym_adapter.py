"""The DReCon env for Gymnasium users: one environment (`GymnasiumEnv`, a `gymnasium.Env`) or a
batch of them (`GymnasiumVectorEnv`, a `gymnasium.vector.VectorEnv`), host-side NumPy over the
env's jitted `reset` and `step`.

Observations are float32 vectors (`DReConEnv.observation_layout` names their slices), actions
float32 in [-1, 1] (the env clips them there); `terminated` is a failure (head too far from the
reference, a diverged simulation), `truncated` the time limit or a clip's end. Seeds give the
same episodes: a seed is the JAX key the env's randomness comes from. Needs `gymnasium` (the
`gym` extra).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from physanim_jax.env.drecon import DReConEnv
from physanim_jax.env.wrappers import AutoReset


def _spaces(env: DReConEnv) -> tuple[spaces.Box, spaces.Box]:
    observation = spaces.Box(-np.inf, np.inf, (env.observation_size,), np.float32)
    return observation, spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)


def _info(state) -> dict[str, Any]:
    """The step's metrics (reward terms, termination and truncation flags) as NumPy."""
    return {k: np.asarray(v) for k, v in state.metrics.items()}


class GymnasiumEnv(gymnasium.Env):
    """One `DReConEnv` episode at a time. `reset(seed=s)` starts from the key `s` (a random
    clip and frame, as training's resets); without a seed the next key of the last one."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, env: DReConEnv):
        self.env = env
        self.observation_space, self.action_space = _spaces(env)
        self._reset = jax.jit(env.reset)
        self._step = jax.jit(env.step)
        self._key = None
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._key, key = _episode_key(self._key, self.np_random, seed)
        self._state = self._reset(key)
        return np.asarray(self._state.obs, np.float32), {}

    def step(self, action):
        self._state = self._step(self._state, jnp.asarray(action, jnp.float32))
        s = self._state
        return np.asarray(s.obs, np.float32), float(s.reward), bool(s.terminated), bool(s.truncated), _info(s)


def _episode_key(key, np_random, seed: int | None):
    """(the adapter's next key, this reset's key): a given seed restarts the sequence, as does a
    first reset (from Gymnasium's `np_random`); else the sequence goes on."""
    if seed is not None or key is None:
        key = jax.random.key(int(np_random.integers(2**31)) if seed is None else seed)
    return jax.random.split(key)


class GymnasiumVectorEnv(gymnasium.vector.VectorEnv):
    """`num_envs` `DReConEnv`s stepped together under one jitted `vmap`. An environment whose
    episode ends restarts in the same step (Gymnasium's `AutoresetMode.SAME_STEP`): its row of
    the returned observations is the new episode's first, and `info["final_obs"]` (where
    `info["_final_obs"]`) holds the ended one's last."""

    metadata: ClassVar[dict] = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, env: DReConEnv, num_envs: int):
        self.env = env
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(env)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, num_envs)
        self._reset = jax.jit(lambda key: jax.vmap(env.reset)(jax.random.split(key, num_envs)))
        # The package's own auto-reset (only the rows that ended reset), keeping the ended states.
        self._step = jax.jit(jax.vmap(AutoReset(env).step_and_ended))
        self._key = None
        self._states = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._key, key = _episode_key(self._key, self.np_random, seed)
        self._states = self._reset(key)
        return np.asarray(self._states.obs, np.float32), {}

    def step(self, actions):
        self._states, ended = self._step(self._states, jnp.asarray(actions, jnp.float32))
        done = np.asarray(ended.done) > 0
        info = _info(ended) | {"final_obs": np.asarray(ended.obs, np.float32), "_final_obs": done}
        obs = np.asarray(self._states.obs, np.float32)
        return obs, np.asarray(ended.reward, np.float32), np.asarray(ended.terminated) > 0, np.asarray(ended.truncated) > 0, info

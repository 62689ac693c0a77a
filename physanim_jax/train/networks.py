"""The policy and value networks: flax MLPs, a Gaussian policy with a learned state-independent
log standard deviation (as ML-Agents and PureJaxRL), and the observation normaliser in front.

Actions are unbounded samples; the environment clips them to [-1, 1] (`motors.smooth`), and the
deterministic (exported) action is the mean clipped to [-1, 1].
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from physanim_jax.train import normalizer
from physanim_jax.train.activations import ACTIVATIONS
from physanim_jax.train.config import PPOConfig

ACTIVATION_FNS: dict[str, Callable[[jax.Array], jax.Array]] = {name: a.fn for name, a in ACTIVATIONS.items()}
"""The JAX function of each activation, read from `activations.ACTIVATIONS` (kept for its callers)."""


class MLP(nn.Module):
    """Dense layers with `activation` between them; the last layer is linear."""

    hidden: Sequence[int]
    out: int
    activation: str = "elu"
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = ACTIVATIONS[self.activation].fn
        for i, h in enumerate(self.hidden):
            x = act(nn.Dense(h, kernel_init=nn.initializers.orthogonal(np.sqrt(2.0)), name=f"hidden_{i}")(x))
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.out_scale), name="out")(x)


class PolicyParams(NamedTuple):
    mlp: Any
    log_std: jax.Array


class Params(NamedTuple):
    """Everything learned: the policy's MLP and log std [N_act], and the value MLP."""

    policy: PolicyParams
    value: Any


class Networks(NamedTuple):
    """The networks' pure functions. Observations come in raw; each function normalises them.

    init(key) -> Params
    policy(params, norm, obs [..., N_obs]) -> (mean [..., N_act], log_std [N_act])
    value(params, norm, obs [..., N_obs]) -> [...]
    """

    init: Callable[[jax.Array], Params]
    policy: Callable[[Params, normalizer.NormalizerState, jax.Array], tuple[jax.Array, jax.Array]]
    value: Callable[[Params, normalizer.NormalizerState, jax.Array], jax.Array]
    observation_size: int
    action_size: int


def make_networks(observation_size: int, action_size: int, config: PPOConfig) -> Networks:
    """Policy and value MLPs of `config`'s sizes for this task."""
    # A small last policy layer starts the policy near a zero mean (Andrychowicz et al. 2021).
    policy_mlp = MLP(tuple(config.policy_hidden), action_size, config.activation, out_scale=0.01)
    value_mlp = MLP(tuple(config.value_hidden), 1, config.activation, out_scale=1.0)
    clip = config.observation_clip
    use_norm = config.normalize_observations

    def prepare(norm, obs):
        return normalizer.normalize(norm, obs, clip) if use_norm else obs

    def init(key):
        kp, kv = jax.random.split(key)
        dummy = jnp.zeros((1, observation_size), jnp.float32)
        log_std = jnp.full(action_size, config.init_log_std, jnp.float32)
        return Params(PolicyParams(policy_mlp.init(kp, dummy), log_std), value_mlp.init(kv, dummy))

    def policy(params, norm, obs):
        return policy_mlp.apply(params.policy.mlp, prepare(norm, obs)), params.policy.log_std

    def value(params, norm, obs):
        return value_mlp.apply(params.value, prepare(norm, obs))[..., 0]

    return Networks(init, policy, value, observation_size, action_size)


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
    """log N(action; mean, exp(log_std)^2), summed over the last axis."""
    z = (action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * jnp.square(z) - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    """Entropy of the diagonal Gaussian (the same for every state)."""
    return jnp.sum(log_std + 0.5 * jnp.log(2.0 * jnp.pi * jnp.e), axis=-1)


def make_policy(networks: Networks, params: Params, norm: normalizer.NormalizerState, deterministic: bool = False):
    """`act(obs [..., N_obs], key) -> action [..., N_act]`: a sample, or the clipped mean."""

    def act(obs, key):
        mean, log_std = networks.policy(params, norm, obs)
        if deterministic:
            return jnp.clip(mean, -1.0, 1.0)
        return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)

    return act

"""GAE and the PPO loss: pure functions over `[T, B]` rollouts (time first, environments second)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from physanim_jax.train import networks as nets
from physanim_jax.train.config import PPOConfig


def compute_gae(
    rewards: jax.Array,
    values: jax.Array,
    bootstrap_value: jax.Array,
    terminations: jax.Array,
    truncations: jax.Array,
    gamma: float,
    gae_lambda: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimates and value targets.

    Args:
      rewards, values, terminations, truncations: [T, B]. values[t] = V(s_t); step t's reward,
        termination (a failure: no future) and truncation (cut short by a time limit or clip end)
        come with the transition s_t -> s_{t+1}.
      bootstrap_value: [B], V(s_T) of the state after the last step.

    Returns:
      (advantages [T, B], value targets [T, B]). A terminated step bootstraps with 0. A truncated
      step's next state is already the next episode's (auto-reset), so there is no value to
      bootstrap from: its advantage is 0 and its target is its own value (Brax's masking), and
      nothing flows across it.
    """
    next_values = jnp.concatenate([values[1:], bootstrap_value[None]], axis=0)
    alive = 1.0 - terminations
    keep = 1.0 - truncations
    deltas = (rewards + gamma * alive * next_values - values) * keep
    carry_on = gamma * gae_lambda * alive * keep

    def backward(acc, xs):
        delta, c = xs
        acc = delta + c * acc
        return acc, acc

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(bootstrap_value), (deltas, carry_on), reverse=True)
    return advantages, advantages + values


class Batch(NamedTuple):
    """Flattened transitions for one minibatch: obs [N, N_obs], action [N, N_act],
    log_prob [N] (under the behaviour policy), advantage [N], target [N] (value target)."""

    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    advantage: jax.Array
    target: jax.Array


def ppo_loss(params: nets.Params, norm, batch: Batch, networks: nets.Networks, config: PPOConfig) -> tuple[jax.Array, dict]:
    """Clipped surrogate + value_cost * value MSE - entropy_cost * entropy, and diagnostics.

    The entropy is the policy's per action dimension (the Gaussian's entropy / N_act), ML-Agents'
    convention, whose beta `entropy_cost` takes: summed over dimensions, the same beta would
    weigh 42 times more for a 42-DoF ragdoll and drive the policy's std up.
    """
    mean, log_std = networks.policy(params, norm, batch.obs)
    log_prob = nets.gaussian_log_prob(mean, log_std, batch.action)
    log_ratio = log_prob - batch.log_prob
    ratio = jnp.exp(log_ratio)
    adv = batch.advantage
    if config.normalize_advantages:
        adv = (adv - jnp.mean(adv)) / (jnp.std(adv) + 1e-8)
    eps = config.clip_epsilon
    policy_loss = -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - eps, 1.0 + eps) * adv))
    value = networks.value(params, norm, batch.obs)
    value_loss = 0.5 * jnp.mean(jnp.square(value - batch.target))
    entropy = jnp.mean(nets.gaussian_entropy(log_std)) / log_std.shape[-1]
    total = policy_loss + config.value_cost * value_loss - config.entropy_cost * entropy
    metrics = {
        "loss/total": total,
        "loss/policy": policy_loss,
        "loss/value": value_loss,
        "loss/entropy": entropy,
        # Schulman's low-variance KL estimator (as CleanRL logs it).
        "loss/approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "loss/clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > eps).astype(jnp.float32)),
    }
    return total, metrics

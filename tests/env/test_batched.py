"""Batched reset/step under jit, auto-reset, NaN handling and determinism, on real ragdolls."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.env import AutoReset, Batched


def zero_actions(env, steps, num_envs):
    return jnp.zeros((steps, num_envs, env.action_size), jnp.float32)


@pytest.mark.parametrize("num_envs", [1, 8, 64])
def test_cmu_batched_rollout_is_finite_and_tracks(cmu_env, cmu_rollout, num_envs):
    states = cmu_rollout(jax.random.key(0), zero_actions(cmu_env, 6, num_envs))
    assert states.obs.shape == (6, num_envs, cmu_env.observation_size)
    assert bool(jnp.all(jnp.isfinite(states.obs))) and bool(jnp.all(jnp.isfinite(states.reward)))
    # Holding the reference pose with the servos keeps the first steps close to the reference.
    assert float(states.reward[0].mean()) > 2.0
    # Step counters run 1..6, except where an episode ended (clip end, fall) and restarted at 0.
    steps, done = np.asarray(states.step), np.asarray(states.done)
    assert np.all((steps >= 1) | (done == 1.0)) and np.all(steps <= 6)


@pytest.mark.parametrize("num_envs", [1, 8, 64])
def test_deepmimic_batched_rollout_is_finite(deepmimic_env, deepmimic_rollout, num_envs):
    states = deepmimic_rollout(jax.random.key(1), zero_actions(deepmimic_env, 6, num_envs))
    assert states.obs.shape == (6, num_envs, deepmimic_env.observation_size)
    assert deepmimic_env.observation_size == 4 * deepmimic_env.action_size + 27 + 12 * 6  # drecon_pose
    assert bool(jnp.all(jnp.isfinite(states.obs)))
    assert float(states.reward[0].mean()) > 2.0


def test_same_seed_same_trajectory(cmu_env, cmu_rollout):
    actions = jax.random.uniform(jax.random.key(5), (6, 8, cmu_env.action_size), minval=-1.0, maxval=1.0)
    a = cmu_rollout(jax.random.key(2), actions)
    b = cmu_rollout(jax.random.key(2), actions)
    c = cmu_rollout(jax.random.key(3), actions)
    np.testing.assert_array_equal(np.asarray(a.physics.qpos), np.asarray(b.physics.qpos))
    np.testing.assert_array_equal(np.asarray(a.reward), np.asarray(b.reward))
    assert not np.array_equal(np.asarray(a.physics.qpos), np.asarray(c.physics.qpos))


def test_forced_divergence_ends_the_episode_as_a_failure_on_mjx(cmu_env):
    """A huge but finite velocity (1e9 rad/s) is no NaN: only MuJoCo's divergence criterion (|qacc|
    beyond 1e10 after the step) catches it, and the episode ends as a counted failure."""
    batched = Batched(AutoReset(cmu_env))
    states = batched.reset(jax.random.key(4), 8)
    states = jax.jit(batched.step)(states, jnp.zeros((8, cmu_env.action_size)))
    qvel = states.physics.qvel.at[5, 10].set(1e9)
    out = jax.jit(batched.step)(states.replace(physics=states.physics.replace(qvel=qvel)), jnp.zeros((8, cmu_env.action_size)))
    diverged = np.asarray(out.metrics["termination/diverged"])
    assert diverged.tolist() == [0.0] * 5 + [1.0] + [0.0] * 2
    assert float(out.done[5]) == 1.0 and float(out.truncated[5]) == 0.0 and float(out.reward[5]) == 0.0
    assert int(out.step[5]) == 0 and bool(jnp.all(jnp.isfinite(out.obs)))


def test_nonfinite_state_resets_that_env_only_and_is_counted(cmu_env):
    batched = Batched(AutoReset(cmu_env))
    states = batched.reset(jax.random.key(4), 8)
    states = jax.jit(batched.step)(states, jnp.zeros((8, cmu_env.action_size)))
    qvel = states.physics.qvel.at[2, 10].set(jnp.nan)
    out = jax.jit(batched.step)(states.replace(physics=states.physics.replace(qvel=qvel)), jnp.zeros((8, cmu_env.action_size)))
    nonfinite = np.asarray(out.metrics["termination/diverged"])
    assert nonfinite[2] == 1.0 and nonfinite.sum() == 1.0
    assert float(out.done[2]) == 1.0 and float(out.reward[2]) == 0.0
    assert int(out.step[2]) == 0  # restarted from a fresh reference state
    assert bool(jnp.all(jnp.isfinite(out.physics.qpos))) and bool(jnp.all(jnp.isfinite(out.obs)))
    others = np.delete(np.arange(8), 2)
    assert np.all(np.asarray(out.step)[others] == 2) and np.all(np.asarray(out.done)[others] == 0.0)

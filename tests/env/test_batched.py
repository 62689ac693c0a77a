"""Batched reset/step under jit, auto-reset, NaN handling and determinism, on real ragdolls.

The CMU env runs on MJX here (the C engine's counterparts are in test_backends.py): every MJX
test shares one compiled reset and one compiled rollout of 8 envs x 6 steps, as each MJX
program costs 30-180 s of compilation on 2 cores."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.env import AutoReset, Batched

B, T = 8, 6


def zero_actions(env, steps=T, num_envs=B):
    return jnp.zeros((steps, num_envs, env.action_size), jnp.float32)


class MJX(NamedTuple):
    reset: object  # key -> states [B, ...]
    rollout: object  # (states, actions [T, B, A]) -> states [T, B, ...]


@pytest.fixture(scope="module")
def mjx(cmu_env, rollout_from):
    reset = jax.jit(Batched(AutoReset(cmu_env)).reset, static_argnums=1)
    return MJX(lambda key: reset(key, B), rollout_from(cmu_env))


def run(mjx, key, actions):
    return mjx.rollout(mjx.reset(key), actions)


def test_cmu_batched_rollout_is_finite_and_tracks(cmu_env, mjx):
    states = run(mjx, jax.random.key(0), zero_actions(cmu_env))
    assert states.obs.shape == (T, B, cmu_env.observation_size)
    assert bool(jnp.all(jnp.isfinite(states.obs))) and bool(jnp.all(jnp.isfinite(states.reward)))
    # Holding the reference pose with the servos keeps the first steps close to the reference.
    assert float(states.reward[0].mean()) > 2.0
    # Step counters run 1..6, except where an episode ended (clip end, fall) and restarted at 0.
    steps, done = np.asarray(states.step), np.asarray(states.done)
    assert np.all((steps >= 1) | (done == 1.0)) and np.all(steps <= T)


def test_deepmimic_batched_rollout_is_finite(deepmimic_env, deepmimic_rollout):
    states = deepmimic_rollout(jax.random.key(1), zero_actions(deepmimic_env))
    assert states.obs.shape == (T, B, deepmimic_env.observation_size)
    assert deepmimic_env.observation_size == 4 * deepmimic_env.action_size + 27 + 12 * 6  # drecon_pose
    assert bool(jnp.all(jnp.isfinite(states.obs)))
    assert float(states.reward[0].mean()) > 2.0


def test_same_seed_same_trajectory(cmu_env, mjx):
    actions = jax.random.uniform(jax.random.key(5), (T, B, cmu_env.action_size), minval=-1.0, maxval=1.0)
    a = run(mjx, jax.random.key(2), actions)
    b = run(mjx, jax.random.key(2), actions)
    c = run(mjx, jax.random.key(3), actions)
    np.testing.assert_array_equal(np.asarray(a.physics.qpos), np.asarray(b.physics.qpos))
    np.testing.assert_array_equal(np.asarray(a.reward), np.asarray(b.reward))
    assert not np.array_equal(np.asarray(a.physics.qpos), np.asarray(c.physics.qpos))


@pytest.fixture(scope="module")
def after_one_step(cmu_env, mjx):
    """The 8 MJX envs after one step from their resets (key 4)."""
    return jax.tree.map(lambda x: x[0], run(mjx, jax.random.key(4), zero_actions(cmu_env)))


def test_forced_divergence_ends_the_episode_as_a_failure_on_mjx(cmu_env, mjx, after_one_step):
    """A huge but finite velocity (1e9 rad/s) is no NaN: only MuJoCo's divergence criterion (|qacc|
    beyond 1e10 after the step) catches it, and the episode ends as a counted failure."""
    states = after_one_step
    qvel = states.physics.qvel.at[5, 10].set(1e9)
    out = jax.tree.map(lambda x: x[0], mjx.rollout(states.replace(physics=states.physics.replace(qvel=qvel)), zero_actions(cmu_env)))
    diverged = np.asarray(out.metrics["termination/diverged"])
    assert diverged.tolist() == [0.0] * 5 + [1.0] + [0.0] * 2
    assert float(out.done[5]) == 1.0 and float(out.truncated[5]) == 0.0 and float(out.reward[5]) == 0.0
    assert int(out.step[5]) == 0 and bool(jnp.all(jnp.isfinite(out.obs)))


def test_nonfinite_state_resets_that_env_only_and_is_counted(cmu_env, mjx, after_one_step):
    states = after_one_step
    qvel = states.physics.qvel.at[2, 10].set(jnp.nan)
    out = jax.tree.map(lambda x: x[0], mjx.rollout(states.replace(physics=states.physics.replace(qvel=qvel)), zero_actions(cmu_env)))
    nonfinite = np.asarray(out.metrics["termination/diverged"])
    assert nonfinite[2] == 1.0 and nonfinite.sum() == 1.0
    assert float(out.done[2]) == 1.0 and float(out.reward[2]) == 0.0
    assert int(out.step[2]) == 0  # restarted from a fresh reference state
    assert bool(jnp.all(jnp.isfinite(out.physics.qpos))) and bool(jnp.all(jnp.isfinite(out.obs)))
    others = np.delete(np.arange(B), 2)
    assert np.all(np.asarray(out.step)[others] == 2) and np.all(np.asarray(out.done)[others] == 0.0)

"""Failure-weighted starts (`EnvConfig.failure_starts`): the sampler's weights follow recorded
failures, its draws land in the weighted bins, and the env starts episodes from them."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.env import DReConEnv, EnvConfig
from physanim_jax.env.config import FailureStartConfig, PerturbationConfig


@pytest.fixture(scope="module")
def env(cmu_character):
    config = EnvConfig(physics="mujoco", physics_threads=1, perturbation=PerturbationConfig(enabled=False), failure_starts=FailureStartConfig(enabled=True))
    return DReConEnv(*cmu_character, config)


def test_bins_cover_every_start_frame(env):
    sampler = env.start_sampler
    starts = int(env.library.num_frames[0]) - 1  # frames a reset may start on
    assert sampler.bin_frames == 30 and sampler.num_bins.tolist() == [-(-starts // 30)]
    np.testing.assert_allclose(float(jnp.sum(sampler.uniform)), 1.0, rtol=1e-6)
    # No failures yet: the weights are the uniform start's (frame uniform over the clip).
    np.testing.assert_allclose(np.asarray(sampler.weights(sampler.init())), np.asarray(sampler.uniform), rtol=1e-6)


def test_weights_follow_the_recorded_failures(env):
    sampler = env.start_sampler
    n = int(sampler.num_bins[0])
    hard = n // 2
    visits = jnp.arange(n * 200) % n  # every bin visited alike
    failed = (visits == hard) & ((jnp.arange(n * 200) // n) % 4 == 0)  # a quarter of the hard bin's steps fail
    stats = sampler.init()
    before = np.asarray(sampler.weights(stats))
    history = []
    for _ in range(3):
        stats = sampler.update(stats, visits, failed.astype(jnp.float32))
        history.append(np.asarray(sampler.weights(stats)))
    after = history[-1]
    u = sampler.config.uniform_share
    assert after[hard] > before[hard] and after[hard] == pytest.approx((1 - u) / (1 + sampler.config.lookback) + u * before[hard], rel=1e-5)
    assert after[hard - 1] > before[hard - 1]  # the lead-up to the hard bin (lookback)
    others = [k for k in range(n) if k not in (hard, hard - 1)]
    assert np.all(after[others] < before[others])
    np.testing.assert_allclose(after.sum(), 1.0, rtol=1e-6)
    # Once that bin stops failing, the smoothing lets its weight decay back toward uniform.
    for _ in range(60):
        stats = sampler.update(stats, visits, jnp.zeros_like(failed, jnp.float32))
    rates = np.asarray(sampler.failure_rates(stats))
    assert rates[hard] < 0.25 * 0.05 and rates[hard] > 0


def test_draws_and_resets_start_in_the_weighted_bin(env):
    sampler = env.start_sampler
    hard = 3
    weights = jnp.zeros(sampler.size).at[hard].set(1.0)
    draws = jax.vmap(sampler.draw, in_axes=(None, 0))(weights, jax.random.split(jax.random.key(0), 256))
    frames = np.asarray(draws.frame)
    assert np.all(np.asarray(draws.clip) == 0)
    assert frames.min() >= hard * 30 and frames.max() < (hard + 1) * 30 and len(set(frames.tolist())) > 20
    states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.random.split(jax.random.key(1), 8), weights)
    located = np.asarray(jax.vmap(env.start_bin)(states))
    assert located.tolist() == [hard] * 8
    # The simulated ragdoll starts on the reference's pose at that frame.
    np.testing.assert_allclose(np.asarray(states.physics.qpos), np.asarray(env.library.qpos[0, np.asarray(states.reference.frame)]), atol=1e-6)


def test_failure_starts_are_clip_playbacks_alone_unless_steered(cmu_character):
    """On by default for clip playback; a controller whose poses are no clip frames (a blend:
    here clip playback with its table lookup taken away, and motion matching) starts as its own
    reset says, unless `steered`: then its steps are binned by the frame it plays and its resets
    start in the weighted bin through its own `start`."""
    from physanim_jax.kinematic import make_clip_playback

    assert EnvConfig().failure_starts.enabled and EnvConfig(kinematic="motion_matching").failure_starts.enabled
    config = EnvConfig(physics="mujoco", physics_threads=1)
    assert DReConEnv(*cmu_character, config).start_sampler is not None
    blending = DReConEnv(*cmu_character, config, controller=lambda lib: make_clip_playback(lib)._replace(clip_frame=None))
    assert blending.start_sampler is None
    assert DReConEnv(*cmu_character, dataclasses.replace(config, kinematic="motion_matching")).start_sampler is None
    steered = dataclasses.replace(config, kinematic="motion_matching", failure_starts=FailureStartConfig(steered=True))
    matching = DReConEnv(*cmu_character, steered)
    sampler = matching.start_sampler
    assert sampler is not None and sampler.shape == DReConEnv(*cmu_character, config).start_sampler.shape
    hard = sampler.size - 2  # a bin of the mirrored clip
    weights = jnp.zeros(sampler.size).at[hard].set(1.0)
    states = jax.jit(jax.vmap(matching.reset, in_axes=(0, None)))(jax.random.split(jax.random.key(1), 8), weights)
    frames = np.asarray(states.reference.playback.frame)
    clip, k = divmod(hard, sampler.shape[1])
    assert np.all(np.asarray(states.reference.playback.clip) == clip)
    assert np.all(frames // sampler.bin_frames == k) and len(set(frames.tolist())) > 1
    assert np.asarray(jax.vmap(matching.start_bin)(states)).tolist() == [hard] * 8
    with pytest.raises(ValueError, match="uniform_share"):
        FailureStartConfig(uniform_share=1.5)

"""The Gymnasium adapters (`env.gym_adapter`): the single env passes Gymnasium's own checker; the
vector env steps a batch, restarts ended episodes in the same step and is seeded."""

import numpy as np
import pytest

from physanim_jax.env.gym_adapter import GymnasiumEnv, GymnasiumVectorEnv


# Observations are unbounded (positions, velocities): the checker's note that -inf/inf bounds are "probably" wrong does not apply.
@pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value is:UserWarning")
def test_the_single_env_passes_gymnasiums_checker(cmu_c_env):
    from gymnasium.utils.env_checker import check_env

    env = GymnasiumEnv(cmu_c_env)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert obs.shape == (cmu_c_env.observation_size,) and obs.dtype == np.float32
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, again)
    _, reward, terminated, truncated, info = env.step(np.zeros(cmu_c_env.action_size, np.float32))
    assert np.isfinite(reward) and isinstance(terminated, bool) and isinstance(truncated, bool) and "reward/pos" in info


def test_the_vector_env_restarts_ended_episodes_in_the_same_step(cmu_c_env):
    """Zero actions: the ragdolls fall within a second or two; every ended row comes back as a
    fresh episode (its first observation, not the ended one's, which is in final_obs)."""
    env = GymnasiumVectorEnv(cmu_c_env, num_envs=4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, cmu_c_env.observation_size)
    ended = 0
    for _ in range(60):
        obs, reward, terminated, truncated, info = env.step(np.zeros((4, cmu_c_env.action_size), np.float32))
        assert reward.shape == (4,) and np.isfinite(obs).all()
        done = terminated | truncated
        np.testing.assert_array_equal(info["_final_obs"], done)
        if done.any():
            assert not np.array_equal(obs[done], info["final_obs"][done])
        ended += int(done.sum())
    assert ended >= 4
    first, _ = env.reset(seed=0)
    np.testing.assert_array_equal(first, GymnasiumVectorEnv(cmu_c_env, num_envs=4).reset(seed=0)[0])


def test_actions_are_bounded_as_the_env_clips_them(cmu_c_env):
    single, vector = GymnasiumEnv(cmu_c_env).action_space, GymnasiumVectorEnv(cmu_c_env, 2).single_action_space
    for space in (single, vector):
        assert (space.low == -1).all() and (space.high == 1).all() and space.shape == (cmu_c_env.action_size,)

"""The MuJoCo Playground environment (`env.playground`): Playground's own training wrappers
(`wrap_for_brax_training`, what its Brax trainers take) batch it, end episodes at their length
and reset them to their first state."""

import jax
import jax.numpy as jnp
import numpy as np
from mujoco_playground import wrapper

from physanim_jax.env.playground import PlaygroundEnv


def test_playgrounds_wrappers_batch_end_and_reset_it(cmu_c_env):
    env = PlaygroundEnv(cmu_c_env)
    assert (env.observation_size, env.action_size) == (cmu_c_env.observation_size, cmu_c_env.action_size)
    assert env.dt == cmu_c_env.control_dt and env.n_substeps == cmu_c_env.config.substeps
    wrapped = wrapper.wrap_for_brax_training(env, episode_length=10)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 4))  # Brax's raw uint32 keys
    first = state.info["AutoResetWrapper_first_obs"]
    assert state.obs.shape == (4, cmu_c_env.observation_size)
    step = jax.jit(wrapped.step)
    zero = jnp.zeros((4, cmu_c_env.action_size))
    for _ in range(25):
        state = step(state, zero)
        assert np.isfinite(np.asarray(state.obs)).all() and "reward/pos" in state.metrics
        done = np.asarray(state.done) > 0
        np.testing.assert_array_equal(np.asarray(state.obs)[done], np.asarray(first)[done])  # back at its first state
    # Every env ended at least twice in 25 steps: a fall, or the 10-step episode length.
    assert np.all(np.asarray(state.info["AutoResetWrapper_done_count"]) >= 2)

"""Wrapper semantics with a stub env of the `base.Env` contract that ends its episodes on a
schedule (no physics)."""

import jax
import jax.numpy as jnp
import numpy as np
from physanim_jax.env import AutoReset, Batched
from physanim_jax.env.base import State


class _State(State):
    counter: jax.Array
    start: jax.Array


class _StubEnv:
    """Counts steps from a random start; fails every third step."""

    def reset(self, key):
        key, sub = jax.random.split(key)
        start = jax.random.randint(sub, (), 0, 1000)
        zero = jnp.zeros(())
        return _State(obs=zero, reward=zero, terminated=zero, truncated=zero, rng=key, metrics={"m": zero}, counter=jnp.zeros((), jnp.int32), start=start)

    def step(self, state, action):
        counter = state.counter + 1
        failed = (counter % 3 == 0).astype(jnp.float32)
        return state.replace(counter=counter, reward=action, terminated=failed, metrics={"m": counter.astype(jnp.float32)})


def test_auto_reset_restarts_from_fresh_states_and_keeps_the_final_step():
    env = Batched(AutoReset(_StubEnv()))
    state = env.reset(jax.random.key(0), 4)
    starts = [np.asarray(state.start)]
    step = jax.jit(env.step)
    for t in range(1, 7):
        state = step(state, jnp.full((4,), float(t)))
        if t % 3 == 0:
            assert np.all(np.asarray(state.done) == 1.0) and np.all(np.asarray(state.counter) == 0)
            assert np.all(np.asarray(state.metrics["m"]) == 3.0)  # the finished step's metrics
            assert np.all(np.asarray(state.reward) == t)
            starts.append(np.asarray(state.start))
        else:
            assert np.all(np.asarray(state.done) == 0.0) and np.all(np.asarray(state.counter) == t % 3)
    # Each restart draws a new random start: not one cached state.
    assert not np.array_equal(starts[0], starts[1]) and not np.array_equal(starts[1], starts[2])
    assert len(set(starts[1].tolist())) > 1

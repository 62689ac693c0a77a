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


class _StaggeredEnv(_StubEnv):
    """Fails when its counter reaches a length drawn per episode (2 to 6 steps), so rows end at different steps."""

    def step(self, state, action):
        counter = state.counter + 1
        failed = (counter >= 2 + state.start % 5).astype(jnp.float32)
        return state.replace(counter=counter, reward=action, terminated=failed, metrics={"m": counter.astype(jnp.float32)})


def test_auto_reset_of_the_rows_that_ended_alone_matches_resetting_every_row():
    n, steps = 64, 12
    gathered = AutoReset(_StaggeredEnv())
    every = AutoReset(_StaggeredEnv(), reset_share=1.0)  # the batch rule's fallback: every row resets, then a select
    runs = {}
    ended = []
    for name, wrapper in (("gathered", gathered), ("every", every)):
        env = Batched(wrapper)
        step = jax.jit(env.step)
        state = env.reset(jax.random.key(1), n)
        trace = []
        for t in range(steps):
            state = step(state, jnp.full((n,), float(t)))
            trace.append(jax.tree.map(np.asarray, (state.counter, state.start, state.done, state.metrics["m"], jax.random.key_data(state.rng))))
            if name == "every":
                ended.append(int(np.sum(np.asarray(state.done))))
        runs[name] = trace
    # Some steps end fewer rows than the gathered batch holds (8 of 64), some more (the fallback).
    assert min(ended) <= 8 < max(ended), ended
    for a, b in zip(runs["gathered"], runs["every"]):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)

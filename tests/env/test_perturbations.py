"""Training's perturbations (`EnvConfig.perturbation`): pushes change the trajectory from the
first push on and replay from the seed; an explicit push (evaluation, play) turns them off. That
both physics backends push any body and scale friction and masses alike is in test_backends.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.env import DReConEnv, EnvConfig
from physanim_jax.env.config import PerturbationConfig
from physanim_jax.env.perturbations import push_body_probabilities
from physanim_jax.kinematic.clips import PlaybackState

STEPS = 12
# Pushes of exactly 0.5 m/s, the first 0.1-0.2 s in: every episode is pushed within a few steps.
QUICK = PerturbationConfig(interval_seconds=(0.1, 0.2), velocity_change=(0.5, 0.5), friction_scale=(1.0, 1.0), mass_scale=(1.0, 1.0))


def make_env(character, perturbation):
    return DReConEnv(*character, EnvConfig(physics="mujoco", physics_threads=1, perturbation=perturbation))


@pytest.fixture(scope="module")
def envs(cmu_character):
    return {
        "quick": make_env(cmu_character, QUICK),
        "off": make_env(cmu_character, PerturbationConfig(enabled=False)),
        "default": make_env(cmu_character, PerturbationConfig()),
    }


STARTS = PlaybackState(clip=jnp.zeros(4, jnp.int32), frame=jnp.array([0, 60, 120, 180], jnp.int32), offset=jnp.zeros((4, 3), jnp.float32))


_COMPILED = {}


def rollout(env, seed, explicit_push=False):
    """[STEPS, 4] states from four clip frames under zero actions, no auto-reset."""
    if (id(env), explicit_push) not in _COMPILED:
        _COMPILED[id(env), explicit_push] = compile_rollout(env, explicit_push)
    return _COMPILED[id(env), explicit_push](jax.random.key(seed))


def compile_rollout(env, explicit_push):
    @jax.jit
    def run(key):
        state = jax.vmap(env.reset_from)(STARTS, jax.random.split(key, 4))
        push = jnp.zeros((4, 3), jnp.float32) if explicit_push else None
        step = jax.vmap(lambda s, a, p: env.step(s, a, p), in_axes=(0, 0, None if push is None else 0))

        def one(state, _):
            state = step(state, jnp.zeros((4, env.action_size)), push)
            return state, state

        return jax.lax.scan(one, state, None, length=STEPS)[1]

    return run


def test_a_push_changes_the_trajectory_from_its_first_step_on(envs):
    on, off = rollout(envs["quick"], 0), rollout(envs["off"], 0)
    count = np.asarray(on.perturbation.count)  # [T, E] pushes started so far
    assert np.all(count[-1] >= 1)
    first = np.argmax(count >= 1, axis=0)  # the step each episode's first push acts in
    assert np.all(first >= 2)  # 0.1 s at 30 Hz: no push in the first steps
    q_on, q_off = np.asarray(on.physics.qpos), np.asarray(off.physics.qpos)
    for e, t in enumerate(first):
        np.testing.assert_array_equal(q_on[:t, e], q_off[:t, e])  # identical until the push acts
        assert not np.array_equal(q_on[t, e], q_off[t, e])
        assert np.abs(q_on[-1, e] - q_off[-1, e]).max() > 1e-3
    # The push's impulse is the whole character's mass times 0.5 m/s, horizontal.
    env = envs["quick"]
    remaining, force = np.asarray(on.perturbation.remaining), np.asarray(on.perturbation.force)
    for e, t in enumerate(first):
        assert force[t, e, 2] == 0.0
        duration = (remaining[t, e] + 1) * env.control_dt
        np.testing.assert_allclose(np.linalg.norm(force[t, e]) * duration, env.perturbations.total_mass * 0.5, rtol=1e-5)
    assert np.asarray(on.metrics["episode/pushes"])[-1].tolist() == count[-1].tolist()


def test_perturbations_replay_from_the_seed(envs):
    env = envs["default"]  # pushes, friction and masses
    a, b, c = rollout(env, 1), rollout(env, 1), rollout(env, 2)
    for x, y in zip(jax.tree.leaves(a.physics), jax.tree.leaves(b.physics), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(a.perturbation.scales.mass), np.asarray(b.perturbation.scales.mass))
    assert not np.array_equal(np.asarray(a.perturbation.scales.mass), np.asarray(c.perturbation.scales.mass))
    scales = a.perturbation.scales
    assert np.all((np.asarray(scales.friction) >= 0.8) & (np.asarray(scales.friction) <= 1.2))
    assert np.all((np.asarray(scales.mass) >= 0.85) & (np.asarray(scales.mass) <= 1.15))


def test_an_explicit_push_turns_training_perturbations_off(envs):
    """Evaluation and play pass their own push (zero when unpushed): the nominal ragdoll, unpushed."""
    on, off = rollout(envs["default"], 0, explicit_push=True), rollout(envs["off"], 0, explicit_push=True)
    np.testing.assert_array_equal(np.asarray(on.physics.qpos), np.asarray(off.physics.qpos))
    assert np.all(np.asarray(on.perturbation.count) == 0)


def test_pushes_land_on_the_torso_mostly(cmu_character):
    ragdoll = cmu_character[0]
    p = push_body_probabilities(ragdoll, 0.6)
    torso = np.array([part in ("root", "spine") for part in ragdoll.topology.part])
    assert p.sum() == pytest.approx(1.0) and p[torso].sum() == pytest.approx(0.6 + 0.4 * ragdoll.body_masses[torso].sum() / ragdoll.body_masses.sum())
    light = int(np.argmin(ragdoll.body_masses))
    assert p[light] < 0.01


def test_after_a_push_the_head_may_stray_to_the_pushed_distance(envs):
    """A character knocked 0.5 m off its reference's path ends its episode, unless a push acted
    within the last `push_slack_seconds` (then only past `pushed_head_distance`, 1 m)."""
    env = envs["off"]
    state = env.reset_from(PlaybackState(jnp.int32(0), jnp.int32(60), jnp.zeros(3, jnp.float32)), jax.random.key(0))
    qpos, qvel = env.controller.pose(state.reference)
    knocked = state.replace(physics=env.physics.init(qpos.at[0].add(0.5), qvel))
    no_push = jnp.zeros(3, jnp.float32)
    step = jax.jit(env.step)
    assert int(knocked.since_push) == env.slack_steps == 60  # 2 s at 30 Hz: a fresh episode is not pushed
    assert float(step(knocked, jnp.zeros(env.action_size), no_push).terminated) == 1.0
    just_pushed = step(knocked.replace(since_push=jnp.int32(0)), jnp.zeros(env.action_size), no_push)
    assert float(just_pushed.terminated) == 0.0 and int(just_pushed.since_push) == 1
    pushing = step(knocked, jnp.zeros(env.action_size), jnp.array([50.0, 0.0, 0.0]))
    assert float(pushing.terminated) == 0.0 and int(pushing.since_push) == 0
    last = step(knocked.replace(since_push=jnp.int32(env.slack_steps - 1)), jnp.zeros(env.action_size), no_push)
    assert float(last.terminated) == 1.0  # the slack is over

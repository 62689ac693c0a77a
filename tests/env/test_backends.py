"""The C backend ("mujoco", through mujoco.batch inside jit) against MJX, and its env semantics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.env import AutoReset, Batched, DReConEnv, EnvConfig
from physanim_jax.env.physics import ModelScales, make_mjx_physics, make_mujoco_physics
from physanim_jax.kinematic.clips import playback_pose, playback_reset


@pytest.fixture(scope="module")
def c_env(cmu_character):
    return DReConEnv(*cmu_character, EnvConfig(physics="mujoco"))


def test_backends_step_the_same_model_to_the_same_state_pushed_and_scaled_alike(cmu_env):
    """From the same airborne states and PD targets, MJX (float32) and the C engine (float64)
    agree over three control steps (12 physics steps): one ragdoll nominal, one with a push on a
    hand and one on the chest, each with friction and masses scaled per simulation (MJX replaces
    the model's fields inside its step; the C engine sets per-simulation model fields and
    recomputes its constants). MJX steps one simulation at a time with the model's fields as
    arguments, so one program serves the three rows (vmapped it compiles far longer, and vmap
    changes no arithmetic); the C engine steps the three as one batch.

    In the air and with servos below their force limits the two solve the same equations and
    differ by rounding only (MJX and the state between calls are float32): measured 1.2e-7 on
    qpos, 3.6e-7 m on xpos and 3e-6 on cvel unpushed. The tolerances (1e-4, 1e-4, 1e-3) leave two
    orders of magnitude for other CPUs and XLA versions, while a wrong sign, frame or a missing
    substep (>= 1e-2) still fails. Contacts and saturated servos are where the engines differ by
    design (see test_builder.py's xfail)."""
    model, substeps = cmu_env.model, cmu_env.config.substeps
    qpos, _ = playback_pose(cmu_env.library, playback_reset(cmu_env.library, jax.random.key(11)))
    qpos = jnp.stack([qpos.at[2].add(0.5)] * 3)
    qvel = jnp.zeros((3, model.nv))
    ctrl = jnp.clip(qpos[:, cmu_env.qpos_adr] + jnp.array([[0.02], [0.0], [0.0]]), cmu_env.lower, cmu_env.upper)
    hand = int(np.argmin(cmu_env.ragdoll.body_masses))
    xfrc = jnp.zeros((3, model.nbody, 6)).at[1, cmu_env.ragdoll.body_ids[hand], 0].set(30.0).at[2, cmu_env.push_body, 1].set(200.0)
    mass = jnp.stack([jnp.ones(model.nbody), jnp.full(model.nbody, 0.85), jnp.linspace(0.9, 1.15, model.nbody)])
    scales = ModelScales(friction=jnp.array([1.0, 0.8, 1.2]), mass=mass)

    def roll(physics, scales, xfrc):
        step = jax.jit(jax.vmap(physics.step))
        state = jax.vmap(physics.init)(qpos, qvel)
        out = []
        for _ in range(3):
            state, kin = step(state, ctrl, xfrc, scales)
            out.append(kin)
        return out

    def roll_one_at_a_time(physics):
        step = jax.jit(physics.step)
        rows = []
        for e in range(3):
            state, kins = physics.init(qpos[e], qvel[e]), []
            for _ in range(3):
                state, kin = step(state, ctrl[e], xfrc[e], jax.tree.map(lambda x: x[e], scales))
                kins.append(kin)
            rows.append(kins)
        return [jax.tree.map(lambda *k: jnp.stack(k), *step_kins) for step_kins in zip(*rows)]

    c = make_mujoco_physics(model, substeps, nthread=1)
    c_kin = roll(c, scales, xfrc)
    for k_mjx, k_c in zip(roll_one_at_a_time(make_mjx_physics(model, substeps)), c_kin):
        np.testing.assert_allclose(np.asarray(k_mjx.qpos), np.asarray(k_c.qpos), atol=1e-4)
        np.testing.assert_allclose(np.asarray(k_mjx.xpos), np.asarray(k_c.xpos), atol=1e-4)
        np.testing.assert_allclose(np.asarray(k_mjx.subtree_com), np.asarray(k_c.subtree_com), atol=1e-4)
        np.testing.assert_allclose(np.asarray(k_mjx.cvel), np.asarray(k_c.cvel), atol=1e-3)
    # Falling: the root has really moved, so the comparison is not of two frozen states.
    assert float(c_kin[-1].qpos[0, 2]) < float(qpos[0, 2]) - 0.02
    # The nominal batch (no pushes, the model's own friction and masses) is what the scaled row 0
    # stepped, and the pushed, scaled rows differ from it.
    nominal = roll(c, None, None)[-1]
    np.testing.assert_allclose(np.asarray(nominal.qpos[0]), np.asarray(c_kin[-1].qpos[0]), atol=1e-6)
    for e in (1, 2):
        assert np.abs(np.asarray(c_kin[-1].qpos[e]) - np.asarray(nominal.qpos[e])).max() > 1e-3, e
    # The nominal call after scaled ones still simulates the nominal model (its own Batch).
    np.testing.assert_array_equal(np.asarray(roll(c, None, None)[-1].qpos), np.asarray(nominal.qpos))


def test_c_backend_kinematics_match_mjx(cmu_env):
    model = cmu_env.model
    controller = playback_reset(cmu_env.library, jax.random.key(12))
    qpos, qvel = playback_pose(cmu_env.library, controller)
    k_mjx = jax.jit(make_mjx_physics(model, 1).kinematics)(make_mjx_physics(model, 1).init(qpos, qvel))
    c = make_mujoco_physics(model, 1, nthread=1)
    k_c = jax.jit(c.kinematics)(c.init(qpos, qvel))
    for field in ("xpos", "xmat", "xipos", "cvel", "subtree_com"):
        np.testing.assert_allclose(np.asarray(getattr(k_mjx, field)), np.asarray(getattr(k_c, field)), atol=2e-5, err_msg=field)


def test_c_backend_batched_rollout_is_deterministic_and_resets(c_env, rollout_of):
    """Two runs of the same seed are identical, and so is a third that resets only the rows
    that ended (`reset_share` 1/8, `batching.where_due`; clip playback's own default resets every
    row, which costs it less): gathering the rows changes nothing but the cost."""
    actions = jax.random.uniform(jax.random.key(1), (40, 16, c_env.action_size), minval=-1.0, maxval=1.0)
    a = rollout_of(c_env)(jax.random.key(0), actions)
    b = rollout_of(c_env)(jax.random.key(0), actions)
    gathered = rollout_of(c_env, reset_share=1 / 8)(jax.random.key(0), actions)
    for other in (b, gathered):
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(other), strict=True):
            if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
                x, y = jax.random.key_data(x), jax.random.key_data(y)
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert bool(jnp.all(jnp.isfinite(a.obs)))
    # Random actions knock ragdolls over: episodes end and restart inside the scan, on some steps
    # fewer than the gathered reset holds (2 of 16 rows), so it is the gathered reset that ran.
    done = np.asarray(a.done)
    ended = done.sum(1)
    assert ((ended > 0) & (ended <= 2)).any(), ended
    t, e = np.nonzero(done[:-1])
    assert np.all(np.asarray(a.step)[t, e] == 0)
    # The next step is the new episode's first, unless that episode ended at once too (a reset
    # drawn at a clip's last frame).
    assert np.all((np.asarray(a.step)[t + 1, e] == 1) | (done[t + 1, e] == 1))


def test_c_backend_nonfinite_state_resets_that_env_only(c_env):
    batched = Batched(AutoReset(c_env))
    states = batched.reset(jax.random.key(4), 4)
    qvel = states.physics.qvel.at[1, 7].set(jnp.nan)
    out = jax.jit(batched.step)(states.replace(physics=states.physics._replace(qvel=qvel)), jnp.zeros((4, c_env.action_size)))
    flags = np.asarray(out.metrics["termination/diverged"])
    assert flags.tolist() == [0.0, 1.0, 0.0, 0.0]
    assert int(out.step[1]) == 0 and np.all(np.asarray(out.step)[[0, 2, 3]] == 1)
    assert bool(jnp.all(jnp.isfinite(out.physics.qvel)))


def test_c_backend_divergence_is_flagged_not_silently_reset(cmu_env):
    """MuJoCo's C engine would reset a diverged simulation to the rest pose and carry on; with its
    auto-reset off, the state stays bad and the engine's warning counters flag that simulation."""
    c = make_mujoco_physics(cmu_env.model, cmu_env.config.substeps, nthread=1)
    controller = playback_reset(cmu_env.library, jax.random.key(13))
    qpos, qvel = playback_pose(cmu_env.library, controller)
    ctrl = jnp.clip(qpos[cmu_env.qpos_adr], cmu_env.lower, cmu_env.upper)
    states = jax.vmap(c.init)(jnp.stack([qpos] * 3), jnp.stack([qvel, qvel.at[10].set(1e9), qvel]))
    new, kin = jax.jit(jax.vmap(c.step))(states, jnp.stack([ctrl] * 3))
    assert np.asarray(c.diverged(new)).tolist() == [False, True, False]
    # Not teleported back to the model's rest pose (qpos0): the root is not at the origin.
    assert not np.allclose(np.asarray(kin.qpos[1, :3]), cmu_env.model.qpos0[:3], atol=1e-3)
    assert np.all(np.isfinite(np.asarray(kin.qpos)[[0, 2]]))


def test_c_backend_forced_divergence_ends_the_episode_as_a_failure(c_env):
    batched = Batched(AutoReset(c_env))
    states = batched.reset(jax.random.key(4), 4)
    qvel = states.physics.qvel.at[2, 10].set(1e9)
    out = jax.jit(batched.step)(states.replace(physics=states.physics._replace(qvel=qvel)), jnp.zeros((4, c_env.action_size)))
    assert np.asarray(out.metrics["termination/diverged"]).tolist() == [0.0, 0.0, 1.0, 0.0]
    assert float(out.done[2]) == 1.0 and float(out.reward[2]) == 0.0 and int(out.step[2]) == 0
    assert bool(jnp.all(jnp.isfinite(out.physics.qvel))) and bool(jnp.all(jnp.isfinite(out.obs)))

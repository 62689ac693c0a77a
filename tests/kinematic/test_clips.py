"""Clip playback: library tables, RSI reset, looping with the root carried forward, clip end."""


import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from shared_data import DATA

from physanim_jax.geometry.quat import yaw as yaw_of
from physanim_jax.kinematic import make_clip_library, playback_done, playback_pose, playback_reset, playback_step
from physanim_jax.ragdoll import build_ragdoll, motion_to_qpos
from physanim_jax.rig import load, resample

DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def deepmimic():
    rig, motions = load(DATA / "deepmimic/humanoid3d.txt", [DATA / "deepmimic/motions/humanoid3d_walk.txt", DATA / "deepmimic/motions/humanoid3d_run.txt"])
    ragdoll = build_ragdoll(rig, motions)
    return ragdoll, motions, make_clip_library(ragdoll, motions, DT)


@pytest.fixture(scope="module")
def cmu():
    rig, motions = load(DATA / "bvh/cmu_131_01_walk.bvh")
    ragdoll = build_ragdoll(rig, motions)
    return ragdoll, motions, make_clip_library(ragdoll, motions, DT)


def test_library_holds_each_clip_at_the_control_rate(cmu):
    ragdoll, motions, lib = cmu
    expected = motion_to_qpos(ragdoll, resample(motions[0], 1.0 / DT))
    assert lib.qpos.shape == (1, len(expected), ragdoll.model.nq)
    np.testing.assert_allclose(np.asarray(lib.qpos[0]), expected, atol=1e-6)
    assert not bool(lib.cyclic[0])


def test_library_velocities_integrate_to_the_next_frame(deepmimic):
    ragdoll, _, lib = deepmimic
    q, v = np.asarray(lib.qpos[0], np.float64), np.asarray(lib.qvel[0], np.float64)
    for t in range(int(lib.num_frames[0]) - 1):
        nxt = q[t].copy()
        mujoco.mj_integratePos(ragdoll.model, nxt, v[t], DT)
        np.testing.assert_allclose(nxt, q[t + 1], atol=2e-5)


def test_reset_is_random_in_range_and_deterministic(deepmimic):
    _, _, lib = deepmimic
    keys = jax.random.split(jax.random.key(0), 64)
    reset = jax.jit(jax.vmap(lambda k: playback_reset(lib, k)))
    states = reset(keys)
    again = reset(keys)
    np.testing.assert_array_equal(states.frame, again.frame)
    np.testing.assert_array_equal(states.clip, again.clip)
    last_start = np.asarray(lib.num_frames)[np.asarray(states.clip)] - 2
    assert np.all((np.asarray(states.frame) >= 0) & (np.asarray(states.frame) <= last_start))
    assert len(np.unique(states.clip)) == 2 and len(np.unique(states.frame)) > 10


def test_cyclic_clip_loops_with_the_root_carried_forward(deepmimic):
    _, motions, lib = deepmimic
    assert bool(lib.cyclic[0]) and motions[0].cyclic
    state = playback_reset(lib, jax.random.key(1))._replace(clip=jnp.int32(0), frame=jnp.int32(0))
    step = jax.jit(lambda s: playback_step(lib, s))
    pose = jax.jit(lambda s: playback_pose(lib, s))
    n = int(lib.num_frames[0])
    roots, hinges = [], []
    for _ in range(3 * n):
        q, _ = pose(state)
        roots.append(np.asarray(q[:3]))
        hinges.append(np.asarray(q[7:]))
        state = step(state)
    roots, hinges = np.array(roots), np.array(hinges)
    steps = np.linalg.norm(np.diff(roots[:, :2], axis=0), axis=1)
    # Continuous across each wrap: no step is much larger than a typical one...
    assert steps.max() < 3.0 * np.median(steps) + 1e-3
    assert np.abs(np.diff(hinges, axis=0)).max() < 0.6
    # ...and the character keeps walking: three cycles go three times as far as one.
    one_cycle = np.linalg.norm(roots[n - 1, :2] - roots[0, :2])
    assert np.linalg.norm(roots[-1, :2] - roots[0, :2]) > 2.5 * one_cycle > 1.0
    assert not bool(playback_done(lib, state))


def test_a_loop_continues_where_the_clip_ended_whatever_its_start(deepmimic):
    """The wrapped frame 0 puts the root exactly where the last frame had it, for clips that
    start away from the origin and off heading 0 (walker_walk_forward starts at yaw 0.15)."""
    ragdoll = deepmimic[0]
    _, motions = load(
        DATA / "deepmimic/humanoid3d.txt",
        [DATA / "deepmimic/motions/walker_walk_forward.txt", DATA / "deepmimic/motions/walker_turn_left0.txt"],
    )
    lib = make_clip_library(ragdoll, motions, DT)
    for c in range(len(motions)):
        assert bool(lib.cyclic[c])
        last = int(lib.num_frames[c]) - 1
        start = playback_reset(lib, jax.random.key(0))._replace(clip=jnp.int32(c), frame=jnp.int32(last - 1))
        wrapped = playback_step(lib, start)
        assert int(wrapped.frame) == 0
        q, _ = playback_pose(lib, wrapped)
        expected = np.asarray(lib.qpos[c, last])
        np.testing.assert_allclose(np.asarray(q[:3]), expected[:3], atol=1e-5)
        heading = np.abs(np.sum(np.asarray(q[3:7]) * expected[3:7]))
        assert np.isclose(yaw_of(np.asarray(q[3:7])), yaw_of(expected[3:7]), atol=1e-5), c
        assert heading > 0.98  # the same heading; tilt may differ (mocap loops do not close)


def test_non_cyclic_clip_ends_and_holds_its_last_frame(cmu):
    _, _, lib = cmu
    n = int(lib.num_frames[0])
    state = playback_reset(lib, jax.random.key(0))._replace(frame=jnp.int32(n - 3))
    assert not bool(playback_done(lib, state))
    for _ in range(5):
        state = playback_step(lib, state)
    assert int(state.frame) == n - 1 and bool(playback_done(lib, state))
    np.testing.assert_array_equal(np.asarray(state.offset), 0.0)


def test_offset_moves_and_turns_the_root_only(deepmimic):
    _, _, lib = deepmimic
    state = playback_reset(lib, jax.random.key(3))
    q0, v0 = playback_pose(lib, state)
    q1, v1 = playback_pose(lib, state._replace(offset=jnp.array([1.0, -2.0, np.pi / 2], jnp.float32)))
    np.testing.assert_allclose(q1[:3], [1.0 - q0[1], -2.0 + q0[0], q0[2]], atol=1e-5)
    np.testing.assert_allclose(q1[7:], q0[7:])
    np.testing.assert_allclose(v1[:2], [-v0[1], v0[0]], atol=1e-5)
    np.testing.assert_allclose(v1[3:], v0[3:])
    assert abs(float(jnp.linalg.norm(q1[3:7])) - 1.0) < 1e-5


def test_grounding_puts_the_stance_soles_on_the_floor(deepmimic):
    from physanim_jax.kinematic.clips import GROUND_PERCENTILE, ground_offset, sole_heights

    ragdoll, motions, lib = deepmimic
    grounded = make_clip_library(ragdoll, motions, DT, ground=True)
    raw = np.asarray(lib.qpos[0], np.float64)
    shift = ground_offset(ragdoll, raw)
    assert shift > 0.005  # the walk's stance soles sink about a centimetre into the floor as imported
    np.testing.assert_allclose(np.asarray(grounded.qpos[0, :, 2]) - raw[:, 2], shift, atol=1e-6)
    soles = sole_heights(ragdoll, np.asarray(grounded.qpos[0], np.float64))
    assert abs(np.percentile(soles, GROUND_PERCENTILE)) < 1e-5
    np.testing.assert_array_equal(np.asarray(grounded.qpos[0, :, 3:]), np.asarray(lib.qpos[0, :, 3:]))  # only heights move

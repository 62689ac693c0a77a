"""Motion matching: the feature database, search, the joystick's springs, inertialization, batching."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shared_data import DATA

from physanim_jax.kinematic import PlaybackState, make_clip_library, playback_pose, playback_step
from physanim_jax.kinematic.joystick import Trajectory, command, predict, spring_velocity, trajectory_step
from physanim_jax.kinematic.motion_matching import (
    MIN_CLIP_SPEED,
    MatchingConfig,
    build_database,
    make_motion_matching,
    matching_pose,
    matching_reset,
    matching_start,
    matching_step,
    matching_translate,
    search,
)
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load

DT = 1.0 / 30.0
CLIPS = ("humanoid3d_walk", "humanoid3d_run", "walker_walk_forward", "walker_turn_left0", "walker_turn_right0")
TURN_LEFT, TURN_RIGHT = CLIPS.index("walker_turn_left0"), CLIPS.index("walker_turn_right0")


@pytest.fixture(scope="module")
def setup():
    rig, motions = load(DATA / "deepmimic/humanoid3d.txt", [DATA / f"deepmimic/motions/{c}.txt" for c in CLIPS])
    ragdoll = build_ragdoll(rig, motions)
    library = make_clip_library(ragdoll, motions, DT)
    return ragdoll, library, build_database(library, ragdoll)


def make_rollout(db, steps, envs, scripted=False):
    """A jitted `run(key[, cmd])` -> per step [steps, envs]: qpos, raw played qpos (no offsets),
    clip, whether the step left the playing clip's natural order (a transition; loop wraps
    excluded), the command's direction, frame. `scripted`: every env follows `cmd`, else the random joystick."""

    def one(state, cmd):
        nxt = matching_step(db, state, cmd)
        # Rate warping plays 0, 1 or 2 frames a step: any of those is the clip's natural order.
        once = playback_step(db.library, state.playback)
        natural = [state.playback, once, playback_step(db.library, once)]
        jumped = (nxt.playback.clip != state.playback.clip) | ~jnp.any(jnp.stack([nxt.playback.frame == n.frame for n in natural]))
        raw = playback_pose(db.library, nxt.playback)[0]
        return nxt, (matching_pose(db, nxt)[0], raw, nxt.playback.clip, jumped, nxt.command.direction, nxt.playback.frame)

    @jax.jit
    def run(key, cmd=None):
        states = jax.vmap(lambda k: matching_reset(db, k))(jax.random.split(key, envs))
        return jax.lax.scan(lambda s, _: jax.vmap(lambda s: one(s, cmd))(s), states, None, steps)[1]

    return lambda key, cmd=None: jax.tree.map(np.asarray, run(key, cmd) if scripted else run(key))


def test_database_holds_normalised_features_of_every_frame(setup):
    ragdoll, library, db = setup
    n = np.asarray(library.num_frames)
    assert db.features.shape == (len(CLIPS), n.max(), 27)
    assert len(db.feet) == 2 and all(ragdoll.topology.part[b] == "foot" for b in db.feet)
    assert db.horizons == (10, 20, 30) and db.search_every == 3
    # Every clip loops, so every frame but the repeated last one is a candidate.
    assert int(db.candidate.sum()) == int((n - 1).sum())
    valid = np.asarray(db.candidate)
    f = np.asarray(db.features)[valid]
    np.testing.assert_allclose(f.mean(0), 0.0, atol=1e-4)
    for name, a, b in db.groups:
        np.testing.assert_allclose(f[:, a:b].std(0).mean(), getattr(db.config, f"{name}_weight"), rtol=1e-3)


def test_query_equal_to_a_frame_returns_that_frame(setup):
    _, _, db = setup
    clips, frames = np.nonzero(np.asarray(db.candidate))
    other = (clips + 1) % len(CLIPS)  # playing another clip: nothing excluded near the target
    q = db.features[clips, frames]
    # At a command of the frame's own speed rate warping plays it at rate 1: its features as stored.
    speed = db.speed[clips, frames]
    found = jax.jit(jax.vmap(lambda q, c, v: search(db, q, c, jnp.int32(0), jnp.bool_(False), v)))(q, other, speed)
    np.testing.assert_array_equal(found[0], clips)
    np.testing.assert_array_equal(found[1], frames)
    assert bool(found[2].all())
    np.testing.assert_allclose(found[3], 1.0)
    # Staying on the playing frame wins when it matches as well as anything can.
    c, f, switched, _ = search(db, db.features[1, 5], jnp.int32(1), jnp.int32(5), jnp.bool_(False), db.speed[1, 5])
    assert (int(c), int(f), bool(switched)) == (1, 5, False)
    # Frames near the playing one are never candidates: the query of frame 7 from frame 5 jumps elsewhere.
    c, f, _, _ = search(db, db.features[1, 7], jnp.int32(1), jnp.int32(5), jnp.bool_(True), db.speed[1, 7])
    assert int(c) != 1 or abs(int(f) - 5) > db.exclude_window


def test_search_finds_the_nearest_frame_under_rate_warping(setup):
    """The search's costs (feature-major, `planar.sincos`) against the plain float64 distance to
    every frame's features with its trajectory warped to the query's speed (NumPy, frame-major)."""
    _, _, db = setup
    rng = np.random.default_rng(4)
    clips, frames = np.nonzero(np.asarray(db.candidate))
    pick = rng.choice(len(clips), 256)
    q = np.asarray(db.features)[clips[pick], frames[pick]] + rng.normal(0.0, 0.3, (256, db.features.shape[-1]))
    speed = rng.uniform(0.5, 4.0, 256)
    playing = (clips[pick] + 1) % len(CLIPS)  # at frame 0, forced to leave: staying never wins
    found = jax.jit(jax.vmap(lambda q, c, v: search(db, q, c, jnp.int32(0), jnp.bool_(True), v)))(
        jnp.asarray(q, jnp.float32), jnp.asarray(playing, jnp.int32), jnp.asarray(speed, jnp.float32)
    )
    f, traj, frame_speed = (np.asarray(a, np.float64) for a in (db.features, db.trajectory, db.speed))
    mean, scale, start = np.asarray(db.mean, np.float64), np.asarray(db.scale, np.float64), db.trajectory_start
    lo, hi = db.config.rate_range
    rate = np.where(frame_speed >= MIN_CLIP_SPEED, np.clip(speed[:, None, None] / np.maximum(frame_speed, 1e-9), lo, hi), 1.0)  # [Q, C, T]
    turn = traj[..., 2] * rate[..., None]
    position, direction = traj[..., :2] * rate[..., None, None], np.stack([np.cos(turn), np.sin(turn)], -1)
    warped = np.concatenate([position.reshape(rate.shape + (-1,)), direction.reshape(rate.shape + (-1,))], -1)
    features = np.concatenate([np.broadcast_to(f[..., :start], rate.shape + (start,)), (warped - mean[start:]) / scale[start:]], -1)
    cost = np.sum(np.square(features - q[:, None, None]), -1)
    t = np.arange(f.shape[1])
    near = (np.arange(len(CLIPS))[:, None] == playing[:, None, None]) & (np.minimum(t, np.asarray(db.period)[:, None] - t) <= db.exclude_window)
    cost = np.where(np.asarray(db.candidate) & ~near, cost, np.inf).reshape(256, -1)
    ranked = np.sort(cost, -1)
    clear = ranked[:, 1] - ranked[:, 0] > 1e-3 * ranked[:, 0]  # float32 rounding decides near-ties only
    assert clear.mean() > 0.9
    best = np.unravel_index(np.argmin(cost, -1), f.shape[:2])
    np.testing.assert_array_equal(np.asarray(found[0])[clear], best[0][clear])
    np.testing.assert_array_equal(np.asarray(found[1])[clear], best[1][clear])
    np.testing.assert_allclose(np.asarray(found[3]), rate[np.arange(256), best[0], best[1]], rtol=1e-5)


def test_desired_trajectory_converges_to_the_command():
    halflife = MatchingConfig().trajectory_halflife
    traj = Trajectory(jnp.array([1.0, 0.0]), jnp.zeros(2), jnp.float32(0.0), jnp.float32(0.0))
    goal_velocity, goal_facing = jnp.array([0.0, 2.0]), jnp.float32(0.5 * np.pi)
    step = jax.jit(lambda t: trajectory_step(t, goal_velocity, goal_facing, halflife, DT))
    moved = jnp.zeros(2)
    for _ in range(30):
        moved = moved + spring_velocity(traj.velocity, traj.acceleration, goal_velocity, halflife, DT)[0]
        traj = step(traj)
    # The closed-form prediction 1 s ahead is what 30 steps of the spring reach.
    start = Trajectory(jnp.array([1.0, 0.0]), jnp.zeros(2), jnp.float32(0.0), jnp.float32(0.0))
    ahead, facing = predict(start, goal_velocity, goal_facing, halflife, jnp.array([1.0]))
    np.testing.assert_allclose(ahead[0], moved, atol=1e-4)
    np.testing.assert_allclose(facing[0], traj.facing, atol=1e-4)
    for _ in range(60):
        traj = step(traj)
    np.testing.assert_allclose(traj.velocity, goal_velocity, atol=1e-2)
    np.testing.assert_allclose(traj.facing, goal_facing, atol=1e-2)
    assert float(jnp.abs(traj.acceleration).max()) < 0.05


def test_a_turn_command_plays_the_turning_clip(setup):
    _, _, db = setup
    run = make_rollout(db, 150, 4, scripted=True)
    for direction, clip in ((0.25 * np.pi, TURN_LEFT), (-0.25 * np.pi, TURN_RIGHT)):
        out = run(jax.random.key(2), command(direction, 1.0, local=True))
        share = np.mean(out[2][30:] == clip)  # after the first second
        assert share > 0.6, (CLIPS[clip], share)


def test_inertialization_hides_every_jump(setup):
    ragdoll, library, db = setup
    adr = np.asarray(ragdoll.qpos_adr)
    n, q = np.asarray(library.num_frames), np.asarray(library.qpos)
    hinge_limit = 1.5 * max(np.abs(np.diff(q[c, : n[c]][:, adr], axis=0)).max() for c in range(len(n)))
    root_limit = 1.5 * max(np.linalg.norm(np.diff(q[c, : n[c], :3], axis=0), axis=-1).max() for c in range(len(n)))
    qpos, raw, _, jumped, direction, _ = make_rollout(db, 300, 4)(jax.random.key(0))
    hinge_step = np.abs(np.diff(qpos[:, :, adr], axis=0)).max(-1)
    root_step = np.linalg.norm(np.diff(qpos[:, :, :3], axis=0), axis=-1)
    raw_hinge_step = np.abs(np.diff(raw[:, :, adr], axis=0)).max(-1)
    at = jumped[1:]
    assert at.sum() >= 10  # the random joystick keeps the search busy...
    assert all(len(np.unique(direction[:, e])) > 1 for e in range(4))  # ...with new commands in every env
    assert raw_hinge_step[at].max() > hinge_limit  # without the offsets the transitions jump
    assert hinge_step[at].max() < hinge_limit and root_step[at].max() < root_limit
    # Loop wraps are inertialized too, so no step at all jumps.
    assert hinge_step.max() < hinge_limit and root_step.max() < root_limit


def test_1024_envs_step_under_jit(setup):
    ragdoll, library, _ = setup
    ctrl = make_motion_matching(library, ragdoll)
    reset = jax.jit(jax.vmap(ctrl.reset))
    step = jax.jit(jax.vmap(ctrl.step))
    observe = jax.jit(jax.vmap(lambda s: (ctrl.pose(s), ctrl.desired_velocity(s), ctrl.flags(s), ctrl.done(s))))
    states = reset(jax.random.split(jax.random.key(5), 1024))
    assert len(np.unique(np.asarray(states.playback.clip))) == len(CLIPS)  # resets draw every clip
    for _ in range(4):
        states = step(states)
    assert step._cache_size() == 1  # no recompilation from the second call on
    (qpos, qvel), velocity, flags, done = observe(states)
    assert qpos.shape == (1024, ragdoll.model.nq) and qvel.shape == (1024, ragdoll.model.nv)
    assert velocity.shape == (1024, 2) and flags.shape == (1024, 2) and done.shape == (1024,)
    assert bool(jnp.isfinite(qpos).all() & jnp.isfinite(qvel).all()) and not bool(done.any())
    np.testing.assert_allclose(jnp.linalg.norm(qpos[:, 3:7], axis=-1), 1.0, atol=1e-5)


def test_deterministic_under_a_fixed_key(setup):
    _, _, db = setup
    run = make_rollout(db, 40, 2)
    a, b, c = (run(jax.random.key(k)) for k in (3, 3, 4))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_clips_that_do_not_loop_are_left_before_their_end(setup):
    ragdoll, library, _ = setup
    once = library.replace(cyclic=jnp.zeros_like(library.cyclic))
    db = build_database(once, ragdoll)
    n, margin = np.asarray(once.num_frames), round(db.config.end_margin / DT)
    np.testing.assert_array_equal(np.asarray(db.candidate).sum(1), n - margin)
    # The future trajectory is clamped to the clip end: the last frame's future is where it stands.
    a, b = db.trajectory_start, db.trajectory_start + 2 * len(db.horizons)
    raw = np.asarray(db.features) * np.asarray(db.scale) + np.asarray(db.mean)
    np.testing.assert_allclose(raw[np.arange(len(n)), n - 1, a:b], 0.0, atol=1e-5)
    # Playback never runs past the first frame a search would not jump to: there it must jump.
    _, _, clip, jumped, _, frame = make_rollout(db, 120, 2)(jax.random.key(6))
    assert np.all(frame <= n[clip] - margin) and jumped.sum() >= 5


def test_a_new_explicit_command_searches_at_once(setup):
    _, _, db = setup
    step = jax.jit(lambda s, c: matching_step(db, s, c))
    walk = command(0.0, 1.0, local=True)
    state = step(matching_reset(db, jax.random.key(8)), walk)  # the first step searches
    assert int(state.since_search) == 0
    state = step(state, walk)
    assert int(state.since_search) == 1
    state = step(state, command(0.0, 3.0, local=True))
    assert int(state.since_search) == 0


def test_a_start_keeps_to_its_clip_until_the_joystick_moves(setup):
    _, library, db = setup
    run, walk, walker = (CLIPS.index(c) for c in ("humanoid3d_run", "humanoid3d_walk", "walker_walk_forward"))
    step = jax.jit(lambda s: matching_step(db, s))
    for clip, kind in ((run, {run}), (walk, {walk, walker})):  # the two straight walks are alike
        state = matching_start(db, PlaybackState(jnp.int32(clip), jnp.int32(5), jnp.zeros(3, jnp.float32)), jax.random.key(1))
        speed = np.linalg.norm(np.asarray(library.qvel[clip, : int(library.num_frames[clip]), :2]), axis=-1).mean()
        assert abs(float(state.command.speed) - speed) < 0.25 * speed  # the command is the clip's own motion
        for _ in range(int(state.timer) - 1):  # up to the random joystick's first new command
            state = step(state)
            assert int(state.playback.clip) in kind, CLIPS[clip]


def test_a_run_to_walk_transition_brakes_gradually(setup):
    _, _library, db = setup
    run = CLIPS.index("humanoid3d_run")
    step = jax.jit(lambda s, c: matching_step(db, s, c))
    state = matching_start(db, PlaybackState(jnp.int32(run), jnp.int32(0), jnp.zeros(3, jnp.float32)), jax.random.key(2))
    velocity = []
    for _ in range(90):  # 3 s of "walk on": run speed -> walk speed
        state = step(state, command(0.0, 1.0, local=True))
        velocity.append(np.asarray(matching_pose(db, state)[1][:2]))
    assert int(state.playback.clip) != run
    # The root's velocity averaged over a stride (0.4 s) changes by at most 6.5 m/s^2 and never
    # drops below walking pace: the pose spring alone braked 3.5 -> 0.3 m/s within 0.1 s (about
    # 30 m/s^2). Planted feet brake through the stance foot: 5.8 m/s^2, against 2.9 when the
    # faded root velocity offset let the feet skate instead.
    window = 12
    mean = np.stack([np.convolve(v, np.ones(window) / window, "valid") for v in np.transpose(velocity)], -1)
    braking = np.linalg.norm(mean[6:] - mean[:-6], axis=-1) / (6 * DT)
    speed = np.linalg.norm(velocity, axis=-1)
    assert braking.max() < 6.5 and speed.min() > 0.5, (braking.max(), speed.min())
    assert np.linalg.norm(mean[-1]) < 1.5  # and it does reach a walk


def test_a_database_on_another_skeleton():
    """The CMU jumps and turn-around (31 joints, MotionBuilder's conversion): one long take, not a loop."""
    rig, motions = load(DATA / "bvh/cmu_01_01_jumps_turn.bvh")
    ragdoll = build_ragdoll(rig, motions)
    library = make_clip_library(ragdoll, motions, DT)
    db = build_database(library, ragdoll)
    frames = int(library.num_frames[0])
    assert db.features.shape == (1, frames, 27) and len(set(db.feet)) == 2
    margin = round(db.config.end_margin / DT)
    assert int(np.asarray(db.candidate).sum()) == frames - margin
    ctrl = make_motion_matching(library, ragdoll)
    step = jax.jit(jax.vmap(ctrl.step))
    states = jax.vmap(ctrl.reset)(jax.random.split(jax.random.key(0), 16))
    for _ in range(90):
        states = step(states)
        assert int(np.asarray(states.playback.frame).max()) <= frames - margin  # searches leave before the end
    qpos, qvel = jax.vmap(ctrl.pose)(states)
    assert bool(jnp.isfinite(qpos).all() & jnp.isfinite(qvel).all())


def test_a_steady_walk_stays_on_its_clip(setup):
    """The two straight walks are near twins: without the continuing bias a search swaps one
    for the other more than once a second, each swap a transition the ragdoll must follow."""
    ragdoll, library, db = setup
    straight = command(0.0, 1.2, local=True)
    rates = {}
    for bias in (0.0, db.config.continuing_bias):
        config = dataclasses.replace(db.config, continuing_bias=bias)
        clip, jumped = make_rollout(build_database(library, ragdoll, config), 240, 8, scripted=True)(jax.random.key(4), straight)[2:4]
        walking = np.isin(clip, [CLIPS.index("humanoid3d_walk"), CLIPS.index("walker_walk_forward")])[60:]
        assert walking.mean() > 0.95  # after the first 2 s
        rates[bias] = jumped[60:].sum() / (jumped[60:].size * DT)
    assert rates[0.0] > 1.0 and rates[db.config.continuing_bias] < 0.4, rates


def test_searching_only_the_due_rows_decides_as_searching_every_row(setup):
    """Under vmap the due rows alone are searched (`batching.where_due`); with every row searched
    and selected (`batch_search_share` 1: the fallback when more rows are due) the rollout is identical."""
    ragdoll, library, db = setup
    every = build_database(library, ragdoll, MatchingConfig(batch_search_share=1.0))
    gathered = make_rollout(db, 45, 32)(jax.random.key(11))
    assert gathered[3].sum() >= 10  # transitions happened
    for a, b in zip(gathered, make_rollout(every, 45, 32)(jax.random.key(11))):
        np.testing.assert_array_equal(a, b)


def test_a_translated_character_plays_on_translated(setup):
    """`matching_translate` moves every position the state holds: stepping a moved character is
    the moved step (the env's leash relies on it), through searches and warps."""
    _ragdoll, _library, db = setup
    shift = jnp.array([0.8, -0.3], jnp.float32)

    @jax.jit
    def run(key):
        def one(pair, _):
            a, b = (matching_step(db, s) for s in pair)
            return (a, b), (matching_pose(db, a)[0], matching_pose(db, b)[0], a.playback.clip != b.playback.clip)

        state = matching_reset(db, key)
        return jax.lax.scan(one, (state, matching_translate(state, shift)), None, length=60)[1]

    a, b, differ = jax.tree.map(np.asarray, jax.vmap(run)(jax.random.split(jax.random.key(5), 8)))
    assert not differ.any()
    np.testing.assert_allclose(b[..., :2], a[..., :2] + np.asarray(shift), atol=2e-4)
    np.testing.assert_allclose(b[..., 2:], a[..., 2:], atol=2e-4)

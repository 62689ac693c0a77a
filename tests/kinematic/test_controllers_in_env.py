"""The kinematic controllers wired into the DReCon env (`EnvConfig.kinematic`), and scripted joystick files."""

import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shared_data import DATA

from physanim_jax.env.config import EnvConfig
from physanim_jax.env.drecon import DReConEnv
from physanim_jax.kinematic import CONTROLLERS, JoystickError, PlaybackState, load_joystick, make_clip_playback
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load
from physanim_jax.train.evaluate import command_errors

CLIPS = ("humanoid3d_walk", "humanoid3d_run", "walker_walk_forward", "walker_turn_left0", "walker_turn_right0")


@pytest.fixture(scope="module")
def character():
    rig, motions = load(DATA / "deepmimic/humanoid3d.txt", [DATA / f"deepmimic/motions/{c}.txt" for c in CLIPS])
    return build_ragdoll(rig, motions), motions


@pytest.fixture(scope="module")
def envs(character):
    """One env per controller, the C engine on one thread, the reference unleashed (it moves as
    its controller says, whatever the ragdoll does)."""
    return {k: DReConEnv(*character, EnvConfig(physics="mujoco", physics_threads=1, kinematic=k, reference_leash=0.0)) for k in CONTROLLERS}


def test_reference_kinematics_equal_the_table(character, envs):
    """A controller without `clip_frame` gets its reference features from the pose's kinematics:
    for clip playback that path must give the precomputed table's features."""
    table = envs["playback"]
    computed = DReConEnv(*character, EnvConfig(physics="mujoco", physics_threads=1), controller=lambda lib: make_clip_playback(lib)._replace(clip_frame=None))
    states = jax.vmap(table.controller.reset)(jax.random.split(jax.random.key(3), 16))
    states = states._replace(offset=jnp.tile(jnp.array([0.7, -0.4, 1.1], jnp.float32), (16, 1)))
    a = jax.jit(jax.vmap(table.reference_features))(states)
    b = jax.jit(jax.vmap(computed.reference_features))(states)
    for name, x, y in zip(a._fields, a, b):
        np.testing.assert_allclose(x, y, atol=2e-4, rtol=1e-4, err_msg=name)


@pytest.mark.parametrize("kind", list(CONTROLLERS))
def test_each_controller_drives_a_batch_under_jit(envs, kind):
    env = envs[kind]
    n = 8
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), n))
    step = jax.jit(jax.vmap(env.step))
    zero = jnp.zeros((n, env.action_size))
    desired = []
    for _ in range(6):
        state = step(state, zero)
        desired.append(jax.vmap(env.controller.desired_velocity)(state.reference))
    assert state.obs.shape == (n, env.observation_size) and np.isfinite(np.asarray(state.obs)).all()
    assert np.isfinite(np.asarray(state.reward)).all() and np.isfinite(np.asarray(desired)).all()
    # The observation's desired velocity is the controller's, not the clip root's.
    names = [row["name"] for row in env.observation_layout]
    assert "desired_horizontal_velocity" in names and "controller_flags" in names
    if kind != "playback":
        assert np.linalg.norm(np.asarray(desired), axis=-1).max() > 0.3


@pytest.mark.parametrize("kind", ["state_machine", "motion_matching"])
def test_a_start_at_a_clip_frame_plays_that_frame(envs, kind):
    env = envs[kind]
    clip, frame = CLIPS.index("humanoid3d_run"), 7
    state = env.reset_from(PlaybackState(jnp.int32(clip), jnp.int32(frame), jnp.zeros(3, jnp.float32)), jax.random.key(1))
    qpos, _ = env.controller.pose(state.reference)
    np.testing.assert_allclose(qpos, env.library.qpos[clip, frame], atol=1e-6)
    np.testing.assert_allclose(env.physics.qpos(state.physics), qpos, atol=1e-6)


def test_explicit_inputs_steer_the_reference(envs):
    """Motion matching under a constant joystick (+y at 1.2 m/s): after 3 s the reference moves along +y."""
    env = envs["motion_matching"]
    assert env.controller.inputs == ("direction", "speed")
    start = PlaybackState(jnp.int32(0), jnp.int32(0), jnp.zeros(3, jnp.float32))
    inputs = jnp.array([np.pi / 2, 1.2], jnp.float32)

    @jax.jit
    def run(key):
        state = env.reset_from(start, key)

        def one(state, _):
            state = env.step(state, jnp.zeros(env.action_size), inputs=inputs)
            return state, env.controller.pose(state.reference)[0][:2]

        return jax.lax.scan(one, state, None, length=120)[1]

    root = np.asarray(run(jax.random.key(2)))
    moved = root[-1] - root[60]  # the last two seconds
    assert moved[1] > 1.2 and abs(np.degrees(np.arctan2(moved[1], moved[0])) - 90) < 30, moved


def test_a_command_change_gives_the_head_slack(character, envs):
    """`EnvConfig.command_slack_seconds`: a character 0.5 m off its reference's path ends its
    episode (head past 0.3 m), unless the joystick's command changed within the slack (then
    only past `pushed_head_distance`, 1 m); off by default, and clip playback has no command."""
    env = DReConEnv(*character, EnvConfig(physics="mujoco", physics_threads=1, kinematic="motion_matching", reference_leash=0.0, command_slack_seconds=1.0))
    # Off (the default), the step has no slack for commands at all: `command_slack_steps` 0.
    assert (env.command_slack_steps, env.slack_steps, envs["motion_matching"].command_slack_steps) == (30, 60, 0)
    assert DReConEnv(*character, EnvConfig(physics="mujoco", physics_threads=1, command_slack_seconds=1.0)).command_slack_steps == 0
    east, north = jnp.array([0.0, 1.2], jnp.float32), jnp.array([np.pi / 2, 1.2], jnp.float32)

    @jax.jit
    def knocked_then(since, inputs):
        state = env.reset_from(PlaybackState(jnp.int32(0), jnp.int32(30), jnp.zeros(3, jnp.float32)), jax.random.key(0))
        state = env.step(state, jnp.zeros(env.action_size), inputs=east)  # the command is east from here on
        qpos, qvel = env.physics.qpos(state.physics), env.physics.qvel(state.physics)
        knocked = state.replace(physics=env.physics.init(qpos.at[0].add(0.5), qvel), since_push=jnp.int32(since))
        after = env.step(knocked, jnp.zeros(env.action_size), inputs=inputs)
        return after.terminated, after.since_push

    assert float(knocked_then(60, east)[0]) == 1.0  # the same command: no slack
    terminated, since = knocked_then(60, north)
    assert float(terminated) == 0.0 and int(since) == 60 - 30  # a turn of the command: 1 s of slack
    assert float(knocked_then(59, east)[0]) == 1.0  # the slack is over
    assert int(knocked_then(0, north)[1]) == 1  # a push's longer slack is not cut short


@pytest.mark.parametrize("kind", ["state_machine", "motion_matching"])
def test_the_leash_keeps_a_steered_reference_beside_the_simulated_root(character, envs, kind):
    """Zero actions: the ragdoll falls and the unleashed reference walks away from it; leashed
    (`EnvConfig.reference_leash`, the default for steered controllers) the reference's root never
    gets farther than the leash from the simulated root, and the pull is reported."""
    leashed = DReConEnv(*character, EnvConfig(physics="mujoco", physics_threads=1, kinematic=kind))
    assert leashed.leash == EnvConfig().reference_leash > 0

    def gaps(env):
        @jax.jit
        def run(key):
            def one(state, _):
                state = env.step(state, jnp.zeros(env.action_size))
                gap = env.controller.pose(state.reference)[0][:2] - env.physics.qpos(state.physics)[:2]
                return state, (jnp.linalg.norm(gap), state.metrics.get("reference/leash_pull", jnp.float32(0)))

            return jax.lax.scan(one, env.reset(key), None, length=90)[1]

        return [np.asarray(a) for a in run(jax.random.key(4))]

    free, _ = gaps(envs[kind])
    held, pull = gaps(leashed)
    assert free.max() > 3 * leashed.leash
    assert held.max() <= leashed.leash + 1e-5 and pull.max() > 0.01


def test_clip_playback_is_never_leashed(character):
    assert DReConEnv(*character, EnvConfig(physics="mujoco", physics_threads=1, reference_leash=0.5)).leash == 0.0
    assert all(CONTROLLERS[k].leashed == (k != "playback") for k in CONTROLLERS)


def test_joystick_files(tmp_path):
    names = ("direction", "speed")
    js = tmp_path / "path.json"
    js.write_text(json.dumps([{"time": 0, "speed": 1.0}, {"time": 1.0, "direction": 1.5}, {"time": 2.5}]))
    script = load_joystick(js, names)
    assert script.duration == 2.5
    steps = script.inputs(6, 0.5)  # steps start at 0, 0.5, ..., 2.5 s
    np.testing.assert_allclose(steps, [[0, 1], [0, 1], [1.5, 1], [1.5, 1], [1.5, 1], [1.5, 1]])
    csv = tmp_path / "path.csv"
    csv.write_text("# a turn\ntime,direction,speed\n0,0,1\n1,1.5,\n2.5,,\n")
    np.testing.assert_allclose(load_joystick(csv, names).inputs(6, 0.5), steps)
    bad = {
        "unknown inputs ['jump']": [{"time": 0, "jump": 1}],
        "never decrease": [{"time": 1}, {"time": 0.5}],
        "no time": [{"speed": 1}],
        "finite": [{"time": 0, "speed": float("nan")}],
    }
    for message, rows in bad.items():
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(rows))
        with pytest.raises(JoystickError, match=re.escape(message)) as e:
            load_joystick(path, names)
        assert str(path) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(JoystickError, match="takes no joystick input"):
        load_joystick(js, ())
    with pytest.raises(JoystickError, match="No such file"):
        load_joystick(tmp_path / "missing.json", names)


def test_command_errors():
    """Following the command exactly scores 0; moving at right angles scores 90 degrees; the
    simulated character is scored while alive, the reference on every frame."""
    t, e = 60, 3
    desired = np.tile([1.0, 0.0], (t, e, 1))
    alive = np.ones((t, e))
    alive[40:] = 0.0
    side = np.tile([0.0, 1.0], (t, e, 1))
    out = command_errors({"sim_velocity": desired, "ref_velocity": side, "desired_velocity": desired}, alive, 30)
    assert out["velocity_error_m_s"]["simulated"] == pytest.approx(0.0) and out["heading_error_deg"]["simulated"] == pytest.approx(0.0)
    assert out["velocity_error_m_s"]["reference"] == pytest.approx(np.sqrt(2)) and out["heading_error_deg"]["reference"] == pytest.approx(90.0)
    desired[:, :, 1] = 1.0  # the command turns at frame 50, after the simulated character fell
    desired[:50, :, 1] = 0.0
    out = command_errors({"sim_velocity": desired, "ref_velocity": desired, "desired_velocity": desired}, alive, 1)
    assert out["heading_error_deg"]["simulated"] == pytest.approx(0.0) and out["heading_error_deg"]["reference"] == pytest.approx(0.0)
    out = command_errors({"sim_velocity": np.zeros_like(desired), "ref_velocity": desired, "desired_velocity": desired}, np.zeros((t, e)), 1)
    assert np.isnan(out["velocity_error_m_s"]["simulated"]) and out["velocity_error_m_s"]["reference"] == pytest.approx(0.0)

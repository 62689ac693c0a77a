"""The animation state machine: compiled tables, conditions and priority, cross-fades, nested
machines, exit time, continuity, YAML errors, 1024 envs under jit, determinism."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from shared_data import DATA

from physanim_jax.kinematic import make_clip_library
from physanim_jax.kinematic import state_machine as sm
from physanim_jax.kinematic.clips import playback_pose
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load

DT = 1.0 / 30.0
CLIPS = ["humanoid3d_walk", "humanoid3d_run", "walker_walk_forward", "walker_turn_left0", "walker_turn_right0"]
CONFIG = Path(sm.__file__).resolve().parents[1] / "assets/state_machines/deepmimic_locomotion.yaml"
STEPS = 60


@pytest.fixture(scope="module")
def lib():
    rig, motions = load(DATA / "deepmimic/humanoid3d.txt", [DATA / f"deepmimic/motions/{c}.txt" for c in CLIPS])
    return make_clip_library(build_ragdoll(rig, motions), motions, DT), [m.cyclic for m in motions]


@pytest.fixture(scope="module")
def machine(lib):
    return sm.load_state_machine(CONFIG, CLIPS, lib[1], DT)


@pytest.fixture(scope="module")
def play(lib, machine):
    """play(leaf, inputs [STEPS, I]) -> (states, qpos [STEPS, nq]) after each step, from `leaf` at frame 0."""
    library = lib[0]

    @jax.jit
    def run(leaf, xs):
        def body(s, x):
            s = sm.state_machine_step(library, machine, s, x)
            return s, (s, sm.state_machine_pose(library, s)[0])

        return jax.lax.scan(body, sm.state_machine_enter(library, machine, leaf, 0, jax.random.key(0)), xs)[1]

    def go(leaf, inputs):
        assert inputs.shape == (STEPS, len(machine.input_names))
        return run(jnp.int32(machine.leaf(leaf)), jnp.asarray(inputs))

    return go


def script(machine, default, *changes):
    """Inputs [STEPS, I]: `default` values, then each (start, stop, values) over steps [start, stop)."""
    xs = np.tile(np.asarray(machine.inputs(**default)), (STEPS, 1))
    for start, stop, values in changes:
        for k, v in values.items():
            xs[start:stop, machine.input_names.index(k)] = v
    return xs


def leaves(machine, states):
    return [machine.leaf_names[i] for i in np.asarray(states.leaf)]


def test_compiled_tables_flatten_the_hierarchy(machine):
    assert machine.leaf_names == ("turn_left", "turn_right", "ground/walk", "ground/run", "ground/stylish_walk")
    assert machine.input_names == ("speed", "direction", "sprint", "style")
    rows = list(machine.row_names)
    ground = [machine.leaf(n) for n in ("ground/walk", "ground/run", "ground/stylish_walk")]
    # A sub-machine's transition applies from each of its leaves, and outranks its states' own.
    r = rows.index("root: ground -> turn_left")
    assert np.flatnonzero(machine.source[r]).tolist() == ground
    assert r < rows.index("root/ground: walk -> run")
    # Entering a sub-machine: its conditional entry, then its default, as consecutive rows.
    r = rows.index("root: turn_left -> ground (entry ground/run)")
    assert rows[r + 1] == "root: turn_left -> ground"
    assert machine.leaf_names[int(machine.destination[r])] == "ground/run"
    assert machine.leaf_names[int(machine.destination[r + 1])] == "ground/walk"
    np.testing.assert_allclose(machine.exit_time[r], 0.9)
    assert (int(machine.cond_input[r, 0]), sm.OPS[int(machine.cond_op[r, 0])], float(machine.cond_threshold[r, 0])) == (0, ">", pytest.approx(1.8))
    assert machine.leaf_names[int(machine.entry)] == "ground/walk"


def test_transitions_fire_on_their_conditions_only(machine, play):
    # Slow: stays walking; speed over the threshold: runs from that very step.
    states, _ = play("ground/walk", script(machine, {"speed": 1.0}, (20, STEPS, {"speed": 2.5})))
    names = leaves(machine, states)
    assert names[:20] == ["ground/walk"] * 20 and names[20] == "ground/run"
    # A button: sprint runs at walking speed; run -> walk needs slow AND no sprint.
    states, _ = play("ground/walk", script(machine, {"speed": 1.0}, (5, 30, {"sprint": 1.0})))
    names = leaves(machine, states)
    assert names[4] == "ground/walk" and names[5] == "ground/run"
    assert set(names[5:30]) == {"ground/run"} and names[30] == "ground/walk"
    # Both walk -> run and the ground machine's turn hold: the machine's transition wins.
    states, _ = play("ground/walk", script(machine, {"speed": 2.5, "direction": 0.8}))
    assert leaves(machine, states)[0] == "turn_left"


def test_priority_order_and_any_state(lib):
    library, cyclic = lib
    data = {
        "inputs": [{"name": "speed"}, {"name": "go", "kind": "flag"}],
        "machine": {
            "entry": "walk",
            "states": {"walk": {"clip": "humanoid3d_walk"}, "run": {"clip": "humanoid3d_run"}, "turn": {"clip": "walker_turn_left0"}},
            "transitions": [
                {"from": "walk", "to": "run", "conditions": ["speed > 0.5"]},
                {"from": "walk", "to": "turn", "conditions": ["speed > 0.5"]},
                {"from": "any", "to": "turn", "conditions": ["go"]},
            ],
        },
    }

    def fired(data, leaf, **inputs):
        m = sm.compile_state_machine(sm.parse_state_machine_config(data), CLIPS, cyclic, DT)
        s = sm.state_machine_enter(library, m, m.leaf(leaf), 3, jax.random.key(0))
        row = int(sm.fired_transition(library, m, s, m.inputs(**inputs)))
        return None if row < 0 else m.row_names[row]

    assert fired(data, "walk", speed=0.2) is None
    assert fired(data, "walk", speed=1.0) == "root: walk -> run"  # listed first
    assert fired(data, "walk", speed=1.0, go=1.0) == "root: any -> turn"  # Any State first
    assert fired(data, "run", go=1.0) == "root: any -> turn"  # from any leaf
    assert fired(data, "turn", go=1.0) is None  # not to itself (can_self: false)
    data["machine"]["transitions"][1]["priority"] = -1
    assert fired(data, "walk", speed=1.0) == "root: walk -> turn"  # explicit priority overrides


def test_cross_fade_blends_over_its_duration(lib, machine, play):
    library, _ = lib
    states, qpos = play("ground/walk", script(machine, {"speed": 1.0}, (20, STEPS, {"speed": 2.5})))
    _, walking = play("ground/walk", script(machine, {"speed": 1.0}))
    w = np.asarray(states.weight)
    steps = 0.3 / DT  # the walk -> run duration
    expected = np.minimum(1.0, (np.arange(STEPS) - 20) / steps)
    np.testing.assert_allclose(w[20:], expected[20:], atol=1e-5)
    assert np.all(w[:20] == 1.0)
    # At the transition the pose is the source's, unchanged; then the blend of both playbacks.
    np.testing.assert_allclose(qpos[20], walking[20], atol=1e-5)
    for k in range(20, 32):
        s = jax.tree.map(lambda a: a[k], states)
        (qa, _), (qb, _) = playback_pose(library, s.source), playback_pose(library, s.current)
        a = float(w[k])
        np.testing.assert_allclose(qpos[k][7:], (1 - a) * qa[7:] + a * qb[7:], atol=1e-5)
        np.testing.assert_allclose(qpos[k][:3], (1 - a) * qa[:3] + a * qb[:3], atol=1e-5)
        rot = (1 - a) * qa[3:7] + a * np.sign(np.dot(qa[3:7], qb[3:7])) * qb[3:7]
        np.testing.assert_allclose(qpos[k][3:7], rot / np.linalg.norm(rot), atol=1e-5)
        if a == 1.0:
            np.testing.assert_allclose(qpos[k], qb, atol=1e-6)
    # The destination starts where the source stands, facing its way.
    s = jax.tree.map(lambda a: a[20], states)
    (qa, _), (qb, _) = playback_pose(library, s.source), playback_pose(library, s.current)
    np.testing.assert_allclose(qb[:2], qa[:2], atol=1e-5)
    np.testing.assert_allclose(_yaw(qb[3:7]), _yaw(qa[3:7]), atol=1e-5)


def test_nested_machine_exit_time_and_entry(machine, play):
    turn_frames = 38  # walker_turn_left0 at 30 Hz: one-shot, normalised time = elapsed / 37
    exit_at = int(np.ceil(0.9 * (turn_frames - 1)))
    # From run (inside ground) the ground machine's turn applies; no inputs leave the turn
    # before its exit time; then ground's default entry (walk) at walking speed...
    xs = script(machine, {"speed": 1.0}, (0, 10, {"speed": 2.5}), (10, 12, {"direction": 0.8}))
    states, _ = play("ground/walk", xs)
    names = leaves(machine, states)
    assert names[0] == "ground/run" and names[10] == "turn_left"
    assert set(names[10 : 10 + exit_at]) == {"turn_left"}
    assert names[10 + exit_at] == "ground/walk"
    # ...and its conditional entry (run) when fast.
    xs = script(machine, {"speed": 2.5}, (0, 2, {"direction": 0.8}))
    states, _ = play("ground/stylish_walk", xs)
    names = leaves(machine, states)
    assert names[0] == "turn_left" and names[exit_at - 1] == "turn_left" and names[exit_at] == "ground/run"


def test_bad_yaml_is_one_clear_line(tmp_path, lib):
    base = yaml.safe_load(CONFIG.read_text())

    def error(edit):
        data = yaml.safe_load(CONFIG.read_text())
        edit(data)
        path = tmp_path / "bad.yaml"
        path.write_text(yaml.safe_dump(data))
        with pytest.raises(sm.StateMachineError) as e:
            sm.load_state_machine(path, CLIPS, lib[1], DT)
        message = str(e.value)
        assert "\n" not in message and message.startswith(str(path) + ": ")
        return message

    assert base["machine"]["machines"]["ground"]["transitions"][0]["to"] == "run"
    m = error(lambda d: d["machine"]["machines"]["ground"]["transitions"][0].update(to="sprint"))
    assert "unknown state 'sprint' in root/ground" in m
    m = error(lambda d: d["machine"]["states"]["turn_left"].update(clip="humanoid3d_idle"))
    assert "state root/turn_left: unknown clip 'humanoid3d_idle'" in m
    m = error(lambda d: d["machine"]["transitions"][0].update(conditions=["direction >> 0.5"]))
    assert "bad condition 'direction >> 0.5'" in m
    m = error(lambda d: d["machine"]["transitions"][0].update(conditions=["heading > 0.5"]))
    assert "bad condition: unknown input 'heading'" in m


@pytest.fixture(scope="module")
def rollout(lib, machine):
    """1024 envs under the random command generator for 150 steps (5 s), from random starts."""
    library = lib[0]
    controller = sm.make_state_machine(library, machine)

    @jax.jit
    def run(key):
        def body(s, _):
            s = jax.vmap(controller.step)(s)
            return s, (s.leaf, s.weight, jax.vmap(controller.pose)(s)[0], jax.vmap(controller.desired_velocity)(s), jax.vmap(controller.flags)(s), s.inputs)

        start = jax.vmap(controller.reset)(jax.random.split(key, 1024))
        return jax.lax.scan(body, start, None, length=150)[1]

    return run


def test_1024_envs_step_under_jit_and_deterministically(rollout, machine):
    leaf, weight, qpos, velocity, flag, inputs = rollout(jax.random.key(7))
    assert qpos.shape == (150, 1024, 35) and np.isfinite(np.asarray(qpos)).all()
    switches = int((np.diff(np.asarray(leaf), axis=0) != 0).sum())
    assert set(np.unique(leaf).tolist()) == set(range(len(machine.leaf_names))) and switches > 1000
    # The observation's command: speed along the heading turned by direction; the two flags.
    np.testing.assert_allclose(np.linalg.norm(velocity, axis=-1), inputs[..., 0], rtol=1e-5)
    np.testing.assert_array_equal(flag, inputs[..., 2:4])
    again = rollout(jax.random.key(7))
    for a, b in zip((leaf, weight, qpos), again):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = rollout(jax.random.key(8))
    assert not np.array_equal(np.asarray(leaf), np.asarray(other[0]))


def test_reference_never_jumps_across_transitions(rollout, lib):
    library, _ = lib
    n = np.asarray(library.num_frames)
    clips = [np.asarray(library.qpos[c, : n[c]]) for c in range(len(n))]
    hinge_clip = max(np.abs(np.diff(q[:, 7:], axis=0)).max() for q in clips)
    root_clip = max(np.linalg.norm(np.diff(q[:, :3], axis=0), axis=1).max() for q in clips)
    rot_clip = max(_angle(q[:-1, 3:7], q[1:, 3:7]).max() for q in clips)
    leaf, weight, qpos, *_ = rollout(jax.random.key(7))
    qpos, weight = np.asarray(qpos), np.asarray(weight)
    hinge = np.abs(np.diff(qpos[..., 7:], axis=0)).max(-1)
    root = np.linalg.norm(np.diff(qpos[..., :3], axis=0), axis=-1)
    rot = _angle(qpos[:-1, :, 3:7], qpos[1:, :, 3:7])
    fading = (weight[1:] < 1.0) | (weight[:-1] < 1.0) | (np.diff(np.asarray(leaf), axis=0) != 0)
    assert fading.sum() > 5000
    for step, clip in ((hinge, hinge_clip), (root, root_clip), (rot, rot_clip)):
        assert step[fading].max() <= 1.5 * clip
        assert step.max() <= 1.5 * clip


def _angle(a, b):
    """Rotation angle between unit quaternions [..., 4]."""
    return 2.0 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0))


def test_sub_machine_exit_goes_where_it_says(lib):
    data = {
        "inputs": [{"name": "speed"}],
        "machine": {
            "entry": "inner",
            "states": {"turn": "walker_turn_left0"},
            "machines": {
                "inner": {
                    "entry": "walk",
                    "exit": "turn",
                    "states": {"walk": "humanoid3d_walk", "run": "humanoid3d_run"},
                    "transitions": [{"from": "run", "to": "exit", "conditions": ["speed < 0.5"]}],
                }
            },
            "transitions": [{"from": "turn", "to": "inner/run", "exit_time": 1.0}],
        },
    }
    m = sm.compile_state_machine(sm.parse_state_machine_config(data), CLIPS, lib[1], DT)
    dest = {name: m.leaf_names[int(d)] for name, d in zip(m.row_names, m.destination)}
    assert dest == {"root/inner: run -> exit": "turn", "root: turn -> inner/run": "inner/run"}
    del data["machine"]["machines"]["inner"]["exit"]  # no exit target: the parent's entry
    m = sm.compile_state_machine(sm.parse_state_machine_config(data), CLIPS, lib[1], DT)
    assert m.leaf_names[int(m.destination[m.row_names.index("root/inner: run -> exit")])] == "inner/walk"


def _yaw(q):
    """Heading about world Z of a (w, x, y, z) quaternion."""
    w, x, y, z = np.asarray(q, np.float64)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

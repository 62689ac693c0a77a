"""The JSON sidecar beside an exported policy agrees with the checkpoint, the rebuilt ragdoll and
environment, and the ONNX file it describes."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import onnx
import onnxruntime as ort
import pytest

from physanim_jax.export.onnx_policy import FLAVOURS


@pytest.fixture(scope="module", params=FLAVOURS)
def exported(request, run_dir, tmp_path_factory):
    """(flavour, sidecar dict, onnx model) from `export_policy` on the run folder."""
    from physanim_jax.export.policy import export_policy

    flavour = request.param
    onnx_path, json_path = export_policy(run_dir, tmp_path_factory.mktemp(f"sidecar-{flavour}") / "walker.onnx", flavour=flavour)
    assert json_path == onnx_path.with_suffix(".json")

    def no_constants(name):
        raise ValueError(f"non-standard JSON constant {name}")

    sidecar = json.loads(json_path.read_text(encoding="utf-8"), parse_constant=no_constants)
    return flavour, sidecar, onnx.load(str(onnx_path)), onnx_path


@pytest.fixture(scope="module")
def ragdoll(policy):
    return policy.character.ragdoll(policy.config.ragdoll)


def onnx_dims(vi) -> list:
    return [d.dim_param if d.HasField("dim_param") else d.dim_value for d in vi.type.tensor_type.shape.dim]


def test_header(exported, policy):
    flavour, side, _, onnx_path = exported
    assert side["format"] == "physanim-jax policy"
    assert side["flavour"] == flavour
    assert side["model"] == onnx_path.name
    assert side["checkpoint_step"] == policy.step
    assert isinstance(side["version"], int)


def test_the_sidecar_validates_against_its_schema(exported):
    import jsonschema

    from physanim_jax.export.sidecar import schema

    _, side, _, _ = exported
    jsonschema.validate(side, schema(), cls=jsonschema.Draft202012Validator)
    broken = dict(side, model_sha256="not a digest")
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema(), cls=jsonschema.Draft202012Validator)


def test_model_and_sidecar_name_each_other(exported, policy):
    """The sidecar holds the ONNX file's SHA-256; the ONNX metadata holds the sidecar version
    and the sizes."""
    import hashlib

    from physanim_jax.export.sidecar import SIDECAR_VERSION

    _, side, model, onnx_path = exported
    assert side["model_sha256"] == hashlib.sha256(onnx_path.read_bytes()).hexdigest()
    assert side["version"] == SIDECAR_VERSION
    expected = {
        "physanim.sidecar_version": str(SIDECAR_VERSION),
        "physanim.observation_size": str(policy.character.observation_size),
        "physanim.action_size": str(policy.character.action_size),
    }
    assert {p.key: p.value for p in model.metadata_props} == expected
    # What an engine's runtime sees of them (onnxruntime's custom metadata, as Sentis's).
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    assert session.get_modelmeta().custom_metadata_map == expected


def test_observation_layout_tiles_the_input(exported, policy, env):
    _, side, model, _ = exported
    n_obs = policy.character.observation_size
    obs = side["observation"]
    assert obs["size"] == n_obs == env.observation_size
    assert onnx_dims(model.graph.input[0])[1] == n_obs
    rows = sorted(obs["layout"], key=lambda r: r["start"])
    assert all(r["size"] > 0 for r in rows)
    cursor = 0
    for r in rows:
        assert r["start"] == cursor, f"gap or overlap at {r['name']}: starts at {r['start']}, expected {cursor}"
        cursor += r["size"]
    assert cursor == n_obs
    assert len({r["name"] for r in rows}) == len(rows)
    assert obs["layout"] == env.observation_layout == list(policy.character.observation_layout)


def test_previous_actions_slice_is_action_sized(exported, policy):
    _, side, _, _ = exported
    (prev,) = [r for r in side["observation"]["layout"] if r["name"] == "previous_smoothed_actions"]
    assert prev["size"] == policy.character.action_size
    # DReCon's part ends with the previous actions; the default observation's pose terms follow.
    starts = {r["name"]: r["start"] for r in side["observation"]["layout"]}
    assert prev["start"] + prev["size"] == starts["simulated_root_up"]


def test_observation_layout_matches_the_real_observation(exported, env, env_obs):
    """The slices mean what they say: the previous-actions slice is the action the env reset to,
    and the velocity difference is kinematic minus simulated."""
    import jax

    _, side, _, _ = exported
    by_name = {r["name"]: r for r in side["observation"]["layout"]}
    state = jax.vmap(env.reset)(jax.random.split(jax.random.key(123), 64))
    prev = by_name["previous_smoothed_actions"]
    np.testing.assert_array_equal(env_obs[:, prev["start"] : prev["start"] + prev["size"]], np.asarray(state.action))

    def part(name):
        r = by_name[name]
        return env_obs[:, r["start"] : r["start"] + r["size"]]

    np.testing.assert_allclose(
        part("com_velocity_difference"), part("kinematic_com_velocity") - part("simulated_com_velocity"), atol=1e-6
    )


def test_action_layout(exported, policy, ragdoll, env):
    _, side, model, _ = exported
    n_act = policy.character.action_size
    act = side["action"]
    assert act["size"] == n_act == env.action_size
    action_out = side["io"]["action_output"]
    (vi,) = [o for o in model.graph.output if o.name == action_out]
    assert onnx_dims(vi) == ["batch", n_act]
    layout = act["layout"]
    assert len(layout) == n_act
    assert [a["index"] for a in layout] == list(range(n_act))
    assert [a["joint"] for a in layout] == list(policy.character.action_names) == list(ragdoll.hinge_names)
    for a in layout:
        assert a["lower"] < a["upper"], a["joint"]
        assert a["kp"] > 0 and a["kd"] >= 0 and a["force_limit"] > 0, a["joint"]
        assert a["joint"] == f"{a['body']}_{a['axis']}"
        assert math.isclose(float(np.linalg.norm(a["axis_in_body_frame"])), 1.0, rel_tol=1e-5)
    # The limits are the env's own (what its motor formula uses).
    np.testing.assert_allclose([a["lower"] for a in layout], np.asarray(env.lower), rtol=1e-6)
    np.testing.assert_allclose([a["upper"] for a in layout], np.asarray(env.upper), rtol=1e-6)
    assert act["range"] == [-1.0, 1.0]
    assert act["motor"] == policy.config.env.motor
    assert act["smoothing"]["beta"] == policy.config.env.action_smoothing


def test_action_joints_are_the_mjcf_joints(exported, ragdoll):
    """Each action's joint exists in the sidecar's MJCF, at that action's qpos address."""
    _, side, _, _ = exported
    m = mujoco.MjModel.from_xml_string(side["ragdoll"]["mjcf"])
    for h, a in enumerate(side["action"]["layout"]):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, a["joint"])
        assert j >= 0, a["joint"]
        assert m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
        assert int(m.jnt_qposadr[j]) == int(ragdoll.qpos_adr[h])


def test_timing(exported, policy):
    _, side, _, _ = exported
    t = side["timing"]
    env_cfg = policy.config.env
    # The MJCF the sidecar ships steps at the timestep the policy was trained at (to the six
    # significant digits MuJoCo's XML writer keeps; the timing entry holds it exactly).
    mjcf_dt = mujoco.MjModel.from_xml_string(side["ragdoll"]["mjcf"]).opt.timestep
    assert t["physics_dt"] == policy.config.ragdoll.timestep == policy.ragdoll.model.opt.timestep
    assert mjcf_dt == pytest.approx(t["physics_dt"], rel=1e-6) and t["substeps"] == env_cfg.substeps
    assert math.isclose(t["control_dt"], t["physics_dt"] * t["substeps"], rel_tol=1e-12)
    assert math.isclose(t["control_dt"], policy.character.control_dt, rel_tol=1e-12)


def test_ragdoll_bodies_and_mass(exported, ragdoll):
    _, side, _, _ = exported
    bodies = side["ragdoll"]["bodies"]
    assert len(bodies) == ragdoll.num_bodies
    assert [b["name"] for b in bodies] == list(ragdoll.body_names)
    assert math.isclose(side["ragdoll"]["total_mass"], ragdoll.total_mass, rel_tol=1e-6)
    assert math.isclose(sum(b["mass"] for b in bodies), ragdoll.total_mass, rel_tol=1e-6)
    assert all(b["mass"] > 0 for b in bodies)
    # One root; every other parent is an earlier body.
    seen = set()
    roots = 0
    for b in bodies:
        if b["parent"] is None:
            roots += 1
        else:
            assert b["parent"] in seen, b["name"]
        seen.add(b["name"])
    assert roots == 1
    # Every action's hinge belongs to exactly one body's hinge list.
    hinges = [h for b in bodies for h in b["hinges"]]
    assert sorted(hinges) == sorted(a["joint"] for a in side["action"]["layout"])


def test_mjcf_is_the_checkpoint_ragdoll(exported, policy):
    _, side, _, _ = exported
    assert side["ragdoll"]["mjcf"] == policy.character.ragdoll_xml


def test_io_block_names_the_onnx_file(exported):
    flavour, side, model, _ = exported
    io = side["io"]
    assert [i.name for i in model.graph.input] == [io["input"]]
    assert sorted(o.name for o in model.graph.output) == sorted(io["outputs"])
    assert io["action_output"] in io["outputs"]
    expected_action = {"mlagents": "deterministic_continuous_actions", "plain": "actions"}[flavour]
    assert io["action_output"] == expected_action


def test_normalisation_note(exported, policy):
    _, side, _, _ = exported
    note = side["observation"]["normalisation"]
    ppo = policy.config.ppo
    assert note.startswith("inside the graph") == ppo.normalize_observations
    assert str(ppo.observation_clip) in note


def test_rig_block(exported, policy):
    _, side, _, _ = exported
    assert side["rig"]["name"] == policy.character.rig.name
    assert side["rig"]["joints"] == list(policy.character.rig.joint_names)


def test_reference_clips_are_the_env_library(exported, env):
    """reference.clips hold the env's own clip library (control rate, grounded) bit for bit once
    cast back to float32."""
    _, side, _, _ = exported
    ref = side["reference"]
    lib = env.library
    assert math.isclose(ref["dt"], env.control_dt, rel_tol=1e-12)
    assert ref["grounded"] == env.config.ground_reference
    assert [c["name"] for c in ref["clips"]] == list(env.clip_names)
    for c, clip in enumerate(ref["clips"]):
        n = int(lib.num_frames[c])
        assert clip["num_frames"] == n and clip["cyclic"] == bool(lib.cyclic[c])
        np.testing.assert_array_equal(np.array(clip["qpos"], np.float32), np.asarray(lib.qpos[c, :n]))
        np.testing.assert_array_equal(np.array(clip["qvel"], np.float32), np.asarray(lib.qvel[c, :n]))
        np.testing.assert_array_equal(np.array(clip["cycle"], np.float32), np.asarray(lib.cycle[c]))


def test_initial_action_step_order_and_definitions(exported, policy):
    from physanim_jax.env.motors import MOTORS

    _, side, _, _ = exported
    assert side["action"]["initial_action"] == MOTORS[policy.config.env.motor].initial_formula
    assert side["action"]["velocity_feedforward"] == policy.config.env.velocity_feedforward
    assert side["step_order"] and all(isinstance(s, str) and s for s in side["step_order"])
    obs = side["observation"]
    terms = {r.get("quantity", r["name"]) for r in obs["layout"]}
    assert set(obs["definitions"]) == terms
    for key in ("com", "heading", "body_position", "body_velocity", "character_frame"):
        assert obs["quantities"][key]
    assert side["physics"]["timestep"]


def _rotation(q) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w, x, y, z): the same algebra in any handedness."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


@pytest.mark.parametrize(
    "engine, axes, to_engine",
    [
        # The sidecar's formulas, written out: position matrix, and (w, x, y, z) -> the engine's (w, x, y, z).
        ("to_unity", [[1, 0, 0], [0, 0, 1], [0, 1, 0]], lambda w, x, y, z: (w, -x, -z, -y)),
        ("to_unreal", [[1, 0, 0], [0, -1, 0], [0, 0, 1]], lambda w, x, y, z: (w, -x, y, -z)),
    ],
)
def test_engine_axis_conversions_are_consistent(exported, engine, axes, to_engine):
    """Rotating in MuJoCo then converting equals converting then rotating by the converted
    quaternion, for the formulas the sidecar states."""
    from physanim_jax.export.sidecar import ENGINE_AXES

    _, side, _, _ = exported
    assert side["conventions"][engine] == ENGINE_AXES[engine]
    m = np.asarray(axes, float)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v = rng.normal(size=3)
        np.testing.assert_allclose(m @ (_rotation(q) @ v), _rotation(to_engine(*q)) @ (m @ v), atol=1e-12)


def test_the_rig_mapping_drives_the_rig_from_the_sidecar_alone(exported, policy):
    """`rig.mapping` carried out with the sidecar's numbers only gives `qpos_to_pose`'s rig pose."""
    from physanim_jax.geometry.quat import mul as qmul  # plain quaternion algebra, no rig data
    from physanim_jax.ragdoll.mapping import qpos_to_pose

    _, side, _, _ = exported
    rig, actions = side["rig"], side["action"]["layout"]
    model = mujoco.MjModel.from_xml_string(side["ragdoll"]["mjcf"])
    qpos = np.asarray(side["reference"]["clips"][0]["qpos"][5], np.float64)
    root_body = side["ragdoll"]["bodies"][0]["name"]
    rotations = np.asarray(rig["rest_rotations"], np.float64).copy()
    translations = np.asarray(rig["offsets"], np.float64).copy()
    for j, body in enumerate(rig["joint_body"]):
        if body == root_body:
            translations[j], rotations[j] = qpos[0:3], qpos[3:7] / np.linalg.norm(qpos[3:7])
        elif body is not None:
            q = np.array([1.0, 0.0, 0.0, 0.0])
            for a in (a for a in actions if a["body"] == body):
                angle = qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, a["joint"])]]
                axis = np.asarray(a["axis_in_body_frame"])
                q = qmul(q, np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis]))
            rotations[j] = qmul(rotations[j], q)
    want_t, want_r = qpos_to_pose(policy.ragdoll, qpos)
    np.testing.assert_allclose(translations, want_t, atol=1e-9)
    # Quaternions up to sign.
    dots = np.abs(np.sum(rotations / np.linalg.norm(rotations, axis=-1, keepdims=True) * want_r, axis=-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)


def test_what_a_port_to_another_engine_reads(exported, ragdoll, policy, env):
    """Sidecar 5: per action row its indices, armature and limits as trained (the MJCF's ctrlrange,
    as float32: what the env scales targets by and MuJoCo clamps ctrl to); per body the MJCF's
    centre of mass, inertia and collider friction; the episode rules; the frames' meanings."""
    from physanim_jax.env.observations import FRAMES
    from physanim_jax.export.sidecar import explicit_dt_bound

    _, side, _, _ = exported
    m = mujoco.MjModel.from_xml_string(side["ragdoll"]["mjcf"])
    for h, a in enumerate(side["action"]["layout"]):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, a["joint"])
        assert (a["qpos_index"], a["qvel_index"]) == (int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j]))
        assert a["armature"] == float(m.dof_armature[a["qvel_index"]]) > 0
        lo, hi = np.asarray(m.actuator_ctrlrange[h], np.float32)
        assert (np.float32(a["lower"]), np.float32(a["upper"])) == (lo, hi) == (env.lower[h], env.upper[h])
        assert a["explicit_dt_bound"] == explicit_dt_bound(a["armature"], a["kp"], a["kd"]) > 0
    for b in side["ragdoll"]["bodies"]:
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b["name"])
        np.testing.assert_allclose(b["com_in_body"], m.body_ipos[i])
        np.testing.assert_allclose(b["inertia_diagonal"], m.body_inertia[i])
        assert b["collider"]["friction"] == pytest.approx(policy.config.ragdoll.friction)
        assert len(b["axes"]) == 3 and b["rig_joints"][-1] == b["name"]
    assert side["physics"]["floor_friction"] == pytest.approx(policy.config.ragdoll.friction)
    for pair in side["ragdoll"]["excluded_pairs"]:
        assert all(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) > 0 for n in pair)
    episode = side["episode"]
    assert episode["max_head_distance"] == policy.config.env.max_head_distance
    assert episode["head_body"] in [b["name"] for b in side["ragdoll"]["bodies"]]
    frames = {row["frame"] for row in side["observation"]["layout"]}
    assert set(side["observation"]["frames"]) == frames and all(side["observation"]["frames"][f] == FRAMES[f] for f in frames)

"""The generated MuJoCo model: colliders, masses, collision filtering, PD gains, actuators,
the MJCF text, a passive fall, and MJX."""

from __future__ import annotations

import copy
import dataclasses
import itertools

import mjcf_precision
import mujoco
import numpy as np
import pytest
from shared_data import DATA

from physanim_jax.geometry import quat
from physanim_jax.ragdoll import RagdollConfig, build_ragdoll, builder
from physanim_jax.ragdoll.mapping import motion_to_qpos

Z = np.array([0.0, 0.0, 1.0])
LIMB_PARTS = ("leg", "arm", "hand", "head", "other")


def world_collider(rd, b):
    """(centre, rotation) of body b's collider in the rest-pose world (before the floor lift)."""
    topo, c = rd.topology, rd.colliders[b]
    j = topo.kept[b]
    return topo.rest_pos[j] + quat.rotate(topo.rest_rot[j], c.pos), quat.mul(topo.rest_rot[j], c.quat)


def is_horizontal_body(rd, b):
    return rd.topology.part[b] in ("root", "spine") and rd.topology.span[b] > 0


def is_leaf_head(rd, b):
    return rd.topology.part[b] == "head" and b not in rd.topology.parent


def body_geoms(model):
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0]


def collide_bits(model, g1, g2):
    return (model.geom_contype[g1] & model.geom_conaffinity[g2]) | (model.geom_contype[g2] & model.geom_conaffinity[g1])


# --- colliders -----------------------------------------------------------------------------------


def test_collider_kinds_match_model(character):
    rd, m = character.ragdoll, character.ragdoll.model
    types = {"capsule": mujoco.mjtGeom.mjGEOM_CAPSULE, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE, "box": mujoco.mjtGeom.mjGEOM_BOX}
    assert m.ngeom == rd.num_bodies + 1  # one collider per body and the floor
    assert m.geom_type[0] == mujoco.mjtGeom.mjGEOM_PLANE and m.geom_bodyid[0] == 0
    for b, c in enumerate(rd.colliders):
        (g,) = [g for g in range(m.ngeom) if m.geom_bodyid[g] == rd.body_ids[b]]
        assert m.geom_type[g] == types[c.kind]
        n = {"capsule": 2, "sphere": 1, "box": 3}[c.kind]
        np.testing.assert_allclose(m.geom_size[g, :n], c.size[:n], rtol=mjcf_precision.RTOL)
        if rd.topology.part[b] == "foot":
            assert c.kind == "box", rd.body_names[b]
        else:
            assert c.kind in ("capsule", "sphere"), rd.body_names[b]


def limb_bones(rd):
    """(body, rest joint position, tip, bone length) of every limb body."""
    topo = rd.topology
    for b in range(rd.num_bodies):
        if topo.part[b] in LIMB_PARTS:
            start, end = topo.rest_pos[topo.kept[b]], topo.tip[b]
            yield b, start, end, np.linalg.norm(end - start)


def test_limb_capsules_run_from_joint_to_tip(character):
    """Total length (caps included) = the joint-to-tip distance; shorter than its caps: a sphere."""
    rd = character.ragdoll
    n_capsules = 0
    for b, start, end, length in limb_bones(rd):
        c = rd.colliders[b]
        centre, rot = world_collider(rd, b)
        np.testing.assert_allclose(centre, 0.5 * (start + end), atol=1e-9)
        r = c.size[0]
        if c.kind == "capsule":
            n_capsules += 1
            assert 2 * c.size[1] + 2 * r == pytest.approx(length, abs=1e-9), rd.body_names[b]
            axis = quat.rotate(rot, Z)
            assert abs(np.dot(axis, (end - start) / length)) == pytest.approx(1.0, abs=1e-9)
        else:
            assert c.kind == "sphere"
            assert length <= 2 * r + 1e-6, rd.body_names[b]
    assert n_capsules >= 8  # upper/lower arms and legs at least


@pytest.mark.parametrize(
    "config",
    [
        {},
        {"radius_fraction": 0.1, "min_radius": 0.045},
        {"radius_rule": "fixed", "radius": 0.04},
        {"radius_rule": "fixed", "radius": 0.01, "min_radius": 0.02},
    ],
    ids=["default", "fraction", "fixed", "fixed-below-min"],
)
def test_radius_rule(cmu, config):
    rd = cmu.build(**config)
    cfg, topo = rd.config, rd.topology
    checked = 0
    for b, _, _, length in limb_bones(rd):
        rule = cfg.radius if cfg.radius_rule == "fixed" else cfg.radius_fraction * length
        expected = max(rule, cfg.min_radius)
        r = rd.colliders[b].size[0]
        if is_leaf_head(rd, b):
            assert r == pytest.approx(max(expected, cfg.head_radius_fraction * topo.height), rel=1e-12)
        else:
            assert r == pytest.approx(expected, rel=1e-12), rd.body_names[b]
            checked += 1
    assert checked >= 10
    if cfg.radius_rule == "fixed":
        limbs = [b for b in range(rd.num_bodies) if topo.part[b] in LIMB_PARTS and not is_leaf_head(rd, b)]
        radii = {round(rd.colliders[b].size[0], 12) for b in limbs}
        assert radii == {round(max(cfg.radius, cfg.min_radius), 12)}


def test_spine_and_hip_colliders_are_horizontal_and_span_the_shoulders(character):
    rd = character.ragdoll
    topo = rd.topology
    spine = [b for b, p in enumerate(topo.part) if p == "spine"]
    chest = spine[-1]
    arms = [c for c in range(rd.num_bodies) if topo.parent[c] == chest and topo.part[c] == "arm"]
    hips = [c for c in range(rd.num_bodies) if topo.parent[c] == 0 and topo.part[c] == "leg"]
    assert len(arms) == 2 and len(hips) == 2
    shoulders = topo.rest_pos[topo.kept[arms]]
    hip_joints = topo.rest_pos[topo.kept[hips]]
    shoulder_span = np.linalg.norm(shoulders[0] - shoulders[1])
    hip_span = np.linalg.norm(hip_joints[0] - hip_joints[1]) * rd.config.hip_span_factor
    assert topo.span[0] == pytest.approx(hip_span)
    horizontal = [0] + spine
    n_capsules = 0
    for b in horizontal:
        assert is_horizontal_body(rd, b), rd.body_names[b]
        span, lateral = topo.span[b], topo.lateral[b]
        if b != 0:
            assert span == pytest.approx(shoulder_span)
        c = rd.colliders[b]
        centre, rot = world_collider(rd, b)
        r = c.size[0]
        if c.kind == "capsule":
            n_capsules += 1
            axis = quat.rotate(rot, Z)
            assert abs(axis[2]) < 0.1, (rd.body_names[b], axis)  # horizontal in the rest pose
            assert abs(np.dot(axis, lateral)) == pytest.approx(1.0, abs=1e-9)  # along the shoulder/hip line
            extent = c.size[1] + r
            assert 2 * extent == pytest.approx(max(span, 2 * r), abs=1e-9)
        else:  # a capsule whose radius covers its span degenerates into a sphere
            assert c.kind == "sphere" and 2 * r >= span - 1e-9
            extent = r
        if b != 0:  # the shoulder joints lie within the capsule's length (it is centred on the
            # spine, not on the shoulders: CMU's left shoulder is 9 mm further out than the right)
            assert np.all(np.abs((shoulders - centre) @ lateral) <= extent + 0.02)
    assert n_capsules >= 2


def test_feet_are_boxes_hanging_from_the_joint(character):
    rd = character.ragdoll
    topo, cfg = rd.topology, rd.config
    feet = [b for b, p in enumerate(topo.part) if p == "foot"]
    assert len(feet) >= 2
    for b in feet:
        c = rd.colliders[b]
        assert c.kind == "box"
        centre, rot = world_collider(rd, b)
        m = quat.to_matrix(rot)
        np.testing.assert_allclose(m[:, 2], Z, atol=1e-9)  # upright box, rotated about z only
        top = centre[2] + c.size[2]
        assert top == pytest.approx(topo.rest_pos[topo.kept[b], 2], abs=1e-9)  # the joint is at its top
        assert 2 * c.size[1] == pytest.approx(cfg.foot_width_fraction * topo.height)
        assert 2 * c.size[0] >= cfg.min_foot_length_fraction * topo.height - 1e-9
        # The box reaches down to the sole of the rest pose.
        assert centre[2] - c.size[2] <= topo.ground_z + 1e-9


@pytest.mark.parametrize(
    "name", ["cmu", "deepmimic", "cesium"]
)
def test_rest_pose_stands_on_the_floor(request, name):
    """qpos0 is the rest pose lifted so that its lowest point is at z = 0 (`builder.py`: body pos =
    rest - ground_z), so no collider should start more than 5 mm inside the floor. But
    `topology.ground_z` is the lowest *joint or tip*, while the foot boxes are made at least
    `foot_height_fraction * height` (heel) / `min_foot_height` (toe) tall below their joint: at
    qpos0 the CMU feet sink 2.3-2.9 cm and the DeepMimic feet 4.1 cm into the floor."""
    rd = request.getfixturevalue(name).ragdoll
    data = mujoco.MjData(rd.model)
    mujoco.mj_forward(rd.model, data)
    floor_depth = [-data.contact[i].dist for i in range(data.ncon) if 0 in data.contact[i].geom]
    assert max(floor_depth, default=0.0) < 0.005, f"deepest foot penetration {max(floor_depth):.4f} m"


def test_horizontal_colliders_survive_unmerged_helpers(cmu):
    rd = cmu.build(merge_length=0.0)
    topo = rd.topology
    assert topo.span[0] > 0.15  # the hip line, like the default build's 0.22 m
    assert rd.colliders[0].kind == "capsule"
    assert rd.colliders[0].size[0] > 0.05
    for b, p in enumerate(topo.part):
        if p == "spine":
            assert topo.span[b] > 0.25, rd.body_names[b]


# --- mass ----------------------------------------------------------------------------------------


def test_feet_from_stance_lie_flat_in_the_stance_pose(cmu):
    """With `feet_from_stance`, each foot box's sole faces the stance up axis (not the rest pose's)."""
    rd = cmu.build(feet_from_stance=True)
    up = builder.stance_up(cmu.rig, rd.topology, cmu.motions)
    assert set(up) == {b for b, p in enumerate(rd.topology.part) if p == "foot"}
    for b, axis in up.items():
        j = rd.topology.kept[b]
        sole_normal = quat.rotate(quat.mul(rd.topology.rest_rot[j], rd.colliders[b].quat), np.array([0.0, 0.0, 1.0]))
        np.testing.assert_allclose(sole_normal, axis, atol=1e-9)
    flat = cmu.ragdoll.colliders[cmu.body("LeftAnkle")]
    assert not np.allclose(rd.colliders[cmu.body("LeftAnkle")].quat, flat.quat)  # the CMU T-pose foot is not its stance


def test_collider_volume_formulas():
    cap = builder.Collider("capsule", np.zeros(3), quat.IDENTITY, np.array([0.1, 0.3, 0.0]))
    sph = builder.Collider("sphere", np.zeros(3), quat.IDENTITY, np.array([0.1, 0.0, 0.0]))
    box = builder.Collider("box", np.zeros(3), quat.IDENTITY, np.array([0.1, 0.2, 0.3]))
    assert cap.volume == pytest.approx(np.pi * 0.01 * 0.6 + 4 / 3 * np.pi * 0.001)
    assert sph.volume == pytest.approx(4 / 3 * np.pi * 0.001)
    assert box.volume == pytest.approx(0.2 * 0.4 * 0.6)


def test_mass_is_density_times_collider_volume(character):
    rd = character.ragdoll
    volumes = np.array([c.volume for c in rd.colliders])
    np.testing.assert_allclose(rd.model.body_mass[rd.body_ids], 1000.0 * volumes, rtol=mjcf_precision.VOLUME_RTOL)
    assert rd.model.body_mass[0] == 0.0
    half = character.build(density=500.0)
    np.testing.assert_allclose(half.body_masses, 0.5 * rd.body_masses, rtol=1e-9)


def test_extremities_weigh_more_than_a_placeholder(character):
    """Hands, head and toes get real masses, not the original code's 0.1 kg placeholder."""
    rd = character.ragdoll
    topo = rd.topology
    leaves = [b for b in range(rd.num_bodies) if b not in topo.parent]
    for b in range(rd.num_bodies):
        if topo.part[b] in ("hand", "head") or (topo.part[b] == "foot" and b in leaves):
            assert rd.body_masses[b] > 0.1, (rd.body_names[b], rd.body_masses[b])


@pytest.mark.parametrize("name", ["cmu", "deepmimic"])
def test_adult_total_mass(request, name):
    rd = request.getfixturevalue(name).ragdoll
    assert 40.0 <= rd.total_mass <= 120.0
    assert rd.total_mass == pytest.approx(rd.model.body_subtreemass[rd.body_ids[0]])


def test_cesium_mass_scales_like_a_human(cesium):
    rd = cesium.ragdoll
    height = rd.topology.height
    assert 1.1 < height < 1.35  # a small character
    assert 25.0 <= rd.total_mass <= 32.0  # ~28.5 kg
    assert 10.0 <= rd.total_mass / height**3 <= 25.0  # humans: ~12-17 kg/m^3


# --- collision filtering -------------------------------------------------------------------------


def test_default_no_self_collision_floor_collides(character):
    m = character.ragdoll.model
    geoms = body_geoms(m)
    assert len(geoms) == character.ragdoll.num_bodies
    for g1, g2 in itertools.combinations(geoms, 2):
        assert collide_bits(m, g1, g2) == 0
    for g in geoms:
        assert collide_bits(m, 0, g) != 0
    # In practice: from the first clip frame, every contact is with the floor.
    data = mujoco.MjData(m)
    data.qpos[:] = motion_to_qpos(character.ragdoll, character.motions[0])[0]
    mujoco.mj_forward(m, data)
    assert data.ncon > 0
    assert all(0 in data.contact[i].geom for i in range(data.ncon))


def excluded_pairs(model):
    return {frozenset((int(s) >> 16, int(s) & 0xFFFF)) for s in model.exclude_signature}  # (body1 << 16) + body2


def test_self_collision_excludes_every_parent_child_pair(character):
    rd = character.build(self_collision=True)
    m = rd.model
    geoms = body_geoms(m)
    for g1, g2 in itertools.combinations(geoms, 2):
        assert collide_bits(m, g1, g2) != 0
    for g in geoms:
        assert collide_bits(m, 0, g) != 0
    parent_child = {frozenset((int(rd.body_ids[rd.topology.parent[b]]), int(rd.body_ids[b]))) for b in range(1, rd.num_bodies)}
    # Parent/child always, plus the pairs that touch in the rest pose (wide torso colliders).
    excluded = excluded_pairs(m)
    assert parent_child <= excluded
    data0 = mujoco.MjData(m)
    for pair in excluded - parent_child:
        a, b = sorted(pair)
        assert int(m.body_parentid[b]) != a
    mujoco.mj_forward(m, data0)
    assert all(0 in data0.contact[i].geom for i in range(data0.ncon))
    # The exclusions alone keep touching parent/child colliders apart: switch off MuJoCo's own
    # parent filter and collide the rest pose and some clip frames.
    m2 = copy.deepcopy(m)
    m2.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_FILTERPARENT
    data = mujoco.MjData(m2)
    qpos = motion_to_qpos(rd, character.motions[0])
    body_pairs = set()
    for q in [m2.qpos0] + list(qpos[:: max(1, len(qpos) // 5)]):
        data.qpos[:] = q
        mujoco.mj_forward(m2, data)
        for i in range(data.ncon):
            g1, g2 = data.contact[i].geom
            body_pairs.add(frozenset((int(m2.geom_bodyid[g1]), int(m2.geom_bodyid[g2]))))
    assert not (body_pairs & parent_child)
    # Without the exclusions the same poses do collide parent with child (the test can see them).
    no_excl = copy.deepcopy(m2)
    no_excl.exclude_signature[:] = 0  # every entry now names the pair (world, world)
    d2 = mujoco.MjData(no_excl)
    mujoco.mj_forward(no_excl, d2)
    pairs = (d2.contact[i].geom for i in range(d2.ncon))
    seen = {frozenset((int(no_excl.geom_bodyid[a]), int(no_excl.geom_bodyid[b]))) for a, b in pairs}
    assert seen & parent_child


@pytest.mark.parametrize(
    "name",
    [
        "cmu",
        "deepmimic",
        "cesium",
    ],
)
def test_self_collision_rest_pose_is_not_interpenetrating(request, name):
    """Only parent/child pairs are excluded, but the wide torso colliders reach grandchildren:
    the rest pose of a self-colliding ragdoll starts deep in self-contact."""
    rd = request.getfixturevalue(name).build(self_collision=True)
    data = mujoco.MjData(rd.model)
    mujoco.mj_forward(rd.model, data)
    depth = [-data.contact[i].dist for i in range(data.ncon) if 0 not in data.contact[i].geom]
    assert max(depth, default=0.0) < 0.01


# --- gains and actuators -------------------------------------------------------------------------


def test_gain_ratio_and_force_limits(character):
    rd = character.ragdoll
    cfg = rd.config
    np.testing.assert_allclose(rd.kd / rd.kp, 2 * cfg.zeta / cfg.omega, rtol=1e-12)
    assert np.all(rd.kp >= cfg.omega**2 * cfg.min_inertia * (1 - 1e-12))
    cap = cfg.torque_cap_fraction * rd.total_mass * 9.81 * rd.topology.extent
    assert np.all(rd.force_limit > 0) and np.all(rd.force_limit <= cap * (1 + mjcf_precision.VOLUME_RTOL))
    np.testing.assert_allclose(rd.force_limit, np.minimum(rd.kp * cfg.max_torque_angle, cap), rtol=mjcf_precision.VOLUME_RTOL)


def cfg_cap(rd):
    return rd.config.torque_cap_fraction * rd.total_mass * 9.81 * rd.topology.extent


def test_gains_scale_with_omega_and_zeta(cmu):
    base = cmu.build(min_stiffness_fraction=0.0)  # the stiffness floor does not scale with omega
    soft = cmu.build(omega=20.0, zeta=0.5, min_stiffness_fraction=0.0)
    np.testing.assert_allclose(soft.kp, base.kp * 0.25, rtol=1e-9)
    np.testing.assert_allclose(soft.kd, base.kd * 0.25, rtol=1e-9)
    assert np.any(base.force_limit < cfg_cap(base))  # the paper's rule leaves weak hinges under the cap
    capped = cmu.build(torque_cap_fraction=0.01)
    cap = 0.01 * capped.total_mass * 9.81 * capped.topology.extent
    np.testing.assert_allclose(capped.force_limit, cap, rtol=mjcf_precision.VOLUME_RTOL)


def test_gain_inertia_is_the_subtree_inertia_about_the_axis(character):
    """I (kp = omega^2 I) is the rest-pose moment of inertia about the hinge axis of everything the
    hinge moves: exactly the hinge's diagonal entry of MuJoCo's joint-space inertia matrix, less
    the armature."""
    rd = character.ragdoll
    m = rd.model
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, data, full)
    inertia = np.diag(full)[rd.dof_adr] - m.dof_armature[rd.dof_adr]
    cfg = rd.config
    floor = cfg.min_stiffness_fraction * rd.total_mass * 9.81 * data.subtree_com[rd.body_ids[0], 2]
    expected = np.maximum(cfg.omega**2 * np.maximum(inertia, cfg.min_inertia), floor)
    np.testing.assert_allclose(rd.kp, expected, rtol=mjcf_precision.RTOL)
    assert np.isclose(rd.kp.min(), floor, rtol=mjcf_precision.VOLUME_RTOL)  # distal hinges (ankles, wrists) sit on the floor


def test_stiffness_floor_scales_with_the_character(cmu):
    """M g h_COM: the stiffness that holds the body upright about an ankle; 0 is the paper's rule."""
    paper = cmu.build(min_stiffness_fraction=0.0)
    assert paper.kp.min() == pytest.approx(paper.config.omega**2 * paper.config.min_inertia)
    heavy = build_ragdoll(cmu.rig, cmu.motions, RagdollConfig(density=2000.0))
    assert heavy.kp.min() == pytest.approx(2.0 * cmu.ragdoll.kp.min(), rel=1e-6)
    assert cmu.ragdoll.kp.min() > 250.0  # the 160 N m/rad ankles could not stand


def _diverged_rollouts(rd, rollouts: int = 6, steps: int = 240) -> int:
    """Rollouts (of `rollouts`) in which MuJoCo flags an unstable acceleration while every servo
    jumps to a random target across its whole range every 4 steps (a policy exploring)."""
    m = rd.model
    data = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    diverged = 0
    for _ in range(rollouts):
        mujoco.mj_resetData(m, data)
        data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number = 0
        for t in range(steps):
            if t % 4 == 0:
                data.ctrl[:] = rng.uniform(rd.lower, rd.upper)
            mujoco.mj_step(m, data)
            if data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:
                diverged += 1
                break
    return diverged


def test_servo_armature_bounds_every_servo_frequency(character):
    """armature >= kp (dt / max_servo_omega_dt)^2 on every hinge, so random full-range targets
    never blow the simulation up at the ragdoll's timestep."""
    rd = character.ragdoll
    cfg = rd.config
    armature = rd.model.dof_armature[rd.dof_adr]
    np.testing.assert_allclose(armature, np.maximum(cfg.armature, rd.kp * (cfg.timestep / cfg.max_servo_omega_dt) ** 2), rtol=mjcf_precision.RTOL)
    assert rd.model.opt.timestep == cfg.timestep
    assert _diverged_rollouts(rd) == 0


def test_without_servo_armature_light_bodies_diverge(cmu):
    """The rule is what holds the CMU walk together: with the armature floor alone, the same
    random targets blow it up (light clavicle, hip-joint and toe bodies between stiff servos)."""
    assert _diverged_rollouts(cmu.build(max_servo_omega_dt=1e6)) >= 3


def test_a_rig_lying_flat_builds_a_loadable_stable_ragdoll():
    """skinnedArm is modelled lying flat (height ~1e-17 m): its size rules use the rest pose's
    extent, so the force limit is a usable fraction of M g extent, not 1e-17 N m that MuJoCo's
    XML parser refuses; its MJCF loads and random targets keep it finite."""
    from physanim_jax.rig import load

    rig, motions = load(DATA / "usd" / "skinnedArm.usda")
    rd = build_ragdoll(rig, motions)
    assert rd.topology.height < 1e-6 < rd.topology.extent
    assert np.all(rd.force_limit >= 0.01 * rd.total_mass * 9.81 * rd.topology.extent)
    model = mujoco.MjModel.from_xml_string(rd.xml)
    assert model.nu == rd.num_dof
    assert _diverged_rollouts(rd, rollouts=3, steps=120) == 0


def test_the_env_steps_at_the_ragdolls_own_timestep(cmu):
    """One physics timestep: the ragdoll's (in its MJCF, sized into its armature); the env's
    control step is `substeps` of it."""
    from physanim_jax.env import DReConEnv, EnvConfig

    env = DReConEnv(cmu.ragdoll, cmu.motions, EnvConfig(substeps=3))
    dt = cmu.ragdoll.config.timestep
    assert env.physics_dt == dt == env.model.opt.timestep
    # Its MJCF states it too, to the six significant digits MuJoCo's XML writer keeps.
    assert mujoco.MjModel.from_xml_string(cmu.ragdoll.xml).opt.timestep == pytest.approx(dt, rel=1e-6)
    assert env.control_dt == pytest.approx(3 * dt, rel=1e-12)


def test_actuators_drive_their_hinges(character):
    rd = character.ragdoll
    m = rd.model
    assert m.nu == rd.num_dof == len(rd.kp) == len(rd.hinge_names)
    for h, name in enumerate(rd.hinge_names):
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert jid >= 0
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, h) == name
        assert m.actuator_trntype[h] == mujoco.mjtTrn.mjTRN_JOINT
        assert m.actuator_trnid[h, 0] == jid
        assert m.jnt_bodyid[jid] == rd.body_ids[rd.hinge_body[h]]
        assert m.jnt_qposadr[jid] == rd.qpos_adr[h] and m.jnt_dofadr[jid] == rd.dof_adr[h]
        np.testing.assert_allclose(m.actuator_ctrlrange[h], m.jnt_range[jid], atol=mjcf_precision.ATOL_M)
        np.testing.assert_allclose(m.actuator_forcerange[h], [-rd.force_limit[h], rd.force_limit[h]], rtol=mjcf_precision.RTOL)
    assert m.actuator_ctrllimited.all() and m.actuator_forcelimited.all()
    # Position servos: force = kp (ctrl - q) - kd qdot.
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], rd.kp, rtol=mjcf_precision.RTOL)
    np.testing.assert_allclose(m.actuator_biasprm[:, :3], np.stack([0 * rd.kp, -rd.kp, -rd.kd], axis=-1), rtol=mjcf_precision.RTOL)
    # ...checked in the simulator, at rest (q = 0, qdot = 0): force = kp * ctrl, the target clamped
    # to the hinge's range (which need not hold the rest angle 0) and the force to its limit.
    data = mujoco.MjData(m)
    data.ctrl[:] = 0.1
    mujoco.mj_forward(m, data)
    target = np.clip(0.1, rd.lower, rd.upper)
    np.testing.assert_allclose(data.actuator_force, np.clip(rd.kp * target, -rd.force_limit, rd.force_limit), rtol=mjcf_precision.RTOL)


def test_mjcf_text_compiles_to_the_same_model(character):
    rd = character.ragdoll
    m, m2 = rd.model, mujoco.MjModel.from_xml_string(rd.xml)
    for field in ("nbody", "njnt", "nq", "nv", "nu", "ngeom", "nexclude"):
        assert getattr(m2, field) == getattr(m, field), field
    np.testing.assert_array_equal(m2.body_parentid, m.body_parentid)
    np.testing.assert_array_equal(m2.geom_type, m.geom_type)
    np.testing.assert_allclose(m2.body_mass, m.body_mass, rtol=1e-4)  # the MJCF prints ~6 digits
    np.testing.assert_allclose(m2.jnt_range, m.jnt_range, atol=1e-5)
    np.testing.assert_allclose(m2.actuator_gainprm[:, 0], m.actuator_gainprm[:, 0], rtol=1e-4)
    np.testing.assert_allclose(m2.body_pos, m.body_pos, atol=1e-5)
    assert m2.opt.timestep == pytest.approx(m.opt.timestep, rel=1e-5) and m2.opt.integrator == m.opt.integrator


# --- simulation ----------------------------------------------------------------------------------


def test_passive_ragdoll_falls_and_lies_on_the_floor(character):
    rd = character.ragdoll
    m = copy.deepcopy(rd.model)
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_ACTUATION
    data = mujoco.MjData(m)
    data.qpos[:] = motion_to_qpos(rd, character.motions[0])[0]
    mujoco.mj_forward(m, data)
    start_height = data.xpos[rd.body_ids, 2].max()
    assert start_height > 1.0  # standing
    for _ in range(int(round(2.0 / m.opt.timestep))):
        mujoco.mj_step(m, data)
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    assert data.qpos[2] < 0.35
    assert data.xpos[rd.body_ids, 2].max() < 0.5
    assert data.geom_xpos[1:, 2].min() > -0.05


@pytest.fixture(scope="module")
def mjx_deepmimic(deepmimic, cmu, cesium):
    """Every character converts to MJX; DeepMimic's model and one jitted `mjx.step`, compiled once
    for the tests below (same shapes, so no recompilation)."""
    import jax
    from mujoco import mjx

    for ch in (cmu, cesium):
        mjx.put_model(ch.ragdoll.model)
    rd = deepmimic.ragdoll
    mx = mjx.put_model(rd.model)
    step = jax.jit(mjx.step)

    def compare(lift: float, push: float):
        """One step from the first clip frame, root raised by `lift`, servo targets `push` rad off:
        (MJX qpos, MJX qvel, C data)."""
        q0 = motion_to_qpos(rd, deepmimic.motions[0])[0]
        data = mujoco.MjData(rd.model)
        data.qpos[:] = q0
        data.qpos[2] += lift
        data.ctrl[:] = q0[rd.qpos_adr] + push
        mujoco.mj_forward(rd.model, data)
        dx = step(mx, mjx.put_data(rd.model, data))
        mujoco.mj_step(rd.model, data)
        return np.asarray(dx.qpos), np.asarray(dx.qvel), data

    return rd, compare


def test_mjx_step_matches_mujoco(mjx_deepmimic):
    """In the air (no contact) with the servos pushing (below their force limits), one MJX step
    equals one C step to float32 precision."""
    rd, compare = mjx_deepmimic
    qpos, qvel, data = compare(lift=0.3, push=0.01)
    assert np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))
    assert np.all(np.abs(data.actuator_force) < rd.force_limit)  # no servo saturates
    assert np.abs(data.qvel[6:]).max() > 0.01  # the servos moved the joints: the comparison means something
    np.testing.assert_allclose(qpos, data.qpos, atol=1e-4)
    np.testing.assert_allclose(qvel, data.qvel, atol=1e-3)


def test_mjx_step_with_foot_contact_is_finite(mjx_deepmimic):
    """On the floor (the first frame has one foot box 1.7 cm deep): MJX 3.17 makes one contact for
    the tilted box where C makes two, so the two agree only loosely after one step."""
    _rd, compare = mjx_deepmimic
    qpos, qvel, data = compare(lift=0.0, push=0.0)
    assert data.ncon > 0
    assert np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))
    np.testing.assert_allclose(qpos, data.qpos, atol=5e-3)


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="implicitfast + force-limited servos (builder.py): C MuJoCo 4.0.1 drops the kv derivative of a "
    "force-clamped actuator, MJX 3.17 keeps it, so MJX and C disagree whenever a servo saturates",
)
def test_mjx_step_matches_mujoco_with_saturated_servos(mjx_deepmimic):
    rd, compare = mjx_deepmimic
    _qpos, qvel, data = compare(lift=0.3, push=0.05)
    assert np.any(np.abs(data.actuator_force) >= rd.force_limit * (1 - 1e-9))  # some servo saturates
    np.testing.assert_allclose(qvel, data.qvel, atol=1e-3)


def test_a_ragdoll_mujoco_refuses_is_one_line_naming_the_file(cmu):
    """An offset of 1e300 m (the importers refuse it; built in code here) makes NaN collider
    sizes: MuJoCo's multi-line compile error comes back as one line naming the file."""
    from physanim_jax.rig import RigImportError

    offsets = cmu.rig.offsets.copy()
    offsets[1, 0] = 1e300
    with pytest.raises(RigImportError) as e, np.errstate(all="ignore"):
        build_ragdoll(dataclasses.replace(cmu.rig, offsets=offsets), cmu.motions)
    assert cmu.rig.source in str(e.value) and "MuJoCo refuses" in str(e.value) and "\n" not in str(e.value)


def test_a_joint_named_like_the_floor_builds(cmu):
    """Body geoms take their joints' names; the floor's steps aside rather than repeat one."""
    names = list(cmu.rig.joint_names)
    names[0] = builder.FLOOR
    rd = build_ragdoll(dataclasses.replace(cmu.rig, joint_names=tuple(names)), cmu.motions)
    assert mujoco.MjModel.from_xml_string(rd.xml).geom(builder.FLOOR + "_").type == mujoco.mjtGeom.mjGEOM_PLANE

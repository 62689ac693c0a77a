"""Which rig joints become bodies: pruning, merging, hierarchy, parts and observed bodies."""

from __future__ import annotations

import mjcf_precision
import mujoco
import numpy as np
import pytest

from physanim_jax.geometry import quat
from physanim_jax.ragdoll.config import DEFAULT_PRUNE

CMU_FINGERS = ("LFingers", "LThumb", "RFingers", "RThumb")
CMU_HELPERS = ("LHipJoint", "RHipJoint", "lowerback", "lowerneck", "LeftCollar", "RightCollar", "lhand", "rhand")
CMU_BODIES = (
    "Hips", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "RightHip", "RightKnee", "RightAnkle", "RightToe",
    "Chest", "Chest2", "Neck", "Head", "LeftShoulder", "LeftElbow", "LeftWrist", "RightShoulder", "RightElbow", "RightWrist",
)  # fmt: skip


def nearest_kept_ancestor(rig, kept_set, j):
    a = rig.parents[j]
    while a >= 0 and a not in kept_set:
        a = rig.parents[a]
    return a


# --- CMU -----------------------------------------------------------------------------------------


def test_cmu_fingers_pruned_helpers_merged_19_bodies(cmu):
    rd, rig = cmu.ragdoll, cmu.rig
    # The helpers really are zero-length in this file (so merging them is the rule, not luck).
    rest_pos, _ = rig.rest_pose()
    for name in CMU_HELPERS:
        j = rig.index(name)
        assert np.linalg.norm(rest_pos[j] - rest_pos[rig.parents[j]]) < 1e-9, name
    assert rd.num_bodies == 19
    assert rd.body_names == CMU_BODIES
    for name in CMU_FINGERS + CMU_HELPERS:
        assert name not in rd.body_names
        assert rd.joint_body[rig.index(name)] == -1
    np.testing.assert_array_equal(rd.joint_body[rd.topology.kept], np.arange(19))
    # One MuJoCo body per kept joint (plus the world).
    assert rd.model.nbody == 20
    assert [mujoco.mj_id2name(rd.model, mujoco.mjtObj.mjOBJ_BODY, int(i)) for i in rd.body_ids] == list(CMU_BODIES)


def test_cmu_merged_helpers_fold_into_their_child_body(cmu):
    rd, rig = cmu.ragdoll, cmu.rig
    chains = {rd.body_names[b]: tuple(rig.joint_names[j] for j in c) for b, c in enumerate(rd.topology.chain)}
    assert chains["LeftHip"] == ("LHipJoint", "LeftHip")
    assert chains["RightHip"] == ("RHipJoint", "RightHip")
    assert chains["Chest"] == ("lowerback", "Chest")
    assert chains["Neck"] == ("lowerneck", "Neck")
    assert chains["LeftShoulder"] == ("LeftCollar", "LeftShoulder")
    assert chains["RightShoulder"] == ("RightCollar", "RightShoulder")
    assert chains["Hips"] == ("Hips",) and chains["LeftKnee"] == ("LeftKnee",)


def test_body_hierarchy_follows_the_rig(character):
    """Each body's parent body is its nearest kept rig ancestor, in the topology and in MuJoCo."""
    rd, rig = character.ragdoll, character.rig
    topo = rd.topology
    kept = [int(j) for j in topo.kept]
    kept_set = set(kept)
    assert kept[0] == 0 and topo.parent[0] == -1
    assert rd.model.body_parentid[rd.body_ids[0]] == 0  # the root hangs from the world
    for b in range(1, len(kept)):
        anc = nearest_kept_ancestor(rig, kept_set, kept[b])
        assert anc >= 0
        assert kept[topo.parent[b]] == anc, rd.body_names[b]
        assert rd.model.body_parentid[rd.body_ids[b]] == rd.body_ids[topo.parent[b]], rd.body_names[b]
        # The chain is exactly the unkept joints between the parent body and this one.
        chain, j = [], kept[b]
        while j != anc:
            chain.insert(0, j)
            j = rig.parents[j]
        assert tuple(chain) == topo.chain[b]


def test_bodies_sit_at_their_rig_joints_at_rest(character):
    """One body per kept joint, placed at the joint: MuJoCo's qpos0 is the rest pose, lifted so its
    lowest collider point is at z = 0, with the joints' orientations."""
    rd = character.ragdoll
    topo = rd.topology
    data = mujoco.MjData(rd.model)
    mujoco.mj_kinematics(rd.model, data)
    shift = data.xpos[rd.body_ids] - topo.rest_pos[topo.kept]
    np.testing.assert_allclose(shift[:, :2], 0.0, atol=mjcf_precision.ATOL_M)
    np.testing.assert_allclose(shift[:, 2], shift[0, 2], atol=mjcf_precision.ATOL_M)  # one vertical lift for all
    lowest = min(c.lowest_z(data.xpos[i], data.xquat[i]) for c, i in zip(rd.colliders, rd.body_ids))
    assert abs(lowest) < mjcf_precision.ATOL_M
    angle = quat.angle(quat.mul(quat.conj(data.xquat[rd.body_ids]), topo.rest_rot[topo.kept]))
    assert angle.max() < mjcf_precision.ATOL_M


def test_cmu_parts(cmu):
    rd = cmu.ragdoll
    part = dict(zip(rd.body_names, rd.topology.part))
    assert part["Hips"] == "root"
    assert [n for n, p in part.items() if p == "spine"] == ["Chest", "Chest2"]
    for n in ("LeftToe", "RightToe", "LeftAnkle", "RightAnkle"):
        assert part[n] == "foot", n
    for n in ("LeftHip", "LeftKnee", "RightHip", "RightKnee"):
        assert part[n] == "leg", n
    assert part["LeftWrist"] == part["RightWrist"] == "hand"
    for n in ("LeftShoulder", "LeftElbow", "RightShoulder", "RightElbow"):
        assert part[n] == "arm", n
    assert part["Head"] == "head" and part["Neck"] == "head"


def test_cmu_observed_bodies(cmu):
    rd = cmu.ragdoll
    observed = {rd.body_names[b] for b in rd.observed_bodies}
    assert observed == {"Hips", "LeftWrist", "RightWrist", "LeftToe", "RightToe", "Head"}
    assert len(rd.observed_bodies) == 6


def test_observed_bodies_are_root_hands_feet_head(character):
    rd = character.ragdoll
    parts = [rd.topology.part[b] for b in rd.observed_bodies]
    assert sorted(parts) == ["foot", "foot", "hand", "hand", "head", "root"]


def test_cmu_prune_empty_keeps_fingers(cmu):
    rd = cmu.build(prune=())
    names = rd.body_names
    assert "LFingers" in names and "RFingers" in names
    # The thumbs have zero length in this file: they are helpers, merged by `merge_length`.
    assert "LThumb" not in names and "RThumb" not in names
    assert rd.num_bodies == 21
    # The fingers now end the arm, so they, not the wrists, are its hands.
    part = dict(zip(names, rd.topology.part))
    assert part["LFingers"] == part["RFingers"] == "hand" and part["LeftWrist"] == "arm"
    # Nothing pruned and nothing merged: every rig joint is a body.
    assert cmu.build(prune=(), merge_length=0.0).num_bodies == cmu.rig.num_joints


def test_cmu_keep_overrides_merge(cmu):
    rd = cmu.build(keep=("lhand",))
    assert "lhand" in rd.body_names and "rhand" not in rd.body_names
    assert rd.num_bodies == 20
    b = rd.body_names.index("lhand")
    assert rd.body_names[rd.topology.parent[b]] == "LeftWrist"


def test_cmu_merge_length_zero_keeps_helpers(cmu):
    rd = cmu.build(merge_length=0.0)
    for name in CMU_HELPERS:
        assert name in rd.body_names, name
    for name in CMU_FINGERS:
        assert name not in rd.body_names, name
    assert rd.num_bodies == 19 + len(CMU_HELPERS)
    part = dict(zip(rd.body_names, rd.topology.part))
    assert part["Hips"] == "root" and part["lowerback"] == "spine" and part["LHipJoint"] == "leg"


# --- DeepMimic -----------------------------------------------------------------------------------


def test_deepmimic_15_bodies_wrists_without_dof(deepmimic):
    rd = deepmimic.ragdoll
    assert rd.num_bodies == 15 == deepmimic.rig.num_joints
    for name in ("left_wrist", "right_wrist"):
        b = deepmimic.body(name)
        assert not rd.rom.kept[b].any()
        assert b not in rd.hinge_body
        assert rd.model.body_jntnum[rd.body_ids[b]] == 0
        assert rd.topology.part[b] == "hand"
    observed = {rd.body_names[b] for b in rd.observed_bodies}
    assert observed == {"root", "neck", "left_wrist", "right_wrist", "left_ankle", "right_ankle"}


def test_cesium_keeps_every_joint(cesium):
    # No fingers, no helpers: 19 joints, 19 bodies.
    assert cesium.ragdoll.num_bodies == cesium.rig.num_joints == 19


def test_pruning_takes_the_whole_subtree(cmu):
    """A pruned joint takes its descendants with it, whatever their names, and their extent still
    sizes the body above them: prune the left elbow, and the upper arm reaches the finger tips."""
    rd = cmu.build(prune=DEFAULT_PRUNE + (r"^LeftElbow$",))
    for name in ("LeftElbow", "LeftWrist", "lhand", "LFingers", "LThumb"):
        assert name not in rd.body_names, name
    assert "RightElbow" in rd.body_names and "RightWrist" in rd.body_names
    assert rd.num_bodies == 17
    b = rd.body_names.index("LeftShoulder")
    assert rd.topology.part[b] == "hand"  # the arm now ends there
    rig = cmu.rig
    rest_pos, rest_rot = rig.rest_pose()
    f = rig.index("LFingers")
    finger_tip = rest_pos[f] + quat.rotate(rest_rot[f], rig.end_sites[f])
    np.testing.assert_allclose(rd.topology.tip[b], finger_tip, atol=1e-12)
    # Only the joint's own name counts, not an ancestor's: "lhand" alone spares nothing above it.
    rd2 = cmu.build(prune=(r"^lhand$",))
    assert "LFingers" not in rd2.body_names and "LeftWrist" in rd2.body_names and "RFingers" in rd2.body_names


@pytest.mark.parametrize("name", ["cmu", "deepmimic"])
def test_height_and_ground_from_joints_and_end_sites(request, name):
    """Rigs with End Sites: the standing height runs from the lowest to the highest rest point
    (joints and End Sites, the toes' and the head's)."""
    ch = request.getfixturevalue(name)
    rig, topo = ch.rig, ch.ragdoll.topology
    pos, rot = rig.rest_pose()
    ends = np.array([pos[j] + quat.rotate(rot[j], v) for j, v in rig.end_sites.items()])
    z = np.concatenate([pos, ends])[:, 2]
    assert topo.ground_z == pytest.approx(z.min(), abs=1e-12)
    assert topo.height == pytest.approx(np.ptp(z), abs=1e-12)
    assert 1.3 < topo.height < 1.9

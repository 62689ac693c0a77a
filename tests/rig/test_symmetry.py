"""Left/right symmetry and mirrored clips on the real test rigs (DeepMimic, CMU as BVH, FBX and
glTF, CesiumMan as glTF and USDZ), a few naming conventions, and the pipeline's mirrored clips."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from shared_data import DATA

import physanim_jax.rig as rig_api
from physanim_jax.geometry import quat
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig.skeleton import Motion, Rig, motion_fk
from physanim_jax.rig.symmetry import SymmetryError, find_symmetry, mirror_motion, with_mirrors
from physanim_jax.train.config import RigSource, TrainConfig
from physanim_jax.train.loop import load_source

DM = DATA / "deepmimic"
DEEPMIMIC_PAIRS = tuple((f"left_{j}", f"right_{j}") for j in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist"))
CMU_PAIRS = (
    ("LHipJoint", "RHipJoint"), ("LeftHip", "RightHip"), ("LeftKnee", "RightKnee"), ("LeftAnkle", "RightAnkle"),
    ("LeftToe", "RightToe"), ("LeftCollar", "RightCollar"), ("LeftShoulder", "RightShoulder"), ("LeftElbow", "RightElbow"),
    ("LeftWrist", "RightWrist"), ("lhand", "rhand"), ("LFingers", "RFingers"), ("LThumb", "RThumb"),
)  # fmt: skip
# CesiumMan numbers its arms in opposite orders (L__4_ is R's mirror): the arms pair by geometry.
CESIUM_PAIRS = (
    ("Skeleton_arm_joint_L__4_", "Skeleton_arm_joint_R"), ("Skeleton_arm_joint_L__3_", "Skeleton_arm_joint_R__2_"),
    ("Skeleton_arm_joint_L__2_", "Skeleton_arm_joint_R__3_"), ("leg_joint_L_1", "leg_joint_R_1"),
    ("leg_joint_L_2", "leg_joint_R_2"), ("leg_joint_L_3", "leg_joint_R_3"), ("leg_joint_L_5", "leg_joint_R_5"),
)  # fmt: skip
RIGS = {
    "deepmimic": ((DM / "humanoid3d.txt", [DM / "motions" / "walker_turn_left0.txt"]), DEEPMIMIC_PAIRS, (0, 1, 0)),
    "cmu-bvh": ((DATA / "bvh/cmu_131_01_walk.bvh", []), CMU_PAIRS, (1, 0, 0)),
    "cmu-fbx": ((DATA / "fbx/cmu_131_01_walk_blender.fbx", []), CMU_PAIRS, (1, 0, 0)),
    "cmu-gltf": ((DATA / "gltf/cmu_131_01_walk_blender.glb", []), CMU_PAIRS, (1, 0, 0)),
    "cesium-gltf": ((DATA / "gltf/CesiumMan.glb", []), CESIUM_PAIRS, (1, 0, 0)),
    "cesium-usdz": ((DATA / "usd/CesiumMan.usdz", []), CESIUM_PAIRS, (1, 0, 0)),
}


@pytest.fixture(scope="module", params=list(RIGS))
def loaded(request):
    (path, motions), pairs, normal = RIGS[request.param]
    rig, clips = rig_api.load(path, motions)
    return rig, clips, pairs, np.array(normal, float)


@pytest.fixture(scope="module")
def turn():
    """The DeepMimic humanoid turning left by 30 degrees, its symmetry and the mirrored turn."""
    rig, (motion,) = rig_api.load(DM / "humanoid3d.txt", [DM / "motions" / "walker_turn_left0.txt"])
    symmetry = find_symmetry(rig)
    return rig, motion, symmetry, mirror_motion(rig, symmetry, motion)


def same_rotation(a, b, atol=1e-9) -> bool:
    return bool(np.all(np.abs(np.abs(np.sum(a * b, axis=-1)) - 1.0) < atol))


def test_pairs_and_plane_of_each_rig(loaded):
    rig, _, pairs, normal = loaded
    symmetry = find_symmetry(rig)
    assert symmetry.pairs == pairs
    # The plane is vertical and, for these rigs, within 1.5 degrees of a world axis (CMU's
    # skeleton is a little skewed: its right shoulder sits 1.2 cm forward of the left).
    assert symmetry.normal[2] == 0 and np.degrees(np.arccos(symmetry.normal @ normal)) < 1.5
    for a, b in pairs:
        assert symmetry.partner[rig.index(a)] == rig.index(b) and symmetry.partner[rig.index(b)] == rig.index(a)
    unpaired = {n for n in rig.joint_names} - {n for p in pairs for n in p}
    assert all(symmetry.partner[rig.index(n)] == rig.index(n) for n in unpaired)
    assert "plane normal (" in symmetry.describe() and f"{len(pairs)} pairs" in symmetry.describe()


def test_mirror_twice_is_the_clip(loaded):
    rig, clips, _, _ = loaded
    symmetry = find_symmetry(rig)
    once = mirror_motion(rig, symmetry, clips[0])
    twice = mirror_motion(rig, symmetry, once)
    assert once.name == clips[0].name + "_mirror" and (once.fps, once.cyclic, once.source) == (clips[0].fps, clips[0].cyclic, clips[0].source)
    assert same_rotation(twice.rotations, clips[0].rotations)
    np.testing.assert_allclose(twice.translations, clips[0].translations, atol=1e-6)


def test_mirrored_world_poses_are_the_reflection(loaded):
    """Each joint of the mirror is where its partner's reflection is, as far as the rig itself is
    symmetric (CMU's skeleton is off by up to 3.2 cm; DeepMimic's and CesiumMan's by nothing)."""
    rig, clips, _, _ = loaded
    symmetry = find_symmetry(rig)
    pos, _ = motion_fk(rig, clips[0])
    mirrored, _ = motion_fk(rig, mirror_motion(rig, symmetry, clips[0]))
    reflected = (pos - symmetry.point) @ symmetry.reflection.T + symmetry.point
    err = np.linalg.norm(mirrored[:, symmetry.partner] - reflected, axis=-1)
    rest, _ = rig.rest_pose()
    rest_err = np.linalg.norm((rest - symmetry.point) @ symmetry.reflection.T + symmetry.point - rest[symmetry.partner], axis=-1)
    assert err.max() < 1e-3 + 1.1 * rest_err.max()


def test_mirror_of_the_rest_pose_is_the_rest_pose():
    rig, _ = rig_api.load(DM / "humanoid3d.txt", [DM / "motions" / "walker_turn_left0.txt"])
    rest = Motion("rest", 30.0, rig.offsets[None], rig.rest_rotations[None])
    mirrored = mirror_motion(rig, find_symmetry(rig), rest)
    assert same_rotation(mirrored.rotations, rest.rotations)
    np.testing.assert_allclose(mirrored.translations, rest.translations, atol=1e-9)


def _yaw_change(rig, symmetry, motion) -> float:
    """Degrees the root's heading turns over the clip (positive: to the left, about +Z)."""
    forward = np.cross(symmetry.normal, [0.0, 0.0, 1.0])  # in the mirror plane
    _, rest = rig.rest_pose()
    heading = quat.rotate(quat.mul(motion.rotations[:, 0], quat.conj(rest[0])), forward)
    yaw = np.unwrap(np.arctan2(heading[:, 1], heading[:, 0]))
    return float(np.degrees(yaw[-1] - yaw[0]))


def test_mirrored_left_turn_turns_right(turn):
    rig, motion, symmetry, mirrored = turn
    left, right = _yaw_change(rig, symmetry, motion), _yaw_change(rig, symmetry, mirrored)
    assert left > 20 and abs(left + right) < 1.0
    np.testing.assert_allclose(mirrored.root_positions, (motion.root_positions - symmetry.point) @ symmetry.reflection.T + symmetry.point)
    # The plane is y = 0 through the root: the path's sideways drift changes sign.
    np.testing.assert_allclose(mirrored.root_positions[:, 1], -motion.root_positions[:, 1], atol=1e-9)
    np.testing.assert_allclose(mirrored.root_positions[:, [0, 2]], motion.root_positions[:, [0, 2]], atol=1e-9)


def test_rig_without_symmetry_is_one_clear_line():
    rig, _ = rig_api.load(DATA / "usd/skinnedArm.usda")
    with pytest.raises(SymmetryError) as e:
        find_symmetry(rig)
    message = str(e.value)
    assert "\n" not in message and message.startswith(str(DATA / "usd/skinnedArm.usda"))
    assert 'rig.symmetry=["LEFT=RIGHT",...]' in message and "rig.mirror=false" in message


def _renamed(rig: Rig) -> Rig:
    """The DeepMimic humanoid with names that say no side: j0, j1, ..."""
    return dataclasses.replace(rig, joint_names=tuple(f"j{j}" for j in range(rig.num_joints)))


def test_explicit_pairs_on_a_renamed_rig(turn):
    rig, motion, symmetry, mirrored = turn
    renamed = _renamed(rig)
    with pytest.raises(SymmetryError, match="no left/right symmetry found"):
        find_symmetry(renamed)
    pairs = [f"j{rig.index(a)}=j{rig.index(b)}" for a, b in symmetry.pairs]
    explicit = find_symmetry(renamed, pairs)
    np.testing.assert_array_equal(explicit.partner, symmetry.partner)
    np.testing.assert_allclose(explicit.normal, symmetry.normal, atol=1e-12)
    again = mirror_motion(renamed, explicit, motion)
    assert same_rotation(again.rotations, mirrored.rotations)
    # Explicit pairs come first: on the named rig they replace what the names say.
    hips = find_symmetry(rig, ["left_hip=right_hip"])
    assert hips.pairs == symmetry.pairs


@pytest.mark.parametrize(
    "pairs, message",
    [
        (["j3"], "expected LEFT=RIGHT joint names, got 'j3'"),
        (["j3=j3"], "expected LEFT=RIGHT"),
        (["j9=nose"], "no joint 'nose'"),
        (["j9=j3", "j3=j10"], "joint 'j3' is in two pairs"),
        (["j9=j4"], "the rest pose does not mirror them"),  # a left hip and a right knee
        (["j10=j4"], "their parents are not a pair"),  # the knees alone: the hips are not paired
    ],
)
def test_bad_explicit_pairs_are_one_line(turn, pairs, message):
    renamed = _renamed(turn[0])
    with pytest.raises(SymmetryError, match=message) as e:
        find_symmetry(renamed, pairs)
    assert "\n" not in str(e.value)


def _mirrored_rig(left: list[str], right: list[str], centre: list[str]) -> Rig:
    """A root, a vertical chain of `centre` joints on the plane x = 0, and two mirrored arms."""
    names = ["Hips", *centre, *left, *right]
    parents, offsets = [-1], [[0.0, 0.0, 1.0]]
    for k in range(len(centre)):
        parents.append(k)
        offsets.append([0.0, 0.0, 0.1])
    for side, chain in ((1.0, left), (-1.0, right)):
        for k in range(len(chain)):
            parents.append(0 if k == 0 else len(parents) - 1)
            offsets.append([side * 0.2, 0.0, -0.1 * k])
    return Rig("synthetic", tuple(names), np.array(parents), np.array(offsets), np.tile(quat.IDENTITY, (len(names), 1)), {})


@pytest.mark.parametrize(
    "left, right",
    [
        (["LeftUpLeg", "LeftLeg"], ["RightUpLeg", "RightLeg"]),
        (["mixamorig:LeftArm", "mixamorig:LeftForeArm"], ["mixamorig:RightArm", "mixamorig:RightForeArm"]),
        (["thigh.L", "shin.L"], ["thigh.R", "shin.R"]),
        (["l_hip", "l_knee"], ["r_hip", "r_knee"]),
        (["Hand-L", "Hand-L.001"], ["Hand-R", "Hand-R.001"]),
        (["Bip01 L Thigh", "Bip01 L Calf"], ["Bip01 R Thigh", "Bip01 R Calf"]),
        (["LHipJoint", "lThigh"], ["RHipJoint", "rThigh"]),
        (["UpperArmL", "LowerArmL"], ["UpperArmR", "LowerArmR"]),
    ],
)
def test_naming_conventions_pair(left, right):
    centre = ["Root", "Ribs", "Lower", "Rower"]  # bare R/L starts on the plane: not pairs
    symmetry = find_symmetry(_mirrored_rig(left, right, centre), [])
    assert symmetry.pairs == tuple(zip(left, right))
    np.testing.assert_allclose(symmetry.normal, [1.0, 0.0, 0.0])


def test_ragdoll_of_a_clip_and_its_mirror_is_symmetric(turn):
    """The DeepMimic left turn and its mirror: every left/right pair of bodies keeps the same
    axes, and each range is the partner's, negated where the mirror reverses the axis."""
    rig, motion, symmetry, mirrored = turn
    ragdoll = build_ragdoll(rig, [motion, mirrored])
    rest = quat.to_matrix(ragdoll.topology.rest_rot)
    limits = {(b, a): (lo, hi) for b, a, lo, hi in zip(ragdoll.hinge_body, ragdoll.hinge_axis, ragdoll.lower, ragdoll.upper)}
    checked = 0
    for left, right in symmetry.pairs:
        jl, jr = rig.index(left), rig.index(right)
        bl, br = ragdoll.joint_body[jl], ragdoll.joint_body[jr]
        np.testing.assert_array_equal(ragdoll.rom.kept[bl], ragdoll.rom.kept[br])
        # A left rest-frame vector as the right body sees its mirror.
        into_right = rest[jr].T @ symmetry.reflection @ rest[jl]
        for axis in np.nonzero(ragdoll.rom.kept[bl])[0]:
            sign = ragdoll.axes[br, axis] @ into_right @ ragdoll.axes[bl, axis]
            assert abs(abs(sign) - 1) < 1e-6
            lo, hi = limits[bl, axis]
            # Reflecting a rotation reverses its angle about the mirrored axis.
            expected = (-hi, -lo) if sign > 0 else (lo, hi)
            np.testing.assert_allclose(limits[br, axis], expected, atol=np.radians(1.0))
            checked += 1
    assert checked >= 10  # hips, knees, ankles, shoulders and elbows have hinges


def test_with_mirrors_appends_mirrors_once(turn):
    rig, motion, symmetry, _ = turn
    motions, found = with_mirrors(rig, [motion])
    assert [m.name for m in motions] == ["walker_turn_left0", "walker_turn_left0_mirror"] and found.pairs == symmetry.pairs
    again, _ = with_mirrors(rig, motions)
    assert [m.name for m in again] == [m.name for m in motions]
    off, none = with_mirrors(rig, [motion], mirror=False)
    assert [m.name for m in off] == ["walker_turn_left0"] and none is None


def test_load_source_mirrors_the_default_character():
    _rig, motions = load_source(TrainConfig())
    assert [m.name for m in motions] == ["cmu_131_01_walk", "cmu_131_01_walk_mirror"]
    _, single = load_source(TrainConfig(rig=RigSource(mirror=False)))
    assert [m.name for m in single] == ["cmu_131_01_walk"]


def test_load_source_warns_once_and_goes_on_without_symmetry(capsys):
    _rig, motions = load_source(TrainConfig(rig=RigSource(path=str(DATA / "usd/skinnedArm.usda"))))
    assert [m.name for m in motions] == ["Anim"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "skinnedArm.usda" in err[0] and "rig.mirror=false" in err[0]
    load_source(TrainConfig(rig=RigSource(path=str(DATA / "usd/skinnedArm.usda"), mirror=False)))
    assert capsys.readouterr().err == ""

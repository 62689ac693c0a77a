"""USD importer against real files and usd-core's own skinning queries."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, UsdUtils, Vt
from shared_data import DATA

from physanim_jax.geometry import quat
from physanim_jax.rig import loaders, skeleton, usd
from physanim_jax.rig.skeleton import RigImportError

CESIUM = DATA / "usd" / "CesiumMan.usdz"
ARM = DATA / "usd" / "skinnedArm.usda"


def usd_world_positions_and_rotations(path: Path, rig, motion):
    """[T, J, 3] positions and [T, J, 3, 3] rotations from usd-core, in Z-up metres.

    `ComputeJointWorldTransforms` includes the skeleton prim's local-to-world; USD matrices
    are row-vector, so the column-vector rotation is the transpose of the upper 3x3. Its
    columns are normalised because USD keeps a quaternion's length as a scale (skinnedArm's
    key (0.7071, 0.7071, 0, 0) is 2e-5 short of unit).
    """
    info = rig.source_info
    stage = Usd.Stage.Open(str(path))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(info["skeleton_path"]))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root.Find(skel.GetPrim()), Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(skel)
    order = [list(map(str, query.GetJointOrder())).index(t) for t in info["joint_tokens"]]
    basis = quat.to_matrix(quat.Y_UP_TO_Z_UP if info["up_axis"] == "Y" else quat.IDENTITY)
    pos, rot = [], []
    for f in range(motion.num_frames):
        time = info["start_time_code"] + f * info["time_codes_per_second"] / motion.fps
        w = np.asarray(query.ComputeJointWorldTransforms(UsdGeom.XformCache(time), False)).reshape(-1, 4, 4)[order]
        pos.append(w[:, 3, :3] @ basis.T * info["scale"])
        col = np.swapaxes(w[:, :3, :3], -1, -2)
        rot.append(basis @ (col / np.linalg.norm(col, axis=-2, keepdims=True)) @ basis.T)
    return np.array(pos), np.array(rot)


@pytest.fixture(scope="module")
def cesium():
    return usd.load_usd(CESIUM)


def test_cesiumman_rig_and_motion(cesium):
    rig, motions = cesium
    assert rig.num_joints == 19
    assert rig.joint_names[0] == "Skeleton_torso_joint_1"
    assert rig.source_format == "usd" and rig.end_sites == {}
    assert list(rig.parents) == [-1, 0, 1, 2, 3, 2, 5, 6, 2, 8, 9, 0, 11, 12, 13, 0, 15, 16, 17]
    info = rig.source_info
    assert info["up_axis"] == "Y" and info["meters_per_unit"] == 1.0 and info["scale"] == 1.0
    assert info["time_codes_per_second"] == 24.0 and info["start_time_code"] == 1.0
    assert info["skeleton_path"] == "/CesiumMan/Geom/Z_UP/Armature/Skeleton_torso_joint_1_3/Skeleton"
    assert info["joint_tokens"][1] == "Skeleton_torso_joint_1/Skeleton_torso_joint_2"
    assert np.asarray(info["skeleton_world"]).shape == (4, 4)
    # Time samples 1..48: 48 frames at 24 fps, 47/24 s long.
    assert len(motions) == 1
    m = motions[0]
    assert (m.name, m.num_frames, m.fps, m.cyclic, m.source) == ("skelAnim_0", 48, 24.0, False, str(CESIUM))
    assert m.duration == pytest.approx(47 / 24)


def test_cesiumman_is_an_upright_small_human_in_z_up_metres(cesium):
    rig, (m,) = cesium
    pos, _ = skeleton.motion_fk(rig, m)
    # The pelvis (root) rides 0.64-0.71 m high: CesiumMan is a small character (mesh 1.51 m
    # tall, top joint "neck_joint_2" at ~1.2 m), not a 1.8 m adult.
    assert 0.6 < pos[:, 0, 2].min() and pos[:, 0, 2].max() < 0.75
    top = rig.index("Skeleton_neck_joint_2")
    assert np.all(np.argmax(pos[..., 2], axis=1) == top)
    assert 1.1 < pos[:, top, 2].min() and pos[:, top, 2].max() < 1.3
    # Feet (the lowest joints) touch the ground over the clip, never go below it.
    feet = [rig.index("leg_joint_L_5"), rig.index("leg_joint_R_5")]
    assert set(np.argmin(pos[..., 2], axis=1)) <= set(feet)
    assert -0.01 < pos[..., feet, 2].min() < 0.05
    # Rest: arms out (an A-pose), left arm on +X, toes toward -Y (glTF's +Z forward becomes -Y).
    rest, _ = rig.rest_pose()
    assert rest[rig.index("Skeleton_arm_joint_L__2_"), 0] > 0.4
    assert rest[feet[0], 1] < rest[rig.index("leg_joint_L_3"), 1]


@pytest.mark.parametrize("path", [CESIUM, ARM], ids=["CesiumMan", "skinnedArm"])
def test_world_pose_matches_usd_core(path):
    rig, (m,) = usd.load_usd(path)
    pos, rot = skeleton.motion_fk(rig, m)
    ref_pos, ref_rot = usd_world_positions_and_rotations(path, rig, m)
    np.testing.assert_allclose(pos, ref_pos, atol=1e-5)
    np.testing.assert_allclose(quat.to_matrix(rot), ref_rot, atol=1e-5)


def test_skinned_arm_by_hand():
    rig, (m,) = usd.load_usd(ARM)
    assert rig.joint_names == ("Shoulder", "Elbow", "Hand")
    assert list(rig.parents) == [-1, 0, 1]
    assert rig.source_info["scale"] == 0.01 and rig.source_info["up_axis"] == "Y"
    # Keys at time codes 1 and 10; USD interpolates the frames between them.
    assert (m.name, m.num_frames, m.fps) == ("Anim", 10, 24.0)
    pos, _ = skeleton.motion_fk(rig, m)
    # Rest: a straight arm along USD +Z (2 cm bones), which is -Y in Z-up.
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [0, -0.02, 0], [0, -0.04, 0]], atol=1e-7)
    # Last key: the elbow turned 90 degrees about X, so the forearm points along USD -Y (down).
    np.testing.assert_allclose(pos[-1, 2], [0, -0.02, -0.02], atol=1e-5)
    assert quat.angle(m.rotations[-1, 1]) == pytest.approx(math.pi / 2, abs=1e-3)


@pytest.mark.parametrize("suffix", [".usdc", ".usda"])
def test_exported_stage_loads_the_same(tmp_path, cesium, suffix):
    out = tmp_path / f"cesium{suffix}"
    assert Usd.Stage.Open(str(CESIUM)).Export(str(out))
    assert_same(usd.load_usd(out), cesium)


def test_usdz_package_loads_the_same(tmp_path):
    out = tmp_path / "arm.usdz"
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(ARM)), str(out))
    assert_same(usd.load_usd(out), usd.load_usd(ARM))


def assert_same(a, b):
    (rig_a, motions_a), (rig_b, motions_b) = a, b
    assert rig_a.joint_names == rig_b.joint_names
    np.testing.assert_array_equal(rig_a.parents, rig_b.parents)
    np.testing.assert_allclose(rig_a.offsets, rig_b.offsets, atol=1e-12)
    np.testing.assert_allclose(rig_a.rest_rotations, rig_b.rest_rotations, atol=1e-12)
    assert len(motions_a) == len(motions_b)
    for ma, mb in zip(motions_a, motions_b):
        assert (ma.name, ma.fps, ma.num_frames) == (mb.name, mb.fps, mb.num_frames)
        np.testing.assert_allclose(ma.translations, mb.translations, atol=1e-12)
        np.testing.assert_allclose(ma.rotations, mb.rotations, atol=1e-12)


# --- small stages authored here -------------------------------------------------------

RZ90 = Gf.Rotation(Gf.Vec3d(0, 0, 1), 90)


def rigid(rotation: Gf.Rotation = Gf.Rotation(Gf.Vec3d(1, 0, 0), 0), translation=(0, 0, 0)) -> Gf.Matrix4d:
    return Gf.Matrix4d().SetRotate(rotation).SetTranslateOnly(Gf.Vec3d(*translation))


def author_stage(
    path: Path,
    *,
    joints=("root", "root/child"),
    meters_per_unit=0.01,
    skel_root=True,
    rest=True,
    bind=False,
    animate=True,
    bound=True,
    root_translations=None,
) -> Path:
    """A Z-up stage: an Xform at x=50 holding a 2-joint Skeleton (root 100 units up, turned
    90 degrees about Z; child 10 units along the root's X) and a SkelAnimation moving the root.
    """
    if root_translations is None:
        root_translations = {0: (0, 0, 100), 2: (20, 0, 100)}
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    stage.SetTimeCodesPerSecond(30)
    top = (UsdSkel.Root if skel_root else UsdGeom.Xform).Define(stage, "/Char")
    UsdGeom.XformCommonAPI(top.GetPrim()).SetTranslate(Gf.Vec3d(50, 0, 0))
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    skel.CreateJointsAttr(Vt.TokenArray(list(joints)))
    local = [rigid(RZ90, (0, 0, 100))] + [rigid(translation=(10, 0, 0))] * (len(joints) - 1)
    if rest:
        skel.CreateRestTransformsAttr(Vt.Matrix4dArray(local))
    if bind:
        skel.CreateBindTransformsAttr(Vt.Matrix4dArray([local[0], local[1] * local[0]]))
    if animate:
        anim = UsdSkel.Animation.Define(stage, "/Char/Skel/Walk")
        anim.CreateJointsAttr(Vt.TokenArray([joints[0]]))
        for t, tr in root_translations.items():
            anim.CreateTranslationsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*tr)]), t)
        anim.CreateRotationsAttr().Set(Vt.QuatfArray([Gf.Quatf(RZ90.GetQuat())]))
        anim.CreateScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)]))
        if bound:
            UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    stage.Save()
    return path


def expected_child(frames, scale):
    """The child's world position by hand: Xform x=50, root (10 k, 0, 100), child 10 along root X = +Y."""
    return np.array([[50 + 10 * k, 10, 100] for k in frames]) * scale


@pytest.mark.parametrize(
    "kind",
    [
        {},
        {"skel_root": False, "bound": False},  # no SkelRoot, animation found by its joints
        {"rest": False, "bind": True},  # rest pose derived from the bind pose
    ],
    ids=["bound", "unbound-no-skelroot", "bind-only"],
)
def test_z_up_centimetre_stage_by_hand(tmp_path, kind):
    path = author_stage(tmp_path / "tiny.usda", **kind)
    rig, (m,) = usd.load_usd(path)
    assert rig.joint_names == ("root", "child") and rig.source_info["scale"] == 0.01
    # Keys at time codes 0 and 2 -> frames 0, 1, 2 at the stage's 30 time codes per second.
    assert (m.name, m.num_frames, m.fps) == ("Walk", 3, 30.0)
    pos, rot = skeleton.motion_fk(rig, m)
    np.testing.assert_allclose(pos[:, 0], [[0.5, 0, 1.0], [0.6, 0, 1.0], [0.7, 0, 1.0]], atol=1e-6)
    np.testing.assert_allclose(pos[:, 1], expected_child(range(3), 0.01), atol=1e-6)
    np.testing.assert_allclose(rot[:, 1], np.broadcast_to([math.sqrt(0.5), 0, 0, math.sqrt(0.5)], (3, 4)), atol=1e-6)
    rest, _ = rig.rest_pose()
    np.testing.assert_allclose(rest, [[0.5, 0, 1.0], [0.5, 0.1, 1.0]], atol=1e-6)


def test_scale_argument_overrides_meters_per_unit(tmp_path):
    rig, (m,) = usd.load_usd(author_stage(tmp_path / "tiny.usda"), scale=1.0)
    assert rig.source_info["meters_per_unit"] == 0.01 and rig.source_info["scale"] == 1.0
    pos, _ = skeleton.motion_fk(rig, m)
    np.testing.assert_allclose(pos[:, 1], expected_child(range(3), 1.0), atol=1e-4)


def test_samples_denser_than_time_codes_keep_their_rate(tmp_path):
    keys = {0: (0, 0, 100), 0.5: (5, 0, 100), 1.5: (15, 0, 100)}
    rig, (m,) = usd.load_usd(author_stage(tmp_path / "dense.usda", root_translations=keys))
    # Smallest gap half a time code -> 60 fps, frames at 0, 0.5, 1.0 (interpolated), 1.5.
    assert (m.num_frames, m.fps) == (4, 60.0)
    np.testing.assert_allclose(m.translations[:, 0, 0], [0.5, 0.55, 0.6, 0.65], atol=1e-6)
    assert rig.source_info["animation_start_time_codes"] == [0.0]


def test_joints_reordered_and_colliding_leaf_names(tmp_path):
    joints = ("root/x", "root", "root/b", "root/b/x")
    path = author_stage(tmp_path / "order.usda", joints=joints, animate=False)
    rig, motions = usd.load_usd(path)
    assert motions == []
    assert rig.source_info["joint_tokens"] == ["root", "root/x", "root/b", "root/b/x"]
    assert rig.joint_names == ("root", "root/x", "b", "root/b/x")
    assert list(rig.parents) == [-1, 0, 0, 2]


def test_skeleton_chosen_by_prim_path(tmp_path):
    path = author_stage(tmp_path / "tiny.usda")
    rig, _ = usd.load_usd(path, skeleton="/Char/Skel")
    assert rig.source_info["skeleton_path"] == "/Char/Skel"
    with pytest.raises(RigImportError, match=r"tiny\.usda.*no UsdSkel Skeleton prim at /Char/Nope"):
        usd.load_usd(path, skeleton="/Char/Nope")


def test_quat_array_to_wxyz():
    arr = Vt.QuatfArray([Gf.Quatf(0.5, Gf.Vec3f(0.1, 0.2, 0.3))])
    np.testing.assert_allclose(usd.quat_array_to_wxyz(arr), [[0.5, 0.1, 0.2, 0.3]], atol=1e-7)


# --- bad input ----------------------------------------------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(RigImportError, match=r"nothere\.usda.*not found"):
        usd.load_usd(tmp_path / "nothere.usda")


@pytest.mark.parametrize(
    "content",
    [b"garbage \x00\x01 not usd", b'#usda 1.0\ndef Skeleton "S" {\n  uniform token[] joints = ["a",\n'],
    ids=["garbage", "truncated"],
)
def test_unreadable_file(tmp_path, content):
    path = tmp_path / "broken.usda"
    path.write_bytes(content)
    with pytest.raises(RigImportError, match=r"broken\.usda.*not a readable USD stage"):
        usd.load_usd(path)


def test_stage_without_skeleton(tmp_path):
    path = tmp_path / "empty.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Xform.Define(stage, "/World")
    stage.Save()
    with pytest.raises(RigImportError, match=r"empty\.usda.*no UsdSkel Skeleton prim"):
        usd.load_usd(path)


def test_skeleton_without_animation(tmp_path):
    path = author_stage(tmp_path / "still.usda", animate=False)
    assert usd.load_usd(path)[1] == []
    with pytest.raises(RigImportError, match=r"still\.usda.*no animation"):
        loaders.load(path)


def test_several_root_joints(tmp_path):
    path = author_stage(tmp_path / "forest.usda", joints=("a", "b"), animate=False)
    with pytest.raises(RigImportError, match=r"forest\.usda.*2 root joints"):
        usd.load_usd(path)


def test_nan_in_animation_names_file_and_prim(tmp_path):
    path = author_stage(tmp_path / "nan.usda", root_translations={0: (0, 0, 100), 1: (math.nan, 0, 100)})
    with pytest.raises(RigImportError, match=r"nan\.usda \(/Char/Skel/Walk, time code 1.0\): non-finite"):
        usd.load_usd(path)


# --- limits (skeleton.LIMITS) -------------------------------------------------------------


def arm_with(tmp_path: Path, old: str, new: str) -> Path:
    text = ARM.read_text()
    assert old in text
    path = tmp_path / "arm.usda"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    "old, new, pattern",
    [
        ("metersPerUnit = .01", "metersPerUnit = 0", r"metersPerUnit must be 1e-06 to 1e\+06 \(metres per unit\), got 0$"),
        ("metersPerUnit = .01", "metersPerUnit = -1", r"metersPerUnit must be .*, got -1$"),
        ("upAxis = 'Y'", "upAxis = 'Y'\n    timeCodesPerSecond = 1e-9", r"timeCodesPerSecond 1e-09 is outside 1 to 1000$"),
        ("upAxis = 'Y'", "upAxis = 'Y'\n    timeCodesPerSecond = 1e12", r"timeCodesPerSecond 1e\+12 is outside 1 to 1000$"),
        ("10: [(0.7071", "1000000000: [(0.7071", r"\(/Model/Skel/Anim, time codes 1 to 1e\+09\): 1,000,000,000 frames; at most 100,000 per clip$"),
        ("10: [(0.7071", "1.000000000001: [(0.7071", r"\(/Model/Skel/Anim, samples 1e-12 time codes apart\): frame rate .* is outside 1 to 1000 fps$"),
        ("(0,0,4,1)", "(0,0,-1e308,1)", r"\(/Model/Skel, index \[2, 3, 2\]\): bindTransforms entry -1e\+308 is beyond \+-1e\+09$"),
    ],
    ids=["mpu-0", "mpu-negative", "tcps-1e-9", "tcps-1e12", "span-1e9", "samples-1e-12-apart", "bind-1e308"],
)
def test_limits_are_checked_before_reading_frames(tmp_path, old, new, pattern):
    # bind-1e308 also drops restTransforms, so the rest pose comes from the bind pose.
    path = arm_with(tmp_path, old, new)
    if "1e308" in new:
        path.write_text(path.read_text().replace("uniform matrix4d[] restTransforms", "uniform matrix4d[] unused"))
    with pytest.raises(RigImportError, match=pattern) as e:
        usd.load_usd(path)
    assert str(e.value).startswith(str(path)) and len(str(e.value)) <= len(str(path)) + 300


def test_joint_limit_before_topology(tmp_path):
    tokens = ", ".join(['"r"'] + [f'"r/c{i}"' for i in range(10_000)])
    path = arm_with(tmp_path, 'uniform token[] joints = ["Shoulder", "Shoulder/Elbow", "Shoulder/Elbow/Hand"]', f"uniform token[] joints = [{tokens}]")
    with pytest.raises(RigImportError, match=r"arm\.usda \(/Model/Skel\): 10,001 joints; at most 512 per rig$"):
        usd.load_usd(path)


def test_binary_garbage_after_a_usda_header(tmp_path):
    path = tmp_path / "garbage.usda"
    path.write_bytes(b"#usda 1.0\n" + np.random.default_rng(2).bytes(2048))
    with pytest.raises(RigImportError, match=r"garbage\.usda: not a readable USD stage: a binary or damaged file") as e:
        usd.load_usd(path)
    assert "\n" not in str(e.value)

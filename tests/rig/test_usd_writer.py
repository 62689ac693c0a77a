"""USD writer: `save_usd` round trips through `load_usd` and matches usd-core's own skinning queries."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel
from shared_data import DATA

import physanim_jax.rig
from physanim_jax.assets import DEFAULT_CHARACTER
from physanim_jax.geometry import quat
from physanim_jax.rig import skeleton, usd
from physanim_jax.rig.skeleton import Motion, Rig

USD_SOURCES = sorted(p for p in DATA.glob("**/*.usd*") if p.suffix.lower() in (".usd", ".usda", ".usdc", ".usdz"))
SOURCES = USD_SOURCES + [DEFAULT_CHARACTER]
assert any(p.suffix == ".usdz" for p in USD_SOURCES), "CesiumMan.usdz missing from the shared data"


@pytest.fixture(scope="module", params=SOURCES, ids=[p.name for p in SOURCES])
def source(request):
    rig, motions = physanim_jax.rig.load(request.param)
    return request.param, rig, motions[0]


def other_motion(motion: Motion) -> Motion:
    """A different clip of the same rig (played backwards, root lifted 10 cm), as a second track."""
    tr = motion.translations[::-1].copy()
    tr[:, 0, 2] += 0.1
    return motion.replace(name="backwards", translations=tr, rotations=motion.rotations[::-1])


def rotation_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) between unit quaternions, the same for q and -q."""
    return quat.angle(quat.mul(quat.conj(a), b))


def assert_same_motion(rig_a: Rig, a: Motion, rig_b: Rig, b: Motion):
    assert rig_b.joint_names == rig_a.joint_names
    np.testing.assert_array_equal(rig_b.parents, rig_a.parents)
    np.testing.assert_allclose(rig_b.offsets, rig_a.offsets, atol=1e-9)
    assert rotation_error(rig_a.rest_rotations, rig_b.rest_rotations).max() < 1e-9
    assert (b.num_frames, b.fps) == (a.num_frames, a.fps)
    np.testing.assert_allclose(b.translations, a.translations, atol=1e-5)
    assert rotation_error(a.rotations, b.rotations).max() < 1e-5


@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usd"])
def test_round_trip_gives_back_rig_and_motion(tmp_path, source, suffix):
    _, rig, motion = source
    out = tmp_path / f"out{suffix}"
    usd.save_usd(rig, {"simulated": motion, "reference": other_motion(motion)}, out)
    rig_b, motions_b = usd.load_usd(out)  # the first Skeleton: the primary track
    assert len(motions_b) == 1
    assert motions_b[0].name == motion.name
    assert_same_motion(rig, motion, rig_b, motions_b[0])
    # The second track is the second skeleton.
    rig_c, (back,) = usd.load_usd(out, skeleton=f"/{rig.name}_reference/Skeleton")
    assert_same_motion(rig, other_motion(motion), rig_c, back)
    # World pose too (what a viewer shows), not only the local values.
    pos_a, _ = skeleton.motion_fk(rig, motion)
    pos_b, _ = skeleton.motion_fk(rig_b, motions_b[0])
    np.testing.assert_allclose(pos_b, pos_a, atol=1e-5)


def test_round_trip_errors_are_float32_small(tmp_path, source):
    """Not just within tolerance: quatf/float3 rounding is all that is lost (~1e-7)."""
    _, rig, motion = source
    usd.save_usd(rig, {"simulated": motion}, tmp_path / "out.usdc")
    _, (back,) = usd.load_usd(tmp_path / "out.usdc")
    assert np.abs(back.translations - motion.translations).max() < 1e-6
    assert rotation_error(motion.rotations, back.rotations).max() < 1e-6


def world_transforms(stage: Usd.Stage, skel_path: str, times, tokens) -> np.ndarray:
    """[len(times), J, 4, 4] usd-core's world joint matrices (stage units, row-vector), joints in `tokens` order."""
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(skel_path))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root.Find(skel.GetPrim()), Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(skel)
    assert query.GetAnimQuery(), f"{skel_path}: no bound animation"
    joints = [str(t) for t in query.GetJointOrder()]
    order = [joints.index(t) for t in tokens]
    out = [np.asarray(query.ComputeJointWorldTransforms(UsdGeom.XformCache(t), False)).reshape(-1, 4, 4)[order] for t in times]
    return np.array(out)


@pytest.mark.parametrize("src", USD_SOURCES, ids=[p.name for p in USD_SOURCES])
@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_usd_source_conventions_and_world_pose(tmp_path, src, suffix):
    rig, (motion,) = usd.load_usd(src)
    info = rig.source_info
    out = tmp_path / f"out{suffix}"
    usd.save_usd(rig, {"simulated": motion, "reference": motion}, out)
    source_stage, stage = Usd.Stage.Open(str(src)), Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageMetersPerUnit(stage) == UsdGeom.GetStageMetersPerUnit(source_stage)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.GetStageUpAxis(source_stage)
    assert stage.GetTimeCodesPerSecond() == motion.fps
    assert stage.GetStartTimeCode() == info["start_time_code"]
    skel_path = f"/{rig.name}_simulated/Skeleton"
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(skel_path))
    assert [str(t) for t in skel.GetJointsAttr().Get()] == info["joint_tokens"]
    np.testing.assert_allclose(
        np.asarray(UsdGeom.Xformable(skel.GetPrim()).ComputeLocalToWorldTransform(Usd.TimeCode.Default())), info["skeleton_world"], atol=1e-12
    )
    # The written skeleton overlays the source character at its first, middle and last frames.
    start = info["start_time_code"]
    times = [start, start + motion.num_frames // 2, start + motion.num_frames - 1]
    ref = world_transforms(source_stage, info["skeleton_path"], times, info["joint_tokens"])
    size = np.ptp(ref[..., 3, :3].reshape(-1, 3), axis=0).max()
    for track in ("simulated", "reference"):
        got = world_transforms(stage, f"/{rig.name}_{track}/Skeleton", times, info["joint_tokens"])
        assert np.abs(got - ref).max() < 1e-4 * size, f"{track}: world joint transforms differ by {np.abs(got - ref).max()} (size {size})"
    # Rest pose too: restTransforms in the source's units and axes.
    rest_src = np.asarray(UsdSkel.Skeleton(source_stage.GetPrimAtPath(info["skeleton_path"])).GetRestTransformsAttr().Get()).reshape(-1, 4, 4)
    src_tokens = [str(t) for t in UsdSkel.Skeleton(source_stage.GetPrimAtPath(info["skeleton_path"])).GetJointsAttr().Get()]
    rest_src = rest_src[[src_tokens.index(t) for t in info["joint_tokens"]]]
    rest = np.asarray(skel.GetRestTransformsAttr().Get()).reshape(-1, 4, 4)
    assert np.abs(rest - rest_src).max() < 1e-4 * size


def test_non_usd_rig_is_z_up_metres_with_hierarchy_tokens(tmp_path):
    rig, (motion,) = physanim_jax.rig.load(DEFAULT_CHARACTER)
    out = tmp_path / "walk.usda"
    usd.save_usd(rig, {"simulated": motion}, out)
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(f"/{rig.name}_simulated/Skeleton"))
    tokens = [str(t) for t in skel.GetJointsAttr().Get()]
    assert tokens[:3] == ["Hips", "Hips/LHipJoint", "Hips/LHipJoint/LeftHip"]
    assert tokens[rig.index("Head")] == "Hips/lowerback/Chest/Chest2/lowerneck/Neck/Head"
    assert UsdGeom.Xformable(skel.GetPrim()).GetOrderedXformOps() == []
    np.testing.assert_array_equal(UsdGeom.Xformable(skel.GetPrim()).ComputeLocalToWorldTransform(0), np.eye(4))
    # World joint positions from usd-core are the rig's FK, in metres.
    got = world_transforms(stage, str(skel.GetPath()), [0, 100, motion.num_frames - 1], tokens)[..., 3, :3]
    pos, _ = skeleton.motion_fk(rig, motion)
    np.testing.assert_allclose(got, pos[[0, 100, -1]], atol=1e-5)


def test_stage_layout_two_tracks(tmp_path):
    rig, (motion,) = usd.load_usd(DATA / "usd" / "skinnedArm.usda")
    out = tmp_path / "arm.usdc"
    usd.save_usd(rig, {"simulated": motion, "reference": other_motion(motion)}, out)
    stage = Usd.Stage.Open(str(out))
    assert stage is not None
    roots = [p for p in stage.GetPseudoRoot().GetChildren() if p.IsA(UsdSkel.Root)]
    assert [str(p.GetPath()) for p in roots] == ["/skinnedArm_simulated", "/skinnedArm_reference"]
    assert stage.GetDefaultPrim().GetPath() == roots[0].GetPath()
    cache = UsdSkel.Cache()
    for root in roots:
        skels = [p for p in Usd.PrimRange(root) if p.IsA(UsdSkel.Skeleton)]
        anims = [p for p in Usd.PrimRange(root) if p.IsA(UsdSkel.Animation)]
        assert len(skels) == 1 and len(anims) == 1
        assert len(UsdSkel.Skeleton(skels[0]).GetJointsAttr().Get()) == rig.num_joints
        assert len(UsdSkel.Animation(anims[0]).GetJointsAttr().Get()) == rig.num_joints
        cache.Populate(UsdSkel.Root(root), Usd.PrimDefaultPredicate)
        anim_query = cache.GetSkelQuery(UsdSkel.Skeleton(skels[0])).GetAnimQuery()
        assert anim_query and anim_query.GetPrim().GetPath() == anims[0].GetPath()
        assert len(UsdSkel.Animation(anims[0]).GetTranslationsAttr().GetTimeSamples()) == motion.num_frames
    assert [p.GetName() for p in Usd.PrimRange(roots[1]) if p.IsA(UsdSkel.Animation)] == ["backwards"]


def test_extra_attributes_are_time_sampled(tmp_path):
    rig, (motion,) = usd.load_usd(DATA / "usd" / "CesiumMan.usdz")
    err = np.linspace(0.0, 0.25, motion.num_frames)
    out = tmp_path / "cesium.usda"
    usd.save_usd(rig, {"simulated": motion, "reference": motion}, out, extra={"simulated": {"tracking_error": err, "reward": -err}})
    stage = Usd.Stage.Open(str(out))
    root = stage.GetPrimAtPath("/CesiumMan_simulated")
    attr = root.GetAttribute("physanim:tracking_error")
    assert attr and attr.IsCustom() and attr.GetTypeName() == Sdf.ValueTypeNames.Float
    start = rig.source_info["start_time_code"]
    times = attr.GetTimeSamples()
    np.testing.assert_allclose(times, start + np.arange(motion.num_frames))
    np.testing.assert_allclose([attr.Get(t) for t in times], err, atol=1e-7)
    np.testing.assert_allclose([root.GetAttribute("physanim:reward").Get(t) for t in times], -err, atol=1e-7)
    assert not stage.GetPrimAtPath("/CesiumMan_reference").GetAttribute("physanim:tracking_error")


@pytest.mark.parametrize(
    "extra, match",
    [
        ({"simulated": {"e": np.zeros(3)}}, "one float per frame"),
        ({"simulated": {"e": np.zeros((10, 2))}}, "one float per frame"),
        ({"nosuchtrack": {"e": np.zeros(10)}}, "nosuchtrack"),
    ],
)
def test_bad_extra_is_a_value_error(tmp_path, extra, match):
    rig, (motion,) = usd.load_usd(DATA / "usd" / "skinnedArm.usda")
    with pytest.raises(ValueError, match=match):
        usd.save_usd(rig, {"simulated": motion}, tmp_path / "x.usda", extra=extra)
    assert list(tmp_path.iterdir()) == []


def test_second_track_at_another_rate_keeps_its_timing(tmp_path):
    rig, (motion,) = usd.load_usd(DATA / "usd" / "skinnedArm.usda")
    slow = motion.replace(fps=motion.fps / 2)
    out = tmp_path / "arm.usda"
    usd.save_usd(rig, {"a": motion, "b": slow}, out)
    stage = Usd.Stage.Open(str(out))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/skinnedArm_b/Anim"))
    start = rig.source_info["start_time_code"]
    np.testing.assert_allclose(anim.GetRotationsAttr().GetTimeSamples(), start + 2 * np.arange(motion.num_frames))
    assert stage.GetEndTimeCode() == start + 2 * (motion.num_frames - 1)


def test_names_are_made_valid(tmp_path):
    rig = Rig(
        name="3 my-rig",
        joint_names=("root joint", "root_joint", "2nd.bone"),
        parents=np.array([-1, 0, 1]),
        offsets=np.array([[0, 0, 1.0], [0, 0.1, 0], [0.2, 0, 0]]),
        rest_rotations=np.tile(quat.IDENTITY, (3, 1)),
        end_sites={},
    )
    q = quat.from_axis_angle(np.array([0, 0, 1.0]), np.linspace(0, 1, 5))
    motion = Motion("clip one", 30.0, np.broadcast_to(rig.offsets, (5, 3, 3)), np.broadcast_to(q[:, None], (5, 3, 4)))
    out = tmp_path / "odd.usda"
    usd.save_usd(rig, {"sim run": motion}, out)
    stage = Usd.Stage.Open(str(out))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/_3_my_rig_sim_run/Skeleton"))
    assert [str(t) for t in skel.GetJointsAttr().Get()] == ["root_joint", "root_joint/root_joint_1", "root_joint/root_joint_1/_2nd_bone"]
    assert [str(t) for t in skel.GetJointNamesAttr().Get()] == list(rig.joint_names)
    rig_b, (back,) = usd.load_usd(out)
    np.testing.assert_array_equal(rig_b.parents, rig.parents)
    np.testing.assert_allclose(back.translations, motion.translations, atol=1e-6)
    assert rotation_error(motion.rotations, back.rotations).max() < 1e-6


def test_errors(tmp_path):
    rig, (motion,) = usd.load_usd(DATA / "usd" / "skinnedArm.usda")
    out = tmp_path / "arm.usda"
    out.write_text("keep me")
    wrong = Motion("short", 24.0, motion.translations[:, :2], motion.rotations[:, :2])
    with pytest.raises(ValueError, match="2 joints.*3"):
        usd.save_usd(rig, {"simulated": motion, "reference": wrong}, out)
    with pytest.raises(ValueError, match="empty"):
        usd.save_usd(rig, {}, out)
    with pytest.raises(ValueError, match="usdz"):
        usd.save_usd(rig, {"simulated": motion}, tmp_path / "arm.usdz")
    with pytest.raises(ValueError, match="must end in"):
        usd.save_usd(rig, {"simulated": motion}, tmp_path / "arm.bvh")
    assert out.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arm.usda"]


def test_unwritable_path_leaves_nothing(tmp_path):
    rig, (motion,) = usd.load_usd(DATA / "usd" / "skinnedArm.usda")
    with pytest.raises(OSError):
        usd.save_usd(rig, {"simulated": motion}, tmp_path / "missing" / "arm.usda")
    assert list(tmp_path.iterdir()) == []
    # A path that is a folder: the final rename fails; the temporary file is removed.
    (tmp_path / "dir.usda").mkdir()
    with pytest.raises(OSError):
        usd.save_usd(rig, {"simulated": motion}, tmp_path / "dir.usda")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.usda"]
    assert list((tmp_path / "dir.usda").iterdir()) == []


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    rig, (motion,) = usd.load_usd(DATA / "usd" / "skinnedArm.usda")
    out = tmp_path / "arm.usdc"
    usd.save_usd(rig, {"simulated": motion}, out)
    before = out.read_bytes()

    def boom(src, dst):
        assert Path(src).parent == out.parent and Path(src).name.startswith(".tmp-") and Path(src).suffix == ".usdc"
        assert Usd.Stage.Open(str(src)) is not None  # the temporary file is a complete stage
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        usd.save_usd(rig, {"simulated": other_motion(motion)}, out)
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arm.usdc"]


def test_overwrite_refreshes_an_open_stage(tmp_path):
    rig, (motion,) = usd.load_usd(DATA / "usd" / "skinnedArm.usda")
    out = tmp_path / "arm.usda"
    usd.save_usd(rig, {"simulated": motion}, out)
    stage = Usd.Stage.Open(str(out))
    usd.save_usd(rig, {"simulated": motion, "reference": motion}, out)
    assert stage.GetPrimAtPath("/skinnedArm_reference")
    # The file gets the permissions a plain open() would give, not mkstemp's private 0600.
    plain = tmp_path / "plain.txt"
    plain.write_text("")
    assert os.stat(out).st_mode & 0o777 == os.stat(plain).st_mode & 0o777


def test_scale_override_is_inverted(tmp_path):
    """A rig read with `scale=` is written in the same units, so reading it back the same way round-trips."""
    rig, (motion,) = usd.load_usd(DATA / "usd" / "skinnedArm.usda", scale=1.0)
    out = tmp_path / "arm.usda"
    usd.save_usd(rig, {"simulated": motion}, out)
    assert UsdGeom.GetStageMetersPerUnit(Usd.Stage.Open(str(out))) == 0.01
    rig_b, (back,) = usd.load_usd(out, scale=1.0)
    assert_same_motion(rig, motion, rig_b, back)


def test_stale_usd_tokens_fall_back_to_the_hierarchy(tmp_path):
    rig, (motion,) = usd.load_usd(DATA / "usd" / "skinnedArm.usda")
    edited = dataclasses.replace(rig, source_info={**rig.source_info, "joint_tokens": ["A", "B", "C"]})
    out = tmp_path / "arm.usda"
    usd.save_usd(edited, {"simulated": motion}, out)
    stage = Usd.Stage.Open(str(out))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/skinnedArm_simulated/Skeleton"))
    assert [str(t) for t in skel.GetJointsAttr().Get()] == ["Shoulder", "Shoulder/Elbow", "Shoulder/Elbow/Hand"]
    rig_b, (back,) = usd.load_usd(out)
    assert_same_motion(rig, motion, rig_b, back)

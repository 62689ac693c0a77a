"""FBX importer against Blender's export of the CMU walk (the BVH it came from is the reference)
and against hand-written FBX ASCII files."""

from __future__ import annotations

import gc
import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import NamedTuple

import numpy as np
import pytest
from shared_data import DATA

from physanim_jax.geometry import quat
from physanim_jax.ragdoll.builder import build_ragdoll
from physanim_jax.rig import loaders, skeleton
from physanim_jax.rig.fbx import load_fbx
from physanim_jax.rig.skeleton import RigImportError

FBX = DATA / "fbx" / "cmu_131_01_walk_blender.fbx"
BVH = DATA / "bvh" / "cmu_131_01_walk.bvh"
# Blender imported the BVH at one unit per metre and exported centimetres: 100 FBX units per BVH unit.
BLENDER_UNITS_PER_BVH_UNIT = 100.0


@pytest.fixture(scope="module")
def bvh():
    return loaders.load(BVH)


@pytest.fixture(scope="module")
def fbx(bvh):
    """The FBX in the BVH's metres (the file's own unit makes a 22 m character, see below)."""
    return load_fbx(FBX, scale=bvh[0].source_info["scale"] / BLENDER_UNITS_PER_BVH_UNIT)


@pytest.fixture(scope="module")
def ragdolls(bvh, fbx):
    return build_ragdoll(*bvh), build_ragdoll(*fbx)


# --- Blender's export of the CMU walk ------------------------------------------------------


def test_what_blender_wrote(fbx, bvh):
    rig, (motion,) = fbx
    bvh_rig, (bvh_motion,) = bvh
    # Blender keeps the BVH's names (no prefix, same case) and its order; it wrote no leaf bones,
    # so the BVH's 7 End Sites are gone.
    assert rig.source_format == "fbx" and rig.joint_names == bvh_rig.joint_names
    assert np.array_equal(rig.parents, bvh_rig.parents)
    assert rig.end_sites == {} and len(bvh_rig.end_sites) == 7
    info = rig.source_info
    assert info["unit_meters"] == pytest.approx(0.01) and info["up_axis"] == "Y"
    assert info["axes"] == {"right": "+X", "up": "+Y", "front": "+Z"}
    assert info["skinned"] and info["bind_pose"] and info["node_names"] == list(rig.joint_names)
    assert info["creator"].startswith("Blender") and info["version"] == 7400
    # One take, "<armature>|<action>", spanning the BVH's frames exactly at its rate (the BVH's
    # frame time 0.0083333 s is 120.00048 fps; Blender stores 120.00047922).
    assert motion.name == "cmu_131_01_walk|cmu_131_01_walk" == info["stacks"][0]["name"]
    assert motion.num_frames == bvh_motion.num_frames == 994
    assert motion.fps == pytest.approx(bvh_motion.fps, rel=1e-6)


def test_world_positions_match_the_bvh(fbx, bvh):
    """Every joint, every frame: the issue asks for 1 cm, float32 keys give ~2 micrometres. The
    rest poses differ in rotation (Blender's bones point along their length) but not position."""
    pos, _ = skeleton.motion_fk(fbx[0], fbx[1][0])
    ref, _ = skeleton.motion_fk(bvh[0], bvh[1][0])
    assert np.abs(pos - ref).max() < 1e-4
    assert np.abs(fbx[0].rest_pose()[0] - bvh[0].rest_pose()[0]).max() < 1e-6


def _hinges(ragdoll) -> dict:
    """(body name, axis) -> (world axis at rest, lower, upper) of each hinge."""
    topo = ragdoll.topology
    out = {}
    for h, (b, a) in enumerate(zip(ragdoll.hinge_body, ragdoll.hinge_axis)):
        j = topo.kept[b]
        axis = quat.rotate(topo.rest_rot[j], ragdoll.axes[b, a])
        out[ragdoll.rig.joint_names[j], int(a)] = (axis, ragdoll.lower[h], ragdoll.upper[h])
    return out


def test_ragdoll_matches_the_bvh(ragdolls):
    """Same bodies, DoF within 2, mass within 3 % (measured -0.5 %: the leaf bodies without End
    Sites), limits within 3 degrees (measured 0.03) about the same world axes (a hinge's axis may
    point the other way, its limits then mirrored, since the rest frames differ)."""
    ref, got = ragdolls
    names = [[rd.rig.joint_names[j] for j in rd.topology.kept] for rd in ragdolls]
    assert names[1] == names[0]
    assert abs(len(got.lower) - len(ref.lower)) <= 2
    assert got.model.body_mass.sum() == pytest.approx(ref.model.body_mass.sum(), rel=0.03)
    hinges_ref, hinges = _hinges(ref), _hinges(got)
    for key in hinges_ref.keys() & hinges.keys():
        (axis_ref, *limits_ref), (axis, lower, upper) = hinges_ref[key], hinges[key]
        sign = np.sign(axis @ axis_ref)
        assert abs(axis @ axis_ref) > math.cos(math.radians(3)), key
        limits = (lower, upper) if sign > 0 else (-upper, -lower)
        assert np.degrees(np.abs(np.subtract(limits, limits_ref))).max() < 3, key


def test_scale_none_reads_the_unit_and_guesses_an_inhuman_size(fbx, bvh):
    """The file says centimetres, which makes its character 22 m between the joints (Blender took
    the BVH's units for metres): with scale None the height guess brings it to the BVH's size;
    `scale` is then exactly the BVH's unit over Blender's 100, and a given scale is kept."""
    rig, (motion,) = loaders.load(FBX)
    assert rig.source_info["scale_guessed"] and rig.source_info["unit_meters"] == 0.01
    assert rig.source_info["scale"] == pytest.approx(fbx[0].source_info["scale"], rel=1e-12)
    np.testing.assert_allclose(rig.rest_pose()[0], bvh[0].rest_pose()[0], atol=1e-6)
    np.testing.assert_allclose(motion.translations, fbx[1][0].translations, atol=1e-9)
    as_file, _ = load_fbx(FBX, scale=0.01)
    assert as_file.source_info["scale"] == 0.01 and not as_file.source_info["scale_guessed"]
    assert np.ptp(as_file.rest_pose()[0], axis=0).max() > 20


def _damaged(tmp_path, kind):
    data = FBX.read_bytes()
    content = {
        "truncated": data[: len(data) // 2],
        "header-only": data[:100],
        "wrong-magic": b"Kaydara FBX Binaro" + data[18:],
        "text": b"hello, this is not an FBX file\n",
        "bvh": BVH.read_bytes(),
        "empty": b"",
    }[kind]
    path = tmp_path / f"{kind}.fbx"
    path.write_bytes(content)
    return path


@pytest.mark.parametrize(
    "kind, pattern",
    [
        ("truncated", r"truncated or damaged binary FBX file \(ufbx: Bad DEFLATE data\)"),
        ("header-only", r"truncated or damaged binary FBX file"),
        ("wrong-magic", r"not a readable FBX file \(ufbx: Not an FBX file\); it starts with b'Kaydara FBX Binaro"),
        ("text", r"not a readable FBX file .* it starts with b'hello"),
        ("bvh", r"not a readable FBX file .* it starts with b'HIERARCHY"),
        ("empty", r"not a readable FBX file \(ufbx: Empty file\)"),
        ("missing", r"file not found"),
    ],
)
def test_unreadable_files(tmp_path, kind, pattern):
    path = tmp_path / "missing.fbx" if kind == "missing" else _damaged(tmp_path, kind)
    with pytest.raises(RigImportError, match=pattern) as e:
        loaders.load(path)
    assert str(e.value).startswith(f"{path}: ") and "\n" not in str(e.value)


# --- hand-written FBX ASCII files ------------------------------------------------------------

KTIME = 46186158000  # FBX time ticks per second
# UpAxis, UpAxisSign, FrontAxis, FrontAxisSign, CoordAxis, CoordAxisSign
Y_UP = (1, 1, 2, 1, 0, 1)  # Maya, Blender's export
Z_UP = (2, 1, 1, -1, 0, 1)  # 3ds Max
LEFT_HANDED = (1, 1, 2, 1, 0, -1)


class Bone(NamedTuple):
    name: str
    parent: int  # index in the file's bone list, -1: the scene root
    translation: tuple = (0, 0, 0)
    props: Mapping = MappingProxyType({})  # more vector properties: "PreRotation", "Lcl Rotation"...
    kind: str = "LimbNode"


def fbx_text(bones, keys=(), axes=Y_UP, unit=1.0, skin=()) -> str:
    """An FBX 7.4 ASCII file at 30 fps (TimeMode 6), with UnitScaleFactor `unit` (cm per unit).

    keys: (bone index, "Lcl Rotation"..., axis, values at 0, 0.5 and 1 s), linear curves of one
      stack "Take 001" from 0 to 1 s; no keys, no stack.
    skin: indices of the bones that a skin binds (to a one-triangle mesh).
    """
    names = ("UpAxis", "UpAxisSign", "FrontAxis", "FrontAxisSign", "CoordAxis", "CoordAxisSign")
    settings = [f'P: "{n}", "int", "Integer", "",{v}' for n, v in zip(names, axes)]
    settings += [f'P: "UnitScaleFactor", "double", "Number", "",{unit}', 'P: "TimeMode", "enum", "", "",6']
    objects, links = [], []
    for i, b in enumerate(bones):
        props = {"Lcl Translation": b.translation, **b.props}
        flag = "Skeleton" if b.kind == "LimbNode" else b.kind
        objects += [f'NodeAttribute: {2000 + i}, "NodeAttribute::{b.name}", "{b.kind}" {{', f'TypeFlags: "{flag}"', "}"]
        objects += [f'Model: {1000 + i}, "Model::{b.name}", "{b.kind}" {{', "Version: 232", "Properties70: {"]
        objects += [f'P: "{k}", "{k}", "", "A",{",".join(map(str, v))}' for k, v in props.items()] + ["}", "}"]
        links += [f'C: "OO",{2000 + i},{1000 + i}', f'C: "OO",{1000 + i},{1000 + b.parent if b.parent >= 0 else 0}']
    if keys:
        objects += ['AnimationStack: 3000, "AnimStack::Take 001", "" {', "Properties70: {"]
        objects += ['P: "LocalStart", "KTime", "Time", "",0', f'P: "LocalStop", "KTime", "Time", "",{KTIME}', "}", "}"]
        objects += ['AnimationLayer: 3001, "AnimLayer::BaseLayer", "" {', "}"]
        links.append('C: "OO",3001,3000')
    for k, (bone, prop, axis, values) in enumerate(keys):
        node, curve = 4000 + 2 * k, 4001 + 2 * k
        objects += [f'AnimationCurveNode: {node}, "AnimCurveNode::{prop[4]}", "" {{', "}"]
        objects += [f'AnimationCurve: {curve}, "AnimCurve::", "" {{', "Default: 0", "KeyVer: 4009"]
        objects += [f"KeyTime: *3 {{\na: 0,{KTIME // 2},{KTIME}\n}}", f"KeyValueFloat: *3 {{\na: {','.join(map(str, values))}\n}}"]
        objects += ["KeyAttrFlags: *1 {\na: 4\n}", "KeyAttrDataFloat: *4 {\na: 0,0,0,0\n}", "KeyAttrRefCount: *1 {\na: 3\n}", "}"]
        links += [f'C: "OO",{node},3001', f'C: "OP",{node},{1000 + bone}, "{prop}"', f'C: "OP",{curve},{node}, "d|{axis}"']
    if skin:
        objects += ['Geometry: 5000, "Geometry::Body", "Mesh" {', "Vertices: *9 {\na: 0,0,0,0,1,0,1,0,0\n}"]
        objects += ["PolygonVertexIndex: *3 {\na: 0,1,-3\n}", "}"]
        objects += ['Model: 5001, "Model::Body", "Mesh" {', "}", 'Deformer: 5002, "Deformer::Skin", "Skin" {', "}"]
        links += ['C: "OO",5001,0', 'C: "OO",5000,5001', 'C: "OO",5002,5000']
        for k, bone in enumerate(skin):
            objects += [f'Deformer: {5100 + k}, "SubDeformer::{bones[bone].name}", "Cluster" {{']
            objects += ["Indexes: *1 {\na: 0\n}", "Weights: *1 {\na: 1\n}", "}"]
            links += [f'C: "OO",{5100 + k},5002', f'C: "OO",{1000 + bone},{5100 + k}']
    lines = ["; FBX 7.4.0 project file", "FBXHeaderExtension: {", "FBXHeaderVersion: 1003", "FBXVersion: 7400", "}"]
    lines += ["GlobalSettings: {", "Version: 1000", "Properties70: {", *settings, "}", "}"]
    lines += ["Objects: {", *objects, "}", "Connections: {", *links, "}"]
    return "\n".join(lines) + "\n"


def write(tmp_path, name, *args, **kwargs):
    path = tmp_path / name
    path.write_text(fbx_text(*args, **kwargs))
    return path


MIXAMO = [
    Bone("mixamorig:Hips", -1, (0, 100, 0)),
    Bone("mixamorig:Spine", 0, (0, 10, 0), {"PreRotation": (0, 0, 90)}),
    Bone("mixamorig:Head", 1, (0, 10, 0)),
    Bone("mixamorig:HeadTop_End", 2, (0, 5, 0)),
    Bone("left:Foot", 0, (10, -50, 0)),
    Bone("right:Foot", 0, (-10, -50, 0)),
]
MIXAMO_KEYS = [(1, "Lcl Rotation", "X", (0, 45, 90)), (4, "Lcl Rotation", "Y", (0, 10, 20)), (5, "Lcl Rotation", "Y", (0, -10, -20))]
NAN_KEYS = [(1, "Lcl Rotation", "X", (0, "nan", 90))]


def test_unnamed_and_equal_bone_names_become_unique(tmp_path):
    bones = [Bone("Hips", -1, (0, 100, 0)), Bone("", 0, (0, 10, 0)), Bone("Leg", 0, (10, -10, 0)), Bone("Leg", 0, (-10, -10, 0))]
    keys = [(1, "Lcl Rotation", "X", (0, 10, 20))] + [(j, "Lcl Rotation", "Y", (0, 10, 20)) for j in (2, 3)]
    rig, _ = load_fbx(write(tmp_path, "names.fbx", bones, keys))
    assert rig.joint_names == ("Hips", "bone_1", "Leg", "Leg_1")


def test_pre_rotation_namespaces_and_end_bones(tmp_path):
    """The spine turns 90 degrees about Z (pre-rotation) then 0..90 about X (animated), in a Y-up
    centimetre file: the head, 10 cm above the spine, sweeps from -X to -Y (Z-up) at 1.1 m.
    Namespaces go unless two names would collide; the still leaf HeadTop_End is the head's End Site."""
    rig, (motion,) = load_fbx(write(tmp_path, "mixamo.fbx", MIXAMO, MIXAMO_KEYS))
    assert rig.joint_names == ("Hips", "Spine", "Head", "left:Foot", "right:Foot")
    assert rig.source_info["node_names"][:3] == ["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Head"]
    assert rig.source_info["end_site_names"] == {2: "mixamorig:HeadTop_End"} and not rig.source_info["skinned"]
    np.testing.assert_allclose(rig.end_sites[2], [0, 0, 0.05], atol=1e-12)  # 5 cm along the head's own up (file Y)
    assert motion.name == "Take 001" and motion.fps == 30 and motion.num_frames == 31
    pos, _ = skeleton.motion_fk(rig, motion)
    for frame, angle in ((0, 0.0), (15, math.pi / 4), (30, math.pi / 2)):
        np.testing.assert_allclose(pos[frame, 2], [-0.1 * math.cos(angle), -0.1 * math.sin(angle), 1.1], atol=1e-6)
    np.testing.assert_allclose(pos[:, 3], np.broadcast_to([0.1, 0, 0.5], pos[:, 3].shape), atol=1e-9)


@pytest.mark.parametrize(
    "axes, unit, scale, metres",
    [(Y_UP, 1.0, None, 0.01), (Z_UP, 2.54, None, 0.0254), (Y_UP, 1.0, 0.001, 0.001)],
    ids=["y-up-cm", "z-up-inch", "scale-argument"],
)
def test_axes_and_units(tmp_path, axes, unit, scale, metres):
    """Hips 100 units up, the spine 10 units to the front (Z-up's -Y) and 10 to the right (+X)."""
    up, front = np.eye(3)[axes[0]] * axes[1], np.eye(3)[axes[2]] * axes[3]
    bones = [Bone("Hips", -1, tuple(100 * up)), Bone("Spine", 0, tuple(10 * front + [10, 0, 0]))]
    path = write(tmp_path, "axes.fbx", bones, [(1, "Lcl Rotation", "X", (0, 10, 20))], axes=axes, unit=unit)
    rig, (motion,) = load_fbx(path, scale=scale)
    expected = np.array([[0, 0, 100], [10, -10, 100]]) * metres
    np.testing.assert_allclose(rig.rest_pose()[0], expected, atol=1e-9)
    np.testing.assert_allclose(skeleton.motion_fk(rig, motion)[0][0], expected, atol=1e-9)
    assert rig.source_info["scale"] == pytest.approx(metres) and rig.source_info["unit_meters"] == pytest.approx(unit / 100)


def test_skin_armature_and_unskinned_bones(tmp_path):
    """Blender's layout: an armature Null turned -90 degrees about X and scaled 100 (its bones in
    Z-up metres inside a Y-up centimetre file). Joints are the skinned bones and the bones between
    them; the armature folds into the root, the unskinned leaf becomes an End Site."""
    bones = [
        Bone("Armature", -1, (0, 0, 0), {"Lcl Rotation": (-90, 0, 0), "Lcl Scaling": (100, 100, 100)}, "Null"),
        Bone("Hips", 0, (0, 0, 1)),
        Bone("Twist", 1, (0, 0, 0.05)),
        Bone("Spine", 2, (0, 0, 0.05)),
        Bone("Spine_end", 3, (0, 0, 0.1)),
    ]
    rig, (motion,) = load_fbx(write(tmp_path, "skin.fbx", bones, [(3, "Lcl Rotation", "X", (0, 10, 20))], skin=(1, 3)))
    assert rig.joint_names == ("Hips", "Twist", "Spine") and rig.source_info["skinned"]
    assert rig.source_info["end_site_names"] == {2: "Spine_end"}
    np.testing.assert_allclose(rig.rest_pose()[0], [[0, 0, 1], [0, 0, 1.05], [0, 0, 1.1]], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(rig.end_sites[2]), 0.1, atol=1e-9)
    np.testing.assert_allclose(skeleton.motion_fk(rig, motion)[0][:, 2], np.broadcast_to([0, 0, 1.1], (31, 3)), atol=1e-9)


def test_rig_without_animation(tmp_path):
    path = write(tmp_path, "still.fbx", MIXAMO[:3])
    rig, motions = load_fbx(path)
    assert motions == [] and rig.joint_names == ("Hips", "Spine")  # the still leaf Head is an End Site
    with pytest.raises(RigImportError, match=r"still\.fbx: no animation"):
        loaders.load(path)


@pytest.mark.parametrize(
    "name, bones, keys, kwargs, pattern",
    [
        ("nulls", [Bone("Root", -1, kind="Null"), Bone("Child", 0, kind="Null")], (), {}, r"no skeleton: the file has no skin and no bone"),
        ("nan", MIXAMO, NAN_KEYS, {}, r"\(animation stack 'Take 001', frame \d+\): non-finite \(NaN or inf\) transform of node 'mixamorig:Spine'"),
        ("many", [Bone("Hips", -1)] + [Bone(f"b{i}", 0) for i in range(512)], (), {}, r"513 joints; at most 512 per rig"),
        ("two", [Bone("A", -1), Bone("B", -1)], (), {}, r"2 separate skeletons, whose top bones are \['A', 'B'\]; one is needed"),
        ("left", MIXAMO, MIXAMO_KEYS, {"axes": LEFT_HANDED}, r"axes right -X, up \+Y, front \+Z are not a right-handed frame"),
    ],
    ids=["no-skeleton", "nan-key", "too-many-joints", "two-skeletons", "left-handed"],
)
def test_bad_content(tmp_path, name, bones, keys, kwargs, pattern):
    path = write(tmp_path, f"{name}.fbx", bones, keys, **kwargs)
    with pytest.raises(RigImportError, match=pattern) as e:
        loaders.load(path)
    assert str(e.value).startswith(f"{path}") and "\n" not in str(e.value)


def test_no_ufbx_object_outlives_a_load(tmp_path):
    """ufbx 0.0.5's wrappers need the importer's reference counting (see `fbx._pin`): a load,
    failed or not, leaves no ufbx object behind, and the garbage collector survives it."""
    paths = [write(tmp_path, "ok.fbx", MIXAMO, MIXAMO_KEYS), write(tmp_path, "nan.fbx", MIXAMO, NAN_KEYS)]
    errors = []
    for path in paths * 2:
        try:
            load_fbx(path)
        except RigImportError as e:
            errors.append(e)  # its traceback kept alive too
    gc.collect()
    assert len(errors) == 2
    assert [o for o in gc.get_objects() if type(o).__module__ == "ufbx"] == []

"""glTF importer and writer against the real files (the CMU walk as Blender exports it, CesiumMan),
their BVH / USDZ twins, hand-made tiny files, and the Khronos validator where it is installed."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from gltf_files import write_gltf
from shared_data import DATA

from physanim_jax.geometry import quat
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import gltf, loaders, skeleton
from physanim_jax.rig.skeleton import RigImportError

CMU_GLB = DATA / "gltf" / "cmu_131_01_walk_blender.glb"
CMU_BVH = DATA / "bvh" / "cmu_131_01_walk.bvh"
CESIUM_GLB = DATA / "gltf" / "CesiumMan.glb"
CESIUM_USDZ = DATA / "usd" / "CesiumMan.usdz"


@pytest.fixture(scope="module")
def cmu():
    return loaders.load(CMU_GLB)


@pytest.fixture(scope="module")
def cmu_bvh():
    return loaders.load(CMU_BVH)


@pytest.fixture(scope="module")
def cesium():
    return loaders.load(CESIUM_GLB)


@pytest.fixture(scope="module")
def cesium_usd():
    return loaders.load(CESIUM_USDZ)


def varied(motion):
    """Another clip of the same rig: every joint turned a little about its z, the root moved."""
    turn = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.3 * np.sin(np.arange(motion.num_frames) / 10.0))[:, None]
    return motion.replace(rotations=quat.mul(motion.rotations, turn), translations=motion.translations + [0.1, 0.0, 0.0])


@pytest.fixture(scope="module")
def written(tmp_path_factory, cmu, cesium, cmu_bvh, cesium_usd):
    """name -> (output path, the rig and tracks written): the CMU glb and CesiumMan written back
    into their sources (.glb and .gltf), the BVH rig as a skeleton-only .glb, the USDZ CesiumMan
    as a skeleton-only .glb with its skinned mesh."""
    folder = tmp_path_factory.mktemp("gltf_out")
    out = {}
    for name, (rig, motions), source, suffix in [
        ("cmu", cmu, CMU_GLB, ".glb"),
        ("cesium", cesium, CESIUM_GLB, ".gltf"),
        ("bvh", cmu_bvh, None, ".glb"),
        ("usd", cesium_usd, None, ".glb"),
    ]:
        tracks = {"simulated": varied(motions[0]), "reference": motions[0]}
        path = folder / f"{name}{suffix}"
        meshes = loaders.load_skinned_meshes(rig) if name == "usd" else ()
        gltf.save_gltf(rig, tracks, path, source=source, meshes=meshes)
        out[name] = (path, rig, tracks)
    return out


# --- the real files -------------------------------------------------------------------------


def test_cmu_rig_is_the_bvh_skeleton(cmu, cmu_bvh):
    (rig, (m,)), (bvh_rig, _) = cmu, cmu_bvh
    # Blender keeps the BVH's names and depth-first order; its extra root "neutral_bone" (a
    # skin joint beside the armature's root) is dropped.
    assert rig.joint_names == bvh_rig.joint_names and list(rig.parents) == list(bvh_rig.parents)
    info = rig.source_info
    assert info["dropped_joints"] == ["neutral_bone"] and info["skins"] == 1 and len(info["joint_nodes"]) == 31
    # Blender's BVH import kept BVH units as metres (30 m tall): the CMU unit is guessed.
    assert info["scale"] == bvh_rig.source_info["scale"] == pytest.approx(0.056444) and info["scale_guessed"]
    # 994 keys at 1/120 s: 994 frames at 120 fps, like the BVH's.
    assert (m.name, m.fps, m.num_frames, rig.source_format) == ("cmu_131_01_walk", 120.0, 994, "gltf")
    assert rig.end_sites == {}  # Blender writes no leaf bones for BVH End Sites
    np.testing.assert_allclose(rig.rest_pose()[0], bvh_rig.rest_pose()[0], atol=1e-6)


def test_cesium_rig_is_the_usdz_skeleton(cesium, cesium_usd):
    (rig, (m,)), (usd_rig, (usd_m,)) = cesium, cesium_usd

    # Same names and hierarchy; the skin lists joints breadth first, the USDZ depth first.
    def parent_names(r):
        return {n: r.joint_names[p] if p >= 0 else None for n, p in zip(r.joint_names, r.parents)}

    assert parent_names(rig) == parent_names(usd_rig) and rig.joint_names[0] == usd_rig.joint_names[0]
    # Keys 1/24 s to 2 s: 48 frames at 24 fps. Its "Z_UP" and "Armature" matrix nodes sit above the root.
    assert (m.name, m.fps, m.num_frames) == ("animation_0", 24.0, usd_m.num_frames)
    assert rig.source_info["scale"] == 1.0 and not np.allclose(rig.source_info["root_ancestors_world"], np.eye(4))


@pytest.mark.parametrize(
    "name, twin, tolerance",
    # Measured: 0.023 cm (Blender's keys drift 3e-5 s from 1/120 s steps) and 7e-5 cm.
    [("cmu", "cmu_bvh", 1e-3), ("cesium", "cesium_usd", 1e-5)],
)
def test_world_positions_match_the_twin(request, name, twin, tolerance):
    (rig, (m,)), (rig2, (m2,)) = request.getfixturevalue(name), request.getfixturevalue(twin)
    assert m.num_frames == m2.num_frames
    order = [rig2.index(n) for n in rig.joint_names]
    pos = skeleton.motion_fk(rig, m)[0]
    pos2 = skeleton.motion_fk(rig2, m2)[0][:, order]
    assert np.linalg.norm(pos - pos2, axis=-1).max() < tolerance


def world_limits(ragdoll):
    """(body name, axis) -> (world rest axis, lower, upper) of every hinge."""
    out = {}
    for h, (b, a) in enumerate(zip(ragdoll.hinge_body, ragdoll.hinge_axis)):
        axis = quat.rotate(ragdoll.topology.rest_rot[ragdoll.topology.kept[b]], ragdoll.axes[b, a])
        out[ragdoll.body_names[b], int(a)] = (axis, ragdoll.lower[h], ragdoll.upper[h])
    return out


@pytest.mark.parametrize("name, twin", [("cmu", "cmu_bvh"), ("cesium", "cesium_usd")])
def test_ragdoll_matches_the_twin(request, name, twin):
    ours, theirs = (build_ragdoll(*request.getfixturevalue(n)) for n in (name, twin))
    assert sorted(ours.body_names) == sorted(theirs.body_names)
    assert abs(ours.num_dof - theirs.num_dof) <= 2
    # Measured: CMU -0.48 % (no End Sites: lighter hands and head), CesiumMan 0.
    assert ours.model.body_mass.sum() == pytest.approx(theirs.model.body_mass.sum(), rel=0.03)
    a, b = world_limits(ours), world_limits(theirs)
    assert a.keys() == b.keys()
    for key, (axis, lo, hi) in a.items():
        axis2, lo2, hi2 = b[key]
        # Each rig's own bone frames pick an axis's sign: an opposite axis mirrors the range.
        assert abs(axis @ axis2) > 0.999
        if axis @ axis2 < 0:
            lo, hi = -hi, -lo
        assert np.rad2deg(max(abs(lo - lo2), abs(hi - hi2))) < 3.0, key  # measured: 0.03 deg


# --- writing --------------------------------------------------------------------------------


def view_bytes(doc, index):
    """The bytes of a bufferView, through pygltflib."""
    view = doc.bufferViews[index]
    data = doc.get_data_from_buffer_uri(doc.buffers[view.buffer].uri)
    return data[(view.byteOffset or 0) : (view.byteOffset or 0) + view.byteLength]


def json_of(path):
    """The JSON of a .gltf, or of a .glb's first chunk."""
    data = path.read_bytes()
    if data[:4] != b"glTF":
        return json.loads(data)
    (size,) = struct.unpack_from("<I", data, 12)
    return json.loads(data[20 : 20 + size])


@pytest.mark.parametrize("name, source", [("cmu", CMU_GLB), ("cesium", CESIUM_GLB)])
def test_written_into_source_keeps_it_and_reads_back(written, name, source):
    pygltflib = pytest.importorskip("pygltflib")
    path, rig, tracks = written[name]
    old, new = json_of(source), json_of(path)
    for key in ("nodes", "meshes", "skins", "materials", "images", "textures", "samplers", "scenes", "asset"):
        assert new.get(key) == old.get(key), key
    for key in ("accessors", "bufferViews", "animations"):
        assert new[key][: len(old[key])] == old[key], key
    # The bytes behind every mesh, skin and image, as pygltflib reads them.
    old_doc, new_doc = pygltflib.GLTF2.load(str(source)), pygltflib.GLTF2.load(str(path))
    views = {old_doc.accessors[s.inverseBindMatrices].bufferView for s in old_doc.skins} | {i.bufferView for i in old_doc.images}
    for mesh in old["meshes"]:
        for prim in mesh["primitives"]:
            views |= {old["accessors"][i]["bufferView"] for i in [prim["indices"], *prim["attributes"].values()]}
    for v in sorted(views):
        assert view_bytes(new_doc, v) == view_bytes(old_doc, v), f"bufferView {v}"
    # The source's clip is kept, the tracks come after it, named after them.
    assert [a.name for a in new_doc.animations] == [a.name for a in old_doc.animations] + ["simulated", "reference"]
    rig2, motions = gltf.load_gltf(path)
    assert rig2.joint_names == rig.joint_names
    for track, motion in tracks.items():
        (back,) = [m for m in motions if m.name == track]
        assert back.fps == motion.fps and back.num_frames == motion.num_frames
        np.testing.assert_allclose(back.translations, motion.translations, atol=1e-4)  # measured: 1e-7
        np.testing.assert_allclose(back.rotations, motion.rotations, atol=1e-4)


def test_skeleton_only_reads_back(written):
    path, rig, tracks = written["bvh"]
    rig2, motions = gltf.load_gltf(path)
    assert rig2.joint_names == rig.joint_names and list(rig2.parents) == list(rig.parents)
    np.testing.assert_allclose(rig2.offsets, rig.offsets, atol=1e-6)
    # End Sites were written as "_end" leaves and come back as End Sites.
    assert rig2.end_sites.keys() == rig.end_sites.keys()
    for j, site in rig.end_sites.items():
        np.testing.assert_allclose(rig2.end_sites[j], site, atol=1e-6)
    assert [m.name for m in motions] == ["simulated", "reference"]
    for motion, back in zip(tracks.values(), motions):
        # The BVH's 120.00048 fps comes back exactly (the animation's extras state it).
        assert back.fps == motion.fps and back.num_frames == motion.num_frames
        np.testing.assert_allclose(back.translations, motion.translations, atol=1e-4)
        np.testing.assert_allclose(back.rotations, motion.rotations, atol=1e-4)


def test_writer_refuses_what_it_cannot_write(tmp_path, cmu_bvh, cmu):
    rig, (m,) = cmu_bvh
    with pytest.raises(ValueError, match=r"must end in \.glb or \.gltf"):
        gltf.save_gltf(rig, {"a": m}, tmp_path / "x.fbx")
    with pytest.raises(ValueError, match="no tracks"):
        gltf.save_gltf(rig, {}, tmp_path / "x.glb")
    with pytest.raises(ValueError, match="joints"):
        gltf.save_gltf(
            cmu[0], {"a": m.replace(translations=m.translations[:, :3], rotations=m.rotations[:, :3])}, tmp_path / "x.glb"
        )
    with pytest.raises(ValueError, match="comes from bvh file, not glTF"):
        gltf.save_gltf(rig, {"a": m}, tmp_path / "x.glb", source=CMU_GLB)
    with pytest.raises(ValueError, match="not the file rig"):
        gltf.save_gltf(cmu[0], {"a": cmu[1][0]}, tmp_path / "x.glb", source=CESIUM_GLB)
    assert not list(tmp_path.iterdir())  # nothing half-written


VALIDATOR = Path(__file__).resolve().parents[1] / "tools" / "gltf-validator"
"""The Khronos glTF validator (npm `gltf-validator` 2.0.0-dev.3.10, Apache-2.0, one JS file with no
dependencies), kept in the tests so it runs wherever node is, without a download."""


def validator():
    """The validator's folder (GLTF_VALIDATOR overrides it) if node can load it, else None."""
    if shutil.which("node") is None:
        return None
    module = os.environ.get("GLTF_VALIDATOR", str(VALIDATOR))
    found = subprocess.run(
        ["node", "-e", "require.resolve(process.argv[1])", module], check=False, capture_output=True, timeout=30
    )
    return module if found.returncode == 0 else None


VALIDATE_JS = """
const v = require(process.argv[1]);
const fs = require('fs');
(async () => {
  const out = {};
  for (const f of process.argv.slice(2)) {
    const r = await v.validateBytes(new Uint8Array(fs.readFileSync(f)), {uri: f, maxIssues: 0});
    out[f] = {errors: r.issues.numErrors, messages: r.issues.messages.map(m => m.code + ' ' + m.pointer)};
  }
  console.log(JSON.stringify(out));
})();
"""


def test_khronos_validator_finds_no_error(written):
    module = validator()
    if module is None:
        pytest.skip("node is absent (the Khronos glTF validator runs on node)")
    files = [str(p) for p, _, _ in written.values()]
    run = subprocess.run(["node", "-e", VALIDATE_JS, module, *files], capture_output=True, text=True, timeout=120, check=True)
    report = json.loads(run.stdout)
    # What remains are the sources' own warnings (a skinned mesh under a node, Blender's unused
    # TEXCOORD_0) and, without a mesh, the skeleton-only file's unused skin (an info).
    assert {f: r["errors"] for f, r in report.items()} == {f: 0 for f in files}, report


# --- hand-made files ----------------------------------------------------------------------------


def tiny(mode="LINEAR", armature=None, clips=((0.0, 1.0),), unit=1.0):
    """(JSON, buffer) of a 2-joint leg, Y-up: "Hip" `unit` up, "Knee" `unit` / 2 below it; each
    clip (start, end) turns the knee 0 -> 90 degrees about X and moves the hip +1 along X over
    its span (CUBICSPLINE: zero tangents). `armature`: its parent node's properties (a matrix...)."""
    blob, accessors, views, animations = bytearray(), [], [], []

    def add(values, kind):
        values = np.asarray(values, np.float32)
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": values.nbytes})
        accessors.append({"bufferView": len(views) - 1, "componentType": 5126, "count": len(values), "type": kind})
        if kind == "SCALAR":
            accessors[-1].update(min=[float(values.min())], max=[float(values.max())])
        blob.extend(values.tobytes())
        return len(accessors) - 1

    half = np.sin(np.pi / 4)
    for start, end in clips:
        rot, tr = [[0, 0, 0, 1], [half, 0, 0, half]], [[0, unit, 0], [1, unit, 0]]
        if mode == "CUBICSPLINE":
            rot = [v for q in rot for v in ([0, 0, 0, 0], q, [0, 0, 0, 0])]
            tr = [v for t in tr for v in ([0, 0, 0], t, [0, 0, 0])]
        times = add([start, end], "SCALAR")
        samplers = [
            {"input": times, "output": add(rot, "VEC4"), "interpolation": mode},
            {"input": times, "output": add(tr, "VEC3"), "interpolation": mode},
        ]
        channels = [
            {"sampler": 0, "target": {"node": 2, "path": "rotation"}},
            {"sampler": 1, "target": {"node": 1, "path": "translation"}},
        ]
        animations.append({"channels": channels, "samplers": samplers})
    nodes = [
        {"name": "Armature", "children": [1], **(armature or {})},
        {"name": "Hip", "translation": [0, unit, 0], "children": [2]},
        {"name": "Knee", "translation": [0, -0.5 * unit, 0]},
    ]
    doc = {
        "asset": {"version": "2.0"},
        "nodes": nodes,
        "skins": [{"joints": [1, 2]}],
        "animations": animations,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(blob)}],
    }
    return doc, bytes(blob)


@pytest.mark.parametrize("name, how", [("tiny.glb", ""), ("tiny.gltf", "data"), ("tiny.gltf", "file")])
def test_tiny_file_by_hand(tmp_path, name, how):
    rig, (m,) = gltf.load_gltf(write_gltf(tmp_path / name, *tiny(), how=how))
    assert rig.joint_names == ("Hip", "Knee") and list(rig.parents) == [-1, 0]
    # Keys 1 s apart: sparse, so sampled at 24 fps: 25 frames.
    assert (m.name, m.fps, m.num_frames) == ("animation_0", 24.0, 25)
    pos, _ = skeleton.motion_fk(rig, m)
    # Z-up: the hip 1 m up, the knee below it; at 0.5 s the knee has turned 45 deg and the hip
    # has moved 0.5 m along x.
    np.testing.assert_allclose(pos[0], [[0, 0, 1], [0, 0, 0.5]], atol=1e-6)
    np.testing.assert_allclose(pos[12, 0], [0.5, 0, 1], atol=1e-6)
    assert np.rad2deg(quat.angle(m.rotations[12, 1])) == pytest.approx(45.0, abs=1e-4)
    assert np.rad2deg(quat.angle(m.rotations[-1, 1])) == pytest.approx(90.0, abs=1e-4)


@pytest.mark.parametrize("mode, x_at_quarter, angle_at_half", [("STEP", 0.0, 0.0), ("CUBICSPLINE", 0.15625, 45.0)])
def test_step_and_cubic_spline(tmp_path, mode, x_at_quarter, angle_at_half):
    _, (m,) = gltf.load_gltf(write_gltf(tmp_path / "tiny.gltf", *tiny(mode)))
    # Frame 6 is t = 0.25 s: STEP holds the first key; the spline with zero tangents is
    # 3s^2 - 2s^3 = 0.15625 of the way (a LINEAR key would be 0.25).
    assert m.translations[6, 0, 0] == pytest.approx(x_at_quarter, abs=1e-6)
    assert np.rad2deg(quat.angle(m.rotations[12, 1])) == pytest.approx(angle_at_half, abs=1e-4)
    assert np.rad2deg(quat.angle(m.rotations[-1, 1])) == pytest.approx(90.0, abs=1e-4)


def test_scaled_matrix_ancestor_and_clips_of_different_lengths(tmp_path):
    # A centimetre armature (Blender's "scale 0.01" object), given as a matrix that also turns
    # it 90 degrees about Y; two clips, 1 s and 2 s long.
    m = np.diag([0.01, 0.01, 0.01, 1.0])
    m[:3, :3] = quat.to_matrix(quat.from_axis_angle(np.array([0, 1.0, 0]), np.pi / 2)) * 0.01
    doc, blob = tiny(armature={"matrix": m.T.ravel().tolist()}, clips=((0.0, 1.0), (0.0, 2.0)), unit=100.0)
    path = write_gltf(tmp_path / "cm.gltf", doc, blob)
    rig, motions = gltf.load_gltf(path)
    assert [mo.num_frames for mo in motions] == [25, 49] and rig.source_info["scale"] == 1.0
    np.testing.assert_allclose(rig.rest_pose()[0], [[0, 0, 1], [0, 0, 0.5]], atol=1e-9)
    # The clip moves the hip 1 unit along its x: 1 cm, along the armature's turned x (-Z, +Y in Z-up).
    np.testing.assert_allclose(skeleton.motion_fk(rig, motions[0])[0][-1, 0], [0, 0.01, 1], atol=1e-7)
    # Written back into the file, a clip reads back the same through the scaled, turned ancestor.
    gltf.save_gltf(rig, {"again": motions[1]}, tmp_path / "out.glb", source=path)
    _, back = gltf.load_gltf(tmp_path / "out.glb")
    np.testing.assert_allclose(back[2].translations, motions[1].translations, atol=1e-6)
    np.testing.assert_allclose(back[2].rotations, motions[1].rotations, atol=1e-6)


def test_skin_with_most_joints_and_unanimated_leaf_as_end_site(tmp_path):
    doc, blob = tiny()
    doc["nodes"][2]["children"] = [3]
    doc["nodes"].append({"name": "Knee_end", "translation": [0, -0.4, 0]})
    doc["skins"] = [{"joints": [2]}, {"joints": [1, 2, 3]}]
    rig, _ = gltf.load_gltf(write_gltf(tmp_path / "two_skins.gltf", doc, blob))
    assert rig.joint_names == ("Hip", "Knee") and rig.source_info["skin"] == 1 and rig.source_info["skins"] == 2
    np.testing.assert_allclose(rig.end_sites[1], [0, 0, -0.4], atol=1e-7)
    assert rig.source_info["end_site_nodes"] == {1: 3}


def test_channels_of_other_nodes_are_ignored(tmp_path):
    doc, blob = tiny()
    doc["nodes"].append({"name": "Prop"})
    doc["animations"][0]["channels"].append({"sampler": 1, "target": {"node": 3, "path": "translation"}})
    doc["animations"].append(
        {"channels": [{"sampler": 0, "target": {"node": 3, "path": "rotation"}}], "samplers": doc["animations"][0]["samplers"]}
    )
    _, motions = gltf.load_gltf(write_gltf(tmp_path / "prop.gltf", doc, blob))
    assert len(motions) == 1  # the clip that moves only the prop is no clip of the rig


# --- bad files --------------------------------------------------------------------------------


def corrupt(tmp_path, name, change):
    """A tiny file with `change(doc, blob) -> (doc, blob)` applied."""
    doc, blob = tiny()
    return write_gltf(tmp_path / name, *change(doc, blob))


def nan_key(doc, blob):
    blob = bytearray(blob)
    blob[4:8] = struct.pack("<f", float("nan"))  # the second key time
    return doc, bytes(blob)


def missing_joint(doc, blob):
    doc["skins"][0]["joints"] = [1, 7]
    return doc, blob


def past_the_view(doc, blob):
    doc["accessors"][1]["count"] = 40
    return doc, blob


def no_skin(doc, blob):
    # Without a skin the animated nodes are the skeleton (tests/rig/test_hostile_references.py):
    # without animations either there is none.
    del doc["skins"], doc["animations"]
    return doc, blob


@pytest.mark.parametrize(
    "name, make, message",
    [
        (
            "cut.glb",
            lambda p: p.write_bytes(CMU_GLB.read_bytes()[:100_000]),
            r"truncated \.glb: the header says 496,592 bytes, the file has 100,000",
        ),
        ("magic.glb", lambda p: p.write_bytes(b"glTX" + CMU_GLB.read_bytes()[4:]), r"not a binary glTF: it starts with b'glTX'"),
        (
            "broken.gltf",
            lambda p: p.write_text('{"asset": {"version": "2.0"}, "nodes": [}'),
            r"\(line 1, column 41\): invalid JSON",
        ),
        ("noskin.gltf", lambda p: corrupt(p.parent, p.name, no_skin), r"no skin"),
        ("skin.gltf", lambda p: corrupt(p.parent, p.name, missing_joint), r"\(skin 0\): joint node 7 is not one of the 3"),
        (
            "nan.gltf",
            lambda p: corrupt(p.parent, p.name, nan_key),
            r"\(animation 0, sampler 0, index 1\): non-finite key time nan",
        ),
        (
            "range.gltf",
            lambda p: corrupt(p.parent, p.name, past_the_view),
            r"accessor 1\): accessor out of range: it reads bytes 0 to 640",
        ),
    ],
)
def test_bad_file_is_one_line_naming_it(tmp_path, name, make, message):
    path = tmp_path / name
    make(path)
    with pytest.raises(RigImportError, match=message) as e:
        loaders.load(path)
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)


def test_rig_without_animation(tmp_path):
    doc, blob = tiny()
    doc["animations"] = []
    path = write_gltf(tmp_path / "still.glb", doc, blob)
    rig, motions = gltf.load_gltf(path)  # as load_usd: the rig, no clips
    assert rig.num_joints == 2 and motions == []
    with pytest.raises(RigImportError, match=r"still\.glb: no animation"):
        loaders.load(path)

"""A character's own skinned mesh (`rig.mesh`): CesiumMan read from its glTF and its USDZ twin
agrees, and MuJoCo's skinning of it (the skin `render` draws) lands where UsdSkel's own
skinning puts the points, frame by frame; bad meshes are one line naming the file."""

from __future__ import annotations

import shutil

import mujoco
import numpy as np
import pytest
from gltf_files import read_glb, write_gltf
from pxr import Usd, UsdGeom, UsdSkel
from shared_data import DATA

from physanim_jax.geometry import quat
from physanim_jax.play.render import MESH_GROUP, mesh_bones, pose_mesh, render_model
from physanim_jax.play.write import save_character_gltf
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load, motion_fk
from physanim_jax.rig.loaders import load_skinned_meshes
from physanim_jax.rig.skeleton import RigImportError

CESIUM_GLB = DATA / "gltf" / "CesiumMan.glb"
CESIUM_USDZ = DATA / "usd" / "CesiumMan.usdz"
ARM = DATA / "usd" / "skinnedArm.usda"


@pytest.fixture(scope="module")
def characters(tmp_path_factory):
    """file -> (rig, motions, meshes, ragdoll); "usdz_as.glb": the USDZ CesiumMan and its clip
    written as glTF (`save_character_gltf`: its skeleton, mesh and texture) and read back."""
    out = {}
    for path in (CESIUM_GLB, CESIUM_USDZ, ARM):
        rig, motions = load(path)
        out[path.name] = (rig, motions, load_skinned_meshes(rig), build_ragdoll(rig, motions))
    written = tmp_path_factory.mktemp("mesh") / "usdz_as.glb"
    usd_rig, usd_motions = out[CESIUM_USDZ.name][:2]
    save_character_gltf(usd_rig, {"clip": usd_motions[0]}, written)
    rig, motions = load(written)
    out[written.name] = (rig, motions, load_skinned_meshes(rig), build_ragdoll(rig, motions))
    return out


def test_the_gltf_and_its_usdz_twin_give_the_same_mesh(characters):
    gltf_rig, _, (a,), _ = characters[CESIUM_GLB.name]
    usd_rig, _, (b,), _ = characters[CESIUM_USDZ.name]
    assert a.vertices.shape == (3273, 3) and a.faces.shape == (4672, 3)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert sorted(gltf_rig.joint_names[j] for j in a.bones) == sorted(usd_rig.joint_names[j] for j in b.bones)
    assert 1.4 < np.ptp(b.vertices[:, 2]) < 1.6 and abs(b.vertices[:, 2].min()) < 1e-3  # a person, standing on z = 0
    # The bind spaces differ (glTF's inverse bind matrices leave out the file's Z-up root node),
    # what skinning uses does not: each bone's vertices in that bone's bind frame, and the weights.
    for k, joint in enumerate(a.bones):
        u = [usd_rig.joint_names[j] for j in b.bones].index(gltf_rig.joint_names[joint])
        np.testing.assert_array_equal(a.bone_vertices[k], b.bone_vertices[u])
        np.testing.assert_allclose(a.bone_weights[k], b.bone_weights[u], atol=1e-6)
        local = [quat.rotate(quat.conj(m.bind_rotations[i]), m.vertices[m.bone_vertices[i]] - m.bind_positions[i]) for m, i in ((a, k), (b, u))]
        np.testing.assert_allclose(local[0], local[1], atol=1e-5)
    # The texture and its coordinates: the same image, with USD's bottom-left origin turned to glTF's top left.
    assert a.texture.shape == b.texture.shape == (1024, 1024, 3)
    np.testing.assert_allclose(a.texcoords, b.texcoords, atol=1e-5)
    assert np.abs(a.texture.astype(int) - b.texture.astype(int)).mean() < 1.0


def mujoco_skinned(rig, motion, meshes, ragdoll, frame: int) -> np.ndarray:
    """[V, 3] vertices of the first mesh as MuJoCo skins it, posed at `frame` of `motion`."""
    model = render_model(ragdoll, meshes)
    data = mujoco.MjData(model)
    positions, rotations = motion_fk(rig, motion)
    pose_mesh(data, mesh_bones(model), positions[frame], rotations[frame])
    mujoco.mj_forward(model, data)
    option = mujoco.MjvOption()
    option.skingroup[MESH_GROUP] = True
    scene = mujoco.MjvScene(model, maxgeom=1000)
    mujoco.mjv_updateScene(model, data, option, None, mujoco.MjvCamera(), mujoco.mjtCatBit.mjCAT_ALL, scene)
    return np.asarray(scene.skinvert[: 3 * model.skin_vertnum[0]], np.float64).reshape(-1, 3)


def usdskel_skinned(path, time: float) -> np.ndarray:
    """[P, 3] the first skinned mesh's points as UsdSkel skins them at `time`, in the rig's world."""
    stage = Usd.Stage.Open(str(path))
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root.Find(skel.GetPrim()), Usd.PrimDefaultPredicate)
    mesh = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    code = Usd.TimeCode(time)
    points = UsdGeom.Mesh(mesh).GetPointsAttr().Get(code)
    assert cache.GetSkinningQuery(mesh).ComputeSkinnedPoints(cache.GetSkelQuery(skel).ComputeSkinningTransforms(code), points, code)
    skel_world = np.asarray(UsdGeom.Xformable(skel.GetPrim()).ComputeLocalToWorldTransform(code))
    world = np.concatenate([np.asarray(points, np.float64), np.ones((len(points), 1))], axis=1) @ skel_world
    up = quat.Y_UP_TO_Z_UP if UsdGeom.GetStageUpAxis(stage) == "Y" else quat.IDENTITY
    return UsdGeom.GetStageMetersPerUnit(stage) * quat.rotate(up, world[:, :3])


@pytest.mark.parametrize(
    "name, twin, frame",
    [
        (CESIUM_USDZ.name, CESIUM_USDZ, 20),
        (CESIUM_GLB.name, CESIUM_USDZ, 20),
        (CESIUM_GLB.name, CESIUM_USDZ, 37),
        (ARM.name, ARM, 9),
        ("usdz_as.glb", CESIUM_USDZ, 30),
    ],
)
def test_mujoco_skins_the_mesh_where_usdskel_does(characters, name, twin, frame):
    """The rig's pose at a clip frame, put on the mesh's bones, gives UsdSkel's skinned points
    at that frame's time code; the glTF character against its USDZ twin's skinning too, and the
    USDZ character after a round trip through the glTF writer."""
    rig, motions, meshes, ragdoll = characters[name]
    twin_rig = characters[twin.name][0]
    time = twin_rig.source_info["animation_start_time_codes"][0] + frame * twin_rig.source_info["time_codes_per_second"] / motions[0].fps
    got = mujoco_skinned(rig, motions[0], meshes, ragdoll, frame)
    want = usdskel_skinned(twin, time)
    size = np.ptp(want, axis=0).max()
    assert np.abs(got - want).max() < 1e-4 * size
    assert np.abs(got - meshes[0].vertices).max() > 0.05 * size  # posed away from the bind pose


def test_formats_without_a_mesh_have_none():
    assert load_skinned_meshes(load(DATA / "bvh" / "cmu_131_01_walk.bvh")[0]) == []
    deepmimic = DATA / "deepmimic"
    assert load_skinned_meshes(load(deepmimic / "humanoid3d.txt", [deepmimic / "motions" / "humanoid3d_walk.txt"])[0]) == []


def corrupted(tmp_path, name, change):
    doc, blob = read_glb(CESIUM_GLB)
    change(doc)
    return write_gltf(tmp_path / name, doc, blob)


def fewer_joints(doc):
    doc["skins"][0]["joints"] = doc["skins"][0]["joints"][:-1]  # a leaf: the rig still reads


def picture_of_positions(doc):
    doc["images"][0]["bufferView"] = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["bufferView"]


def short_positions(doc):
    doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["count"] = 100


@pytest.mark.parametrize(
    "change, message",
    [
        (fewer_joints, r"\(mesh 0 primitive 0\): a vertex names joint 18 of a skin of 18"),
        (picture_of_positions, r"\(mesh 0 primitive 0, image 0\): texture is not a readable image"),
        (short_positions, r"\(mesh 0 primitive 0\): JOINTS/WEIGHTS do not have the 100 elements POSITION has"),
    ],
)
def test_a_bad_mesh_is_one_line_naming_the_file(tmp_path, change, message):
    path = corrupted(tmp_path, "bad.glb", change)
    rig, _ = load(path)
    with pytest.raises(RigImportError, match=message) as e:
        load_skinned_meshes(rig)
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)


LOOK = """
over "Model" {
    def Material "Look" {
        token outputs:surface.connect = </Model/Look/Surface.outputs:surface>
        def Shader "Surface" {
            uniform token info:id = "UsdPreviewSurface"
            color3f inputs:diffuseColor.connect = </Model/Look/Texture.outputs:rgb>
            token outputs:surface
        }
        def Shader "Texture" {
            uniform token info:id = "UsdUVTexture"
            asset inputs:file = @TEXTURE@
            float3 outputs:rgb
        }
    }
    over "Arm" (prepend apiSchemas = ["MaterialBindingAPI"]) {
        rel material:binding = </Model/Look>
        texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1), (0, 0), (1, 0), (1, 1), (0, 1), (0, 0), (1, 0), (1, 1), (0, 1)] (
            interpolation = "vertex"
        )
    }
}
"""


@pytest.mark.parametrize("texture", ["../outside.usdz[0/CesiumMan_img0.jpg]", "inside.usdz[0/CesiumMan_img0.jpg]"])
def test_a_usd_texture_is_read_from_the_stage_folder_only(tmp_path, texture):
    """The skinned arm with a textured material: a texture in a package beside the stage is
    read, the same package one folder up is refused."""
    folder = tmp_path / "character"
    folder.mkdir()
    shutil.copy(CESIUM_USDZ, tmp_path / "outside.usdz")
    shutil.copy(CESIUM_USDZ, folder / "inside.usdz")
    shutil.copy(ARM, folder / "arm_base.usda")
    path = folder / "arm.usda"  # the arm as a sublayer (its stage metadata repeated) and the material over it
    head = "#usda 1.0\n(\n    defaultPrim = \"Model\"\n    metersPerUnit = .01\n    upAxis = 'Y'\n    subLayers = [@arm_base.usda@]\n)\n"
    path.write_text(head + LOOK.replace("TEXTURE", texture))
    rig, _ = load(path)
    if texture.startswith(".."):
        with pytest.raises(RigImportError, match=r"outside") as e:
            load_skinned_meshes(rig)
        assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)
    else:
        (mesh,) = load_skinned_meshes(rig)
        assert mesh.texture.shape == (1024, 1024, 3) and mesh.texcoords.shape == (12, 2)

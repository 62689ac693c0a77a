"""The target animation rig: `play` on a trained checkpoint, the BVH, USD and glTF results, the
reference-ragdoll round trip through the same writers, and bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from pxr import Usd, UsdSkel
from shared_data import DATA

from physanim_jax.checkpoints import CheckpointError
from physanim_jax.cli import main
from physanim_jax.geometry import quat
from physanim_jax.play.rollout import PlayResult, load_motions_for, play
from physanim_jax.play.write import write_result
from physanim_jax.ragdoll.mapping import motion_to_qpos, qpos_to_motion
from physanim_jax.rig import RigImportError, load
from physanim_jax.rig.bvh import load_bvh
from physanim_jax.rig.gltf import load_gltf
from physanim_jax.rig.usd import load_usd
from physanim_jax.train.policy import load_policy


@pytest.fixture(scope="module")
def policy(trained_run):
    return load_policy(trained_run)


@pytest.fixture(scope="module")
def result(policy) -> PlayResult:
    return play(policy, duration=1.0)


def test_play_is_deterministic_and_sized(policy, result):
    assert result.simulated.num_frames == result.reference.num_frames == 31  # 1 s at 30 Hz, plus frame 0
    assert result.simulated.fps == pytest.approx(30.0)
    again = play(policy, duration=1.0)
    np.testing.assert_array_equal(result.simulated_qpos, again.simulated_qpos)
    # Frame 0 is the reference pose itself; then the simulation departs from it.
    assert result.tracking_error[0] < 1e-4
    assert result.tracking_error[-1] > result.tracking_error[0]
    assert np.all(np.isfinite(result.tracking_error))


def test_bvh_result_reads_back_with_the_same_hierarchy(result, tmp_path, policy):
    written = write_result(result, tmp_path / "out.bvh")
    assert [p.name for p in written] == ["out.bvh", "out_reference.bvh", "out_tracking_error.csv"]
    rig, motion = load_bvh(written[0], scale=result.rig.source_info["scale"])
    assert rig.joint_names == result.rig.joint_names
    np.testing.assert_array_equal(rig.parents, result.rig.parents)
    assert rig.source_info["channels"] == result.rig.source_info["channels"]
    np.testing.assert_allclose(motion.translations, result.simulated.translations, atol=1e-5)
    rows = (tmp_path / "out_tracking_error.csv").read_text().splitlines()
    assert rows[0] == "frame,time_s,tracking_error_m" and len(rows) == 32


def test_usd_result_has_two_skeletons_of_the_rigs_joint_count(result, tmp_path):
    (out,) = write_result(result, tmp_path / "out.usda")
    stage = Usd.Stage.Open(str(out))
    skeletons = [UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton)]
    animations = [UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation)]
    assert len(skeletons) == len(animations) == 2
    for skel in skeletons:
        assert len(skel.GetJointsAttr().Get()) == result.rig.num_joints
    rig, (motion,) = load_usd(out)
    assert rig.joint_names == result.rig.joint_names
    np.testing.assert_allclose(motion.translations[:, 0], result.simulated.translations[:, 0], atol=1e-5)
    error = stage.GetDefaultPrim().GetAttribute("physanim:tracking_error")
    assert error.Get(error.GetTimeSamples()[-1]) == pytest.approx(result.tracking_error[-1], rel=1e-5)


def kept_axis_angles(ragdoll, motion):
    return motion_to_qpos(ragdoll, motion)[:, ragdoll.qpos_adr]


def round_trip(ragdoll, motion, path, reader):
    """The reference ragdoll (the clip as ragdoll coordinates, no physics) through `play`'s
    writer path and back: qpos -> rig clip -> file -> rig clip -> qpos."""
    qpos = motion_to_qpos(ragdoll, motion)
    clip = qpos_to_motion(ragdoll, qpos, motion.fps)
    result = PlayResult(ragdoll.rig, clip, clip, np.zeros(len(qpos)), None, ragdoll, qpos, qpos)
    write_result(result, path)
    _, back = reader(path)
    back = back[0] if isinstance(back, list) else back
    return qpos, motion_to_qpos(ragdoll, back)


def test_reference_round_trip_bvh(result, tmp_path):
    ragdoll = result.ragdoll
    _, (motion,) = load(ragdoll.rig.source)
    qpos, back = round_trip(ragdoll, motion, tmp_path / "ref.bvh", lambda p: load_bvh(p, scale=ragdoll.rig.source_info["scale"]))
    # The written angles have 6 decimals of a degree.
    np.testing.assert_allclose(back[:, ragdoll.qpos_adr], qpos[:, ragdoll.qpos_adr], atol=1e-5)
    np.testing.assert_allclose(back[:, :3], qpos[:, :3], atol=1e-5)
    # ... and the kept axes of the source clip itself come back.
    np.testing.assert_allclose(back[:, ragdoll.qpos_adr], kept_axis_angles(ragdoll, motion), atol=1e-5)


def test_reference_round_trip_usd(tmp_path):
    from physanim_jax.ragdoll import build_ragdoll

    rig, motions = load(DATA / "usd" / "CesiumMan.usdz")
    ragdoll = build_ragdoll(rig, motions)
    qpos, back = round_trip(ragdoll, motions[0], tmp_path / "ref.usda", load_usd)
    np.testing.assert_allclose(back[:, ragdoll.qpos_adr], qpos[:, ragdoll.qpos_adr], atol=1e-4)
    np.testing.assert_allclose(back[:, :3], qpos[:, :3], atol=1e-5)
    dq = quat.angle(quat.mul(quat.conj(back[:, 3:7]), qpos[:, 3:7]))
    assert np.max(dq) < 1e-4


def test_gltf_result_of_a_non_gltf_character_is_skeleton_only(result, tmp_path):
    (out,) = write_result(result, tmp_path / "out.glb")
    rig, motions = load_gltf(out)
    assert rig.joint_names == result.rig.joint_names and list(rig.parents) == list(result.rig.parents)
    assert [m.name for m in motions] == ["simulated", "reference"]
    for back, track in zip(motions, (result.simulated, result.reference)):
        np.testing.assert_allclose(back.translations, track.translations, atol=1e-5)
        np.testing.assert_allclose(np.abs(np.sum(back.rotations * track.rotations, axis=-1)), 1.0, atol=1e-6)


def test_reference_round_trip_gltf_into_the_characters_own_file(tmp_path):
    """On a glTF character the result is its own file plus two animations: the mesh, skin and
    materials as they were, and the "reference" animation reads back as the source clip."""
    from physanim_jax.ragdoll import build_ragdoll

    source = DATA / "gltf" / "CesiumMan.glb"
    rig, motions = load(source)
    ragdoll = build_ragdoll(rig, motions)
    qpos = motion_to_qpos(ragdoll, motions[0])
    clip = qpos_to_motion(ragdoll, qpos, motions[0].fps)
    (out,) = write_result(PlayResult(rig, clip, clip, np.zeros(len(qpos)), None, ragdoll, qpos, qpos), tmp_path / "r.glb")
    pygltflib = pytest.importorskip("pygltflib")
    old, new = pygltflib.GLTF2.load(str(source)), pygltflib.GLTF2.load(str(out))
    assert [a.name for a in new.animations] == [a.name for a in old.animations] + ["simulated", "reference"]
    old_json, new_json = json.loads(old.to_json()), json.loads(new.to_json())
    for key in ("meshes", "skins", "materials", "images", "textures", "nodes"):
        assert new_json.get(key) == old_json.get(key), key
    assert new.binary_blob()[: len(old.binary_blob())] == old.binary_blob()  # new data only appended
    _, back = load_gltf(out)
    (ref,) = [m for m in back if m.name == "reference"]
    np.testing.assert_allclose(motion_to_qpos(ragdoll, ref)[:, ragdoll.qpos_adr], qpos[:, ragdoll.qpos_adr], atol=1e-4)
    np.testing.assert_allclose(ref.translations, clip.translations, atol=1e-4)


def test_gltf_result_needs_the_characters_file(tmp_path):
    from physanim_jax.ragdoll import build_ragdoll

    shutil.copy(DATA / "gltf" / "CesiumMan.glb", tmp_path / "c.glb")
    rig, motions = load(tmp_path / "c.glb")
    ragdoll = build_ragdoll(rig, motions)
    qpos = motion_to_qpos(ragdoll, motions[0])
    clip = qpos_to_motion(ragdoll, qpos, motions[0].fps)
    (tmp_path / "c.glb").unlink()
    with pytest.raises(FileNotFoundError, match="c.glb: the character's glTF file is gone"):
        write_result(PlayResult(rig, clip, clip, np.zeros(len(qpos)), None, ragdoll, qpos, qpos), tmp_path / "r.glb")
    assert not (tmp_path / "r.glb").exists()


def test_cli_play(trained_run, tmp_path, capsys):
    assert main(["play", str(trained_run), "--duration", "0.5", "--out", str(tmp_path / "r.usda")]) == 0
    assert "position error" in capsys.readouterr().out
    assert (tmp_path / "r.usda").stat().st_size > 1000


def test_unwritable_output_is_refused_before_simulating(trained_run, tmp_path, capsys):
    assert main(["play", str(trained_run), "--out", str(tmp_path / "missing" / "r.bvh")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["play", str(trained_run), "--out", str(tmp_path / "r.fbx")]) == 2
    assert not list(tmp_path.iterdir())


def test_missing_or_corrupted_checkpoint(trained_run, tmp_path, capsys):
    assert main(["play", str(tmp_path / "nothing"), "--out", str(tmp_path / "r.bvh")]) == 2
    assert "does not exist" in capsys.readouterr().err
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    for p in (run / "checkpoints").rglob("*"):
        if p.is_file() and p.parent.name == "character":
            p.write_text("{not json")
    assert main(["play", str(run), "--out", str(tmp_path / "r.bvh")]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert not (tmp_path / "r.bvh").exists()


def test_a_motion_of_another_rig_is_refused(policy):
    other = DATA / "usd" / "CesiumMan.usdz"
    with pytest.raises(RigImportError, match="another rig"):
        load_motions_for(policy, [other])


def test_a_corrupted_step_folder_names_itself(trained_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    step = max(p for p in (run / "checkpoints").iterdir() if p.name.isdigit())
    for p in (step / "state").rglob("*"):
        if p.is_file() and "metadata" not in p.name:
            p.write_bytes(b"\0" * 64)
    with pytest.raises(CheckpointError, match=step.name):
        load_policy(run)

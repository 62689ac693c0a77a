"""The `physanim` command line, run as a user runs it (in-process through `main`)."""


import mujoco
import pytest

from physanim_jax.cli import main
from shared_data import DATA



def test_ragdoll_default_character_report_and_mjcf(tmp_path, capsys):
    out = tmp_path / "ragdoll.xml"
    assert main(["ragdoll", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| This ragdoll" in text and "Llobera et al. 2021" in text
    # The bundled walk and its mirror; the pairs the ragdoll is symmetric over.
    assert "2 clip(s)" in text and "Symmetry: 12 pairs (LHipJoint/RHipJoint, LeftHip/RightHip," in text
    assert "plane normal (1, -0.02, 0)" in text
    assert "N_obs = N_dof + N_observed_bodies * 6 * 2 + N_stats = 42 + 6 * 12 + 15 = 129" in text
    assert "N_obs of the 'drecon_pose' observation (the environment's default): 267" in text  # 4 * 42 + 27 + 72
    assert "LeftKnee" in text and "swing1 [" in text
    model = mujoco.MjModel.from_xml_path(str(out))
    assert model.nu == 42 and model.nbody == 20  # world + 19 bodies


def test_ragdoll_deepmimic_with_motion(capsys):
    code = main(["ragdoll", str(DATA / "deepmimic/humanoid3d.txt"), "--motion", str(DATA / "deepmimic/motions/humanoid3d_walk.txt")])
    assert code == 0
    assert "Ragdoll of 'humanoid3d'" in capsys.readouterr().out


@pytest.mark.parametrize("rig", ["fbx/cmu_131_01_walk_blender.fbx", "gltf/cmu_131_01_walk_blender.glb"])
def test_ragdoll_from_fbx_and_gltf_is_the_bvhs(rig, capsys):
    """The CMU walk as Blender wrote it gives the bundled BVH's ragdoll (units guessed from the
    height, as the file's say 22 m)."""
    assert main(["ragdoll", str(DATA / rig)]) == 0
    assert _dof(capsys.readouterr().out) == 42


def _dof(text):
    line = next(l for l in text.splitlines() if l.startswith("| This ragdoll"))
    return int(line.split("|")[3])


def test_ragdoll_overrides_change_the_ragdoll(capsys):
    assert main(["ragdoll", "ragdoll.dof_threshold_deg=30"]) == 0
    strict = capsys.readouterr().out
    assert main(["ragdoll", "ragdoll.dof_threshold_deg=1"]) == 0
    loose = capsys.readouterr().out
    assert _dof(strict) < _dof(loose)


def test_ragdoll_help_points_at_the_config_instead_of_restating_defaults(capsys):
    with pytest.raises(SystemExit) as e:
        main(["ragdoll", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    text = " ".join(text.split())  # argparse wraps lines
    assert "RagdollConfig" in text and "default" not in text.replace("its default", "")


def test_ragdoll_overrides_after_options_and_rig_keys(tmp_path, capsys):
    # KEY=VALUE after an option still counts; the rig section takes train's keys too.
    out = tmp_path / "r.xml"
    rig, clip = DATA / "deepmimic/humanoid3d.txt", DATA / "deepmimic/motions/humanoid3d_walk.txt"
    assert main(["ragdoll", f"rig.path={rig}", "--out", str(out), f"rig.motions=[{clip}]", "ragdoll.density=500"]) == 0
    assert "Ragdoll of 'humanoid3d'" in capsys.readouterr().out
    light = mujoco.MjModel.from_xml_path(str(out))
    assert main(["ragdoll", str(rig), "--motion", str(clip), "--out", str(out)]) == 0
    default = mujoco.MjModel.from_xml_path(str(out))
    assert light.body_mass.sum() == pytest.approx(default.body_mass.sum() / 2)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["ragdoll", "/no/such/rig.bvh"], "/no/such/rig.bvh: cannot read file"),
        (["ragdoll", "rig.obj"], "unknown rig format '.obj'"),
        (["ragdoll", "/no/such/rig.fbx"], "/no/such/rig.fbx: "),
        (["ragdoll", "/no/such/rig.glb"], "/no/such/rig.glb: "),
        (["ragdoll", str(DATA / "deepmimic/humanoid3d.txt")], "no animation"),
        (["ragdoll", str(DATA / "deepmimic/motions/humanoid3d_walk.txt")], "pass the character file"),
        (["ragdoll", "--out", "/no/such/folder/r.xml"], "/no/such/folder does not exist"),
        (["ragdoll", "ragdoll.densty=900"], "ragdoll.densty: Key 'densty' not in 'RagdollConfig'"),
        (["ragdoll", "ragdoll.density=heavy"], "ragdoll.density: Value 'heavy' of type 'str' could not be converted to Float"),
        (["ragdoll", "ppo.num_envs=8"], "expected rig.KEY=VALUE or ragdoll.KEY=VALUE, got 'ppo.num_envs=8'"),
        (["ragdoll", "a.bvh", "b.bvh"], "one rig file, got ['a.bvh', 'b.bvh']"),
    ],
)
def test_ragdoll_bad_input_is_a_clear_error(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("physanim ragdoll: error:") and message in err


def test_mjcf_is_written_atomically_with_normal_permissions(tmp_path):
    out = tmp_path / "ragdoll.xml"
    out.write_text("previous contents")
    assert main(["ragdoll", "--out", str(out)]) == 0
    assert out.read_text().startswith("<mujoco")
    assert (out.stat().st_mode & 0o777) == (0o666 & ~_umask())
    assert [p.name for p in tmp_path.iterdir()] == ["ragdoll.xml"]  # no temporary left behind


def _umask() -> int:
    import os

    mask = os.umask(0)
    os.umask(mask)
    return mask

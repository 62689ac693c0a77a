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
    assert "N_obs = N_dof + N_observed_bodies * 6 * 2 + N_stats = 42 + 6 * 12 + 15 = 129" in text
    assert "N_obs of the 'drecon_pose' observation (the environment's default): 267" in text  # 4 * 42 + 27 + 72
    assert "LeftKnee" in text and "swing1 [" in text
    model = mujoco.MjModel.from_xml_path(str(out))
    assert model.nu == 42 and model.nbody == 20  # world + 19 bodies


def test_ragdoll_deepmimic_with_motion(capsys):
    code = main(["ragdoll", str(DATA / "deepmimic/humanoid3d.txt"), "--motion", str(DATA / "deepmimic/motions/humanoid3d_walk.txt")])
    assert code == 0
    assert "Ragdoll of 'humanoid3d'" in capsys.readouterr().out


def test_ragdoll_options_change_the_ragdoll(capsys):
    assert main(["ragdoll", "--threshold", "30"]) == 0
    strict = capsys.readouterr().out
    assert main(["ragdoll", "--threshold", "1"]) == 0
    loose = capsys.readouterr().out

    def dof(text):
        line = next(l for l in text.splitlines() if l.startswith("| This ragdoll"))
        return int(line.split("|")[3])

    assert dof(strict) < dof(loose)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["ragdoll", "/no/such/rig.bvh"], "/no/such/rig.bvh: cannot read file"),
        (["ragdoll", "rig.fbx"], "unknown rig format '.fbx'"),
        (["ragdoll", str(DATA / "deepmimic/humanoid3d.txt")], "no animation"),
        (["ragdoll", str(DATA / "deepmimic/motions/humanoid3d_walk.txt")], "pass the character file"),
        (["ragdoll", "--out", "/no/such/folder/r.xml"], "/no/such/folder does not exist"),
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

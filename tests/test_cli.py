"""The `physanim` command line, run as a user runs it (in-process through `main`)."""

import subprocess
import sys

import mujoco
import pytest
from shared_data import DATA

from physanim_jax.cli import main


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
    assert main(["ragdoll", str(rig), "--motion", str(clip), "--out", str(out), "--force"]) == 0
    default = mujoco.MjModel.from_xml_path(str(out))
    assert light.body_mass.sum() == pytest.approx(default.body_mass.sum() / 2)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["ragdoll", "/no/such/rig.bvh"], "/no/such/rig.bvh: cannot read file"),
        (["ragdoll", "rig.obj"], "unknown rig format '.obj'"),
        (["ragdoll", "/no/such/rig.fbx"], "/no/such/rig.fbx: "),
        (["ragdoll", "/no/such/rig.glb"], "/no/such/rig.glb: "),
        (["ragdoll", str(DATA / "deepmimic/humanoid3d.txt")], "no animation: the ragdoll's degrees of freedom come from at least one clip; pass one with --motion CLIP"),
        (["ragdoll", str(DATA / "deepmimic/motions/humanoid3d_walk.txt")], "pass the character file"),
        (["ragdoll", "--out", "/no/such/folder/r.xml"], "/no/such/folder does not exist"),
        (["ragdoll", "ragdoll.densty=900"], "unknown key ragdoll.densty; did you mean ragdoll.density?"),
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
    assert main(["ragdoll", "--out", str(out), "--force"]) == 0
    assert out.read_text().startswith("<mujoco")
    assert (out.stat().st_mode & 0o777) == (0o666 & ~_umask())
    assert [p.name for p in tmp_path.iterdir()] == ["ragdoll.xml"]  # no temporary left behind


def _umask() -> int:
    import os

    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_help_starts_no_jax():
    # `physanim --help` answers at once: JAX, MuJoCo and orbax load only for a command that runs.
    code = (
        "import sys\nfrom physanim_jax.cli import main\n"
        "for argv in (['--help'], ['evaluate', '--help']):\n"
        "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
        "print(sorted(m for m in ('jax', 'mujoco', 'orbax') if m in sys.modules))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("[]"), proc.stdout + proc.stderr


def test_a_folder_of_runs_names_the_runs_in_it(tmp_path, capsys):
    for run in ("smoke/a", "smoke/b"):
        (tmp_path / run / "checkpoints").mkdir(parents=True)
    assert main(["evaluate", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a run folder" in err and "smoke/a" in err and "smoke/b" in err


# --- values, existing outputs and misspelt flags (issues 30 and 31) -----------------------


@pytest.mark.parametrize(
    "argv, message",
    [
        (["evaluate", "RUN", "--horizon", "inf"], "--horizon must be in (0, 3600] seconds, got inf"),
        (["evaluate", "RUN", "--horizon", "1e9"], "--horizon must be in (0, 3600] seconds, got 1000000000.0"),
        (["evaluate", "RUN", "--starts", "10000000"], "--starts must be an integer in [1, 4096], got 10000000"),
        (["evaluate", "RUN", "--push", "nan"], "push forces must be finite and above 0 newtons"),
        (["play", "RUN", "--duration", "inf", "--out", "r.bvh"], "--duration must be in (0, 3600] seconds, got inf"),
        (["render", "RUN", "--width", "100000", "--out", "r.gif"], "--width must be an integer in [16, 4096] pixels, got 100000"),
        (["view", "RUN", "--frame", "-1"], "--frame must be an integer >= 0, got -1"),
        (["ragdoll", "--scale", "nan"], "--scale must be > 0, got nan"),
    ],
)
def test_a_flag_out_of_range_is_one_line_with_the_range(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # refused before the (missing) run folder is even looked at
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"physanim {argv[0]}: error: {message}"), err


@pytest.mark.parametrize(
    "argv, existing",
    [
        (["ragdoll", "--out", "r.xml"], "r.xml"),
        (["export", "RUN", "--out", "p.onnx"], "p.onnx"),
        (["export", "RUN", "--out", "p.onnx"], "p.json"),  # the sidecar would be replaced too
        (["play", "RUN", "--out", "r.bvh"], "r_tracking_error.csv"),
        (["render", "RUN", "--out", "r.gif"], "r.gif"),
        (["view", "RUN", "--out", "r.html"], "r.html"),
        (["evaluate", "RUN"], "evaluation.json"),
        (["reference", "--out", "walk.bvh"], "walk.bvh"),
        (["plot", "RUN", "--out", "c.png"], "c.png"),
    ],
)
def test_an_existing_output_is_refused_without_force(argv, existing, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / existing).write_text("the user's own file")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err == f"physanim {argv[0]}: error: {existing} exists; pass --force to replace it\n"
    assert (tmp_path / existing).read_text() == "the user's own file"


def test_force_replaces_an_output_keeping_its_mode(tmp_path):
    out = tmp_path / "r.xml"
    out.write_text("the user's own file")
    out.chmod(0o600)
    assert main(["ragdoll", "--out", str(out), "--force"]) == 0
    assert out.read_text().startswith("<mujoco") and (out.stat().st_mode & 0o777) == 0o600


def test_a_misspelt_flag_says_did_you_mean(capsys):
    with pytest.raises(SystemExit) as e:
        main(["evaluate", "RUN", "--horizn", "3"])
    assert e.value.code == 2
    assert capsys.readouterr().err == "physanim evaluate: error: unrecognized arguments: --horizn 3; did you mean --horizon?\n"


def test_flavor_is_flavour():
    from physanim_jax.cli import make_parser

    assert make_parser().parse_args(["export", "RUN", "--flavor", "plain"]).flavour == "plain"
    assert make_parser().parse_args(["export", "RUN", "--flav", "plain"]).flavour == "plain"  # argparse's abbreviations


def test_a_misspelt_ragdoll_key_says_did_you_mean(capsys):
    assert main(["ragdoll", "ragdoll.dof_treshold_deg=3"]) == 2
    assert "unknown key ragdoll.dof_treshold_deg; did you mean ragdoll.dof_threshold_deg?" in capsys.readouterr().err


def test_the_export_flavours_offered_are_the_exporters():
    """`--flavour`'s choices are written out (the parser must not import ONNX for `--help`):
    they are `onnx_policy.GRAPH_IO`'s, the one table of flavours."""
    from physanim_jax.cli import make_parser
    from physanim_jax.export.onnx_policy import GRAPH_IO

    sub = next(a for a in make_parser()._actions if a.dest == "command").choices["export"]
    flavour = next(a for a in sub._actions if a.dest == "flavour")
    assert tuple(flavour.choices) == tuple(GRAPH_IO)

"""A run trained on motion matching: `evaluate`, `play` and `export` know its controller and its joystick."""

import dataclasses
import json
import math

import pytest
from shared_data import DATA

from physanim_jax.cli import main

CLIPS = ("humanoid3d_walk", "walker_turn_left0")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One PPO iteration on the DeepMimic humanoid's walk and left turn under motion matching."""
    from training_runs import tiny_config

    from physanim_jax.train.config import RigSource
    from physanim_jax.train.loop import train

    rig = RigSource(path=str(DATA / "deepmimic/humanoid3d.txt"), motions=tuple(str(DATA / f"deepmimic/motions/{c}.txt") for c in CLIPS))
    config = tiny_config(iterations=1, checkpoint_every=1)
    config = dataclasses.replace(config, rig=rig, env=dataclasses.replace(config.env, kinematic="motion_matching"))
    return train(config, tmp_path_factory.mktemp("mm_run") / "run").run_dir


@pytest.fixture(scope="module")
def joystick(tmp_path_factory):
    path = tmp_path_factory.mktemp("joystick") / "turn.csv"
    path.write_text("time,direction,speed\n0,0,1.2\n0.5,1.57,1.2\n1.0,,\n")
    return path


def test_evaluate_reports_how_well_the_command_is_followed(run, joystick, tmp_path, capsys):
    out = tmp_path / "e.json"
    assert main(["evaluate", str(run), "--starts", "2", "--horizon", "2", "--joystick", str(joystick), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "vel err m/s" in printed
    clips = json.loads(out.read_text())["clips"]
    failed = sum(row["failures"]["failed"] for row in clips.values())
    assert ("failure(s): at the failing frame" in printed) == (failed > 0)
    assert set(clips) == {*CLIPS, *(f"{c}_mirror" for c in CLIPS)}  # rig.mirror
    for row in clips.values():
        for figure in ("velocity_error_m_s", "heading_error_deg"):
            assert set(row["command"][figure]) == {"simulated", "reference"}
        # The reference is measured over every frame with a full one-second window (from 1 s
        # on); the barely trained ragdoll falls sooner, so its figures may be NaN.
        assert math.isfinite(row["command"]["velocity_error_m_s"]["reference"]) and row["command"]["velocity_error_m_s"]["reference"] >= 0
        assert 0 <= row["command"]["heading_error_deg"]["reference"] <= 180
        context = row["failures"]
        assert set(context) == {"failed", "head_drop_cm", "head_beside_cm", "after_command_change", "after_command_change_frames", "reference_turn_deg_s", "reference_turn_deg_s_frames"}
        assert 0 <= context["after_command_change_frames"] <= 1 and context["reference_turn_deg_s_frames"] >= 0
        if context["failed"]:
            assert 0 <= context["after_command_change"] <= 1 and context["head_beside_cm"] >= 0


def test_a_wrong_joystick_file_is_one_line(run, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"time": 0, "sprint": 1}]))
    assert main(["play", str(run), "--joystick", str(bad), "--out", str(tmp_path / "r.bvh")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(bad) in err and "unknown inputs ['sprint']" in err


def test_play_follows_a_scripted_path(run, joystick, tmp_path, capsys):
    from physanim_jax.rig import load

    out = tmp_path / "path.bvh"
    assert main(["play", str(run), "--joystick", str(joystick), "--out", str(out)]) == 0
    _rig, (motion,) = load(out)
    assert motion.num_frames == 31  # the script's 1 s at 30 Hz, and the first frame


def test_the_sidecar_names_the_controller_inputs(run, tmp_path):
    import jsonschema

    from physanim_jax.export.policy import export_policy
    from physanim_jax.export.sidecar import schema

    _, sidecar = export_policy(run, tmp_path / "policy.onnx")
    side = json.loads(sidecar.read_text())
    jsonschema.validate(side, schema(), cls=jsonschema.Draft202012Validator)
    controller = side["reference"]["controller"]
    assert controller["name"] == "motion_matching" and [i["name"] for i in controller["inputs"]] == ["direction", "speed"]
    assert side["observation"]["quantities"]["desired_velocity"] == controller["desired_velocity"]


MACHINE = """\
inputs:
  - {name: speed, low: 0.8, high: 1.5}
  - {name: direction, low: -1.0, high: 1.0}
velocity: {speed: speed, direction: direction}
machine:
  entry: walk
  states:
    walk: {clip: humanoid3d_walk}
    turn_left: {clip: walker_turn_left0, loop: false}
  transitions:
    - {from: walk, to: turn_left, conditions: ["direction > 0.5"], duration: 0.25}
    - {from: turn_left, to: walk, exit_time: 0.9, duration: 0.25}
"""


@pytest.fixture(scope="module")
def machine_run(tmp_path_factory):
    """One PPO iteration under a state machine read from a YAML file that is deleted afterwards:
    the run must not need it again."""
    import yaml
    from training_runs import tiny_config

    from physanim_jax.train.config import RigSource
    from physanim_jax.train.loop import train

    folder = tmp_path_factory.mktemp("sm_run")
    path = folder / "machine.yaml"
    path.write_text(MACHINE)
    rig = RigSource(path=str(DATA / "deepmimic/humanoid3d.txt"), motions=tuple(str(DATA / f"deepmimic/motions/{c}.txt") for c in CLIPS))
    config = tiny_config(iterations=1, checkpoint_every=1)
    config = dataclasses.replace(config, rig=rig, env=dataclasses.replace(config.env, kinematic="state_machine", state_machine=str(path)))
    run_dir = train(config, folder / "run").run_dir
    path.unlink()
    return run_dir, yaml.safe_load(MACHINE)


def test_a_state_machine_run_needs_its_yaml_no_more(machine_run, tmp_path, capsys):
    import jsonschema

    from physanim_jax.export.policy import export_policy
    from physanim_jax.export.sidecar import schema
    from physanim_jax.rig import load

    run, machine = machine_run
    script = tmp_path / "left.csv"
    script.write_text("time,speed,direction\n0,1.0,0\n0.5,1.0,0.8\n1.0,,\n")
    assert main(["play", str(run), "--joystick", str(script), "--out", str(tmp_path / "p.bvh")]) == 0
    assert load(tmp_path / "p.bvh")[1][0].num_frames == 31
    _, sidecar = export_policy(run, tmp_path / "policy.onnx")
    side = json.loads(sidecar.read_text())
    jsonschema.validate(side, schema(), cls=jsonschema.Draft202012Validator)
    controller = side["reference"]["controller"]
    assert controller["state_machine"] == machine  # the machine itself, as trained
    assert [i["name"] for i in controller["inputs"]] == ["speed", "direction"]
    capsys.readouterr()

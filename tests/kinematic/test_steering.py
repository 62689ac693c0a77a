"""Steering the motion-matching reference: the feet's kinematics, the reachable commands, rate and
orientation warping, planted feet, and the figures `physanim reference` reports."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shared_data import DATA

from physanim_jax.kinematic import make_clip_library, steering
from physanim_jax.kinematic.config import MatchingConfig
from physanim_jax.kinematic.feet import make_soles, sole_points, world_sole_points
from physanim_jax.kinematic.joystick import random_command
from physanim_jax.kinematic.motion_matching import (
    INPUTS,
    foot_bodies,
    leg_bodies,
    make_motion_matching,
    reachable_speeds,
)
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load
from physanim_jax.rig.symmetry import with_mirrors

DT = 1.0 / 30.0
CLIPS = ("humanoid3d_walk", "humanoid3d_run", "walker_walk_forward", "walker_turn_left0", "walker_turn_right0")
OFF = MatchingConfig(rate_range=(1.0, 1.0), turn_warp_rate=0.0, plant_feet=False, reachable_commands=False)
"""Motion matching as it was before warping and planted feet."""


def _library(mirror):
    rig, motions = load(DATA / "deepmimic/humanoid3d.txt", [DATA / f"deepmimic/motions/{c}.txt" for c in CLIPS])
    motions, _ = with_mirrors(rig, motions, mirror)
    ragdoll = build_ragdoll(rig, motions)
    return ragdoll, make_clip_library(ragdoll, motions, DT, ground=True), tuple(m.name for m in motions)


@pytest.fixture(scope="module")
def locomotion():
    """The DeepMimic locomotion set and its mirrors."""
    return _library(True)


@pytest.fixture(scope="module")
def unmirrored():
    """The DeepMimic locomotion set alone: its one run veers right (6.7 degrees/s)."""
    return _library(False)


def course(controller, name, library, ragdoll, names):
    """The figures of one scripted course from the first clip's first frame."""
    script = steering.course_script(name, INPUTS)
    steps = int(round(script.duration / DT))
    frames = steering.make_reference_rollout(controller, steps)(steering.first_frame(1), jax.random.split(jax.random.key(0), 1), jnp.asarray(script.inputs(steps, DT)))
    return frames, steering.reference_figures(frames, ragdoll, library, names)


@pytest.mark.parametrize("rig_file, motion_files", [("deepmimic/humanoid3d.txt", ["deepmimic/motions/humanoid3d_walk.txt"]), ("bvh/cmu_131_01_walk.bvh", [])])
def test_sole_points_match_mujocos_kinematics(rig_file, motion_files):
    rig, motions = load(DATA / rig_file, [DATA / m for m in motion_files])
    ragdoll = build_ragdoll(rig, motions)
    library = make_clip_library(ragdoll, motions, DT, ground=True)
    soles = make_soles(ragdoll, leg_bodies(ragdoll, foot_bodies(ragdoll)))
    qpos = np.asarray(library.qpos[0, ::7], np.float64)
    host = world_sole_points(ragdoll, soles, qpos)
    device = np.asarray(jax.jit(jax.vmap(lambda q: sole_points(soles, q)))(jnp.asarray(qpos, jnp.float32)))
    assert host.shape == device.shape and host.shape[1] == 2  # two legs
    np.testing.assert_allclose(device, host, atol=2e-5)


def test_reachable_speeds_are_the_clips_speeds_times_the_rate_range():
    config = MatchingConfig(speed_range=(0.8, 3.5), rate_range=(0.8, 1.4))
    # A walk at 1.0 and a slower turn at 0.77 overlap; a run at 3.56 stands apart; an idle clip adds nothing.
    np.testing.assert_allclose(reachable_speeds([1.0, 0.77, 3.56, 0.05], config), [(0.8, 1.4), (0.8 * 3.56, 3.5)])
    assert reachable_speeds([1.0], dataclasses.replace(config, reachable_commands=False)) == ((0.8, 3.5),)


def test_random_commands_fall_inside_the_reachable_speeds():
    intervals = ((0.8, 1.4), (2.85, 3.5))
    speeds = np.asarray(jax.vmap(lambda k: random_command(k, intervals).speed)(jax.random.split(jax.random.key(0), 4000)))
    inside = ((speeds >= 0.8) & (speeds <= 1.4)) | ((speeds >= 2.85) & (speeds <= 3.5))
    assert inside.all()
    # Uniform over the union: each interval gets its share of the total width (0.6 and 0.65).
    assert np.mean(speeds < 2.0) == pytest.approx(0.6 / 1.25, abs=0.03)


def test_rate_warping_reaches_a_speed_between_the_clips_own(locomotion):
    ragdoll, library, names = locomotion
    errors = {}
    for label, config in (("off", OFF), ("warped", dataclasses.replace(OFF, rate_range=(0.8, 1.4)))):
        _, figures = course(make_motion_matching(library, ragdoll, config), "straight_0.8", library, ragdoll, names)
        errors[label] = figures["velocity_error_m_s"]["mean"]
    # The walks move at ~1.0 m/s: 0.8 m/s is out of reach unplayed slower.
    assert errors["off"] > 0.15 and errors["warped"] < 0.6 * errors["off"]


def test_orientation_warping_straightens_the_veering_run(unmirrored):
    ragdoll, library, names = unmirrored
    headings = {}
    for label, config in (("off", OFF), ("warped", dataclasses.replace(OFF, turn_warp_rate=0.8))):
        _, figures = course(make_motion_matching(library, ragdoll, config), "straight_3.5", library, ragdoll, names)
        headings[label] = figures["heading_error_deg"]["mean"]
    assert headings["warped"] < 0.5 * headings["off"]


def test_planted_feet_stop_the_reference_skating(locomotion):
    ragdoll, library, names = locomotion
    sliding = {}
    for label, plant in (("free", False), ("planted", True)):
        _, figures = course(make_motion_matching(library, ragdoll, dataclasses.replace(OFF, plant_feet=plant)), "turn_180", library, ragdoll, names)
        sliding[label] = figures["foot_sliding_cm_s"]
    assert sliding["free"]["reference"] > 2 * sliding["free"]["clips"]
    assert sliding["planted"]["reference"] < 1.5 * sliding["planted"]["clips"]


def test_figures_leave_out_the_second_after_a_command_change():
    dt, steps = 0.1, 40
    desired = np.zeros((steps + 1, 1, 2))
    desired[:, 0, 0] = 1.0
    desired[20:, 0, 0] = 2.0  # the command doubles at 2 s
    qpos = np.zeros((steps + 1, 1, 7))
    qpos[:, 0, 0] = np.arange(steps + 1) * dt * 1.0  # the root keeps walking at 1 m/s
    frames = steering.ReferenceFrames(qpos, desired, np.zeros((steps + 1, 1), int), np.arange(steps + 1)[:, None])
    velocity, counted = steering.root_velocity(frames, dt)
    np.testing.assert_allclose(velocity[counted][:, 0], 1.0, atol=1e-9)
    # Counted: 1.0-1.9 s (1 m/s asked, 0 error) and 3.0-4.0 s (2 m/s asked, 1 m/s error).
    assert counted[:, 0].nonzero()[0].tolist() == [*range(10, 20), *range(30, 41)]

"""The ragdoll report (`env.report`): N_obs from the observation spec, for the bodies the env observes."""

import pytest
from shared_data import DATA

from physanim_jax.env import DReConEnv, EnvConfig
from physanim_jax.env.observations import OBSERVATIONS
from physanim_jax.env.report import format_report, observation_size
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load
from physanim_jax.rig.symmetry import find_symmetry

OBSERVED = ("Hips", "Head", "LeftAnkle")  # not the default six


@pytest.mark.parametrize("observation", sorted(OBSERVATIONS))
def test_report_n_obs_is_the_env_observation_size(cmu_character, observation):
    ragdoll, motions = cmu_character
    config = EnvConfig(physics="mujoco", physics_threads=1, observation=observation, observed_bodies=OBSERVED)
    env = DReConEnv(ragdoll, motions, config)
    size = observation_size(ragdoll, observation, OBSERVED)
    assert size == env.observation_size == sum(r["size"] for r in env.observation_layout)
    text = format_report(ragdoll, motions, observation, OBSERVED)
    assert f"Observed bodies (3): {', '.join(OBSERVED)}" in text
    assert f"N_obs of the {observation!r} observation" in text and f": {size} = " in text


def test_report_default_bodies(cmu_character):
    """No observed bodies: the ragdoll's own six."""
    ragdoll, motions = cmu_character
    n_dof = ragdoll.num_dof
    text = format_report(ragdoll, motions, "drecon_pose")
    assert f"N_obs = N_dof + N_observed_bodies * 6 * 2 + N_stats = {n_dof} + 6 * 12 + 15 = {n_dof + 87}" in text
    assert f"N_obs of the 'drecon_pose' observation (the environment's default): {4 * n_dof + 99} = 4 * {n_dof} + 6 * 12 + 27" in text
    assert "N_obs of the" not in format_report(ragdoll, motions)
    assert observation_size(ragdoll) == n_dof + 87


def test_unknown_observed_body_is_named(cmu_character):
    with pytest.raises(ValueError, match="'Tail'"):
        format_report(*cmu_character, "drecon", ("Hips", "Tail"))


def test_report_symmetry_line():
    """One line under the title: the pairs and the plane, or why there are none; none asked: no line."""
    rig, motions = load(DATA / "deepmimic/humanoid3d.txt", [DATA / "deepmimic/motions/humanoid3d_walk.txt"])
    ragdoll = build_ragdoll(rig, motions)
    lines = format_report(ragdoll, motions, symmetry=find_symmetry(rig)).splitlines()
    assert lines[1] == (
        "Symmetry: 6 pairs (left_hip/right_hip, left_knee/right_knee, left_ankle/right_ankle, "
        "left_shoulder/right_shoulder, left_elbow/right_elbow, left_wrist/right_wrist), plane normal (0, 1, 0)"
    )
    assert format_report(ragdoll, motions, symmetry="none found").splitlines()[1] == "Symmetry: none found"
    assert "Symmetry" not in format_report(ragdoll, motions)

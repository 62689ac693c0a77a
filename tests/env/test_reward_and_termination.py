"""DReCon reward, observations and early termination on real ragdolls (the C engine's kinematics vs the reference table)."""

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.env.config import RewardConfig
from physanim_jax.env.features import features, reference_features
from physanim_jax.env.rewards import drecon_reward, head_distance
from physanim_jax.geometry import quat
from physanim_jax.kinematic.clips import playback_pose, playback_reset


@pytest.fixture(scope="module")
def sim_features(cmu_c_env):
    """(qpos, qvel) -> the simulated ragdoll's features at that pose, compiled once."""
    env = cmu_c_env
    return jax.jit(lambda qpos, qvel: features(env.tables, env.physics.kinematics(env.physics.init(qpos, qvel))))


@pytest.fixture(scope="module")
def scorer(cmu_c_env, sim_features):
    """(qpos, qvel, controller state) -> (reward, terms, head distance, obs) with the sim at that pose."""
    env = cmu_c_env

    @jax.jit
    def score(qpos, qvel, controller):
        sim = sim_features(qpos, qvel)
        ref = reference_features(env.reference, controller)
        reward, terms = drecon_reward(sim, ref, env.tables.head, env.config.reward_config)
        return reward, terms, head_distance(sim, ref, env.tables.head), env._observe_state(sim, ref, controller, jnp.zeros(env.action_size))

    return score


@pytest.fixture(scope="module")
def reference_pose(cmu_c_env):
    controller = playback_reset(cmu_c_env.library, jax.random.key(7))
    qpos, qvel = playback_pose(cmu_c_env.library, controller)
    return controller, qpos, qvel


def test_sim_at_the_reference_scores_the_maximum(scorer, reference_pose, cmu_c_env):
    controller, qpos, qvel = reference_pose
    reward, terms, dist, obs = scorer(qpos, qvel, controller)
    assert float(reward) == pytest.approx(6.0, abs=1e-4)  # four DReCon terms, the drift and the heading terms
    for name in ("pos", "vel", "local", "com", "drift", "heading", "fall_factor"):
        assert float(terms[name]) == pytest.approx(1.0, abs=1e-4), name
    assert float(dist) < 1e-5
    n_dof = 42
    rows = {r["name"]: r for r in cmu_c_env.observation_layout}

    def part(row):
        return np.asarray(obs[row["start"] : row["start"] + row["size"]])

    # The reference-minus-simulated slices of every observed body are zero.
    per_body = [r for r in rows.values() if r["body"] is not None and r["source"] == "reference_minus_simulated"]
    assert len(per_body) == 2 * 6  # position and velocity differences of six bodies
    for row in per_body:
        np.testing.assert_allclose(part(row), 0.0, atol=1e-4, err_msg=row["name"])
    np.testing.assert_allclose(part(rows["com_velocity_difference"]), 0.0, atol=1e-4)
    assert obs.shape == (4 * n_dof + 27 + 12 * 6,)  # drecon_pose: DReCon's, then the simulated pose
    # Reference minus simulated hinge angles and COM, then the heading difference as (sin, cos).
    assert [r["name"] for r in cmu_c_env.observation_layout[-3:]] == ["hinge_angle_difference", "reference_com_offset", "heading_difference"]
    np.testing.assert_allclose(part(rows["hinge_angle_difference"]), 0.0, atol=1e-5)
    np.testing.assert_allclose(part(rows["reference_com_offset"]), 0.0, atol=1e-5)
    np.testing.assert_allclose(part(rows["heading_difference"]), [0.0, 1.0], atol=1e-5)


def test_perturbing_the_pose_lowers_pos_and_local_monotonically(scorer, reference_pose, cmu_c_env):
    controller, qpos, qvel = reference_pose
    rng = np.random.default_rng(0)
    direction = jnp.asarray(rng.choice([-1.0, 1.0], size=cmu_c_env.action_size), jnp.float32)
    pos, local = [], []
    for eps in (0.0, 0.05, 0.1, 0.2, 0.4):
        q = qpos.at[cmu_c_env.qpos_adr].add(eps * direction)
        _, terms, _, _ = scorer(q, qvel, controller)
        pos.append(float(terms["pos"]))
        local.append(float(terms["local"]))
    assert all(a > b for a, b in itertools.pairwise(pos)), pos
    assert all(a > b for a, b in itertools.pairwise(local)), local
    assert local[-1] < 0.5 * local[0]


def test_drift_lowers_only_the_world_term(reference_pose, cmu_c_env, sim_features):
    """Moving the whole ragdoll sideways leaves the character-frame terms at 1 and lowers r_drift
    as exp(-drift_scale d^2); the paper's reward (drift_weight 0) does not see it."""
    controller, qpos, qvel = reference_pose
    env = cmu_c_env
    sim = sim_features(qpos.at[1].add(0.1), qvel)
    ref = reference_features(env.reference, controller)
    ours, terms = drecon_reward(sim, ref, env.tables.head, RewardConfig())
    paper, _ = drecon_reward(sim, ref, env.tables.head, dataclasses.replace(RewardConfig(), drift_weight=0.0, heading_weight=0.0))
    for name in ("pos", "vel", "local", "com", "heading"):
        assert float(terms[name]) == pytest.approx(1.0, abs=1e-4), name
    assert float(terms["drift"]) == pytest.approx(np.exp(-RewardConfig().drift_scale * 0.1**2), abs=1e-3)
    fall = float(terms["fall_factor"])
    assert 0.5 < fall <= 1.0
    assert float(paper) == pytest.approx(4.0 * fall, abs=1e-3)
    assert float(ours) == pytest.approx(fall * (5.0 + float(terms["drift"])), abs=1e-3)


def test_turning_about_the_com_lowers_only_the_heading_term(reference_pose, cmu_c_env, sim_features):
    """The ragdoll turned 20 degrees about the vertical through its COM: the character-frame terms
    and the drift term cannot see it, r_heading is exp(-heading_scale d^2)."""
    controller, qpos, qvel = reference_pose
    env = cmu_c_env
    com = np.asarray(sim_features(qpos, qvel).com)
    turn = np.radians(20.0)
    spin = np.asarray(quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), turn), np.float32)
    root = com + quat.rotate(spin, np.asarray(qpos[:3]) - com)
    turned = qpos.at[:3].set(root).at[3:7].set(quat.mul(spin, np.asarray(qpos[3:7])))
    moved = qvel.at[:3].set(quat.rotate(spin, np.asarray(qvel[:3])))  # world linear; the angular part is local
    sim = sim_features(turned, moved)
    ref = reference_features(env.reference, controller)
    _, terms = drecon_reward(sim, ref, env.tables.head, RewardConfig())
    for name in ("pos", "vel", "local", "com", "drift"):
        assert float(terms[name]) == pytest.approx(1.0, abs=1e-3), name
    assert float(terms["heading"]) == pytest.approx(np.exp(-RewardConfig().heading_scale * turn**2), abs=1e-3)


def test_head_displaced_over_a_metre_scores_no_reward_and_terminates(scorer, reference_pose, cmu_c_env):
    controller, qpos, qvel = reference_pose
    _, terms_near, dist_near, _ = scorer(qpos.at[0].add(0.5), qvel, controller)
    reward, terms, dist, _ = scorer(qpos.at[0].add(1.2), qvel, controller)
    assert float(dist_near) == pytest.approx(0.5, abs=1e-4) and 0.0 < float(terms_near["fall_factor"]) < 1.0
    assert float(dist) == pytest.approx(1.2, abs=1e-4)
    assert float(terms["fall_factor"]) == 0.0 and float(reward) == 0.0
    # Through a real env step: the teleported ragdoll ends its episode with the head-distance flag.
    state = cmu_c_env.reset(jax.random.key(3))
    physics = state.physics._replace(qpos=state.physics.qpos.at[0].add(1.5))
    out = jax.jit(cmu_c_env.step)(state.replace(physics=physics), jnp.zeros(cmu_c_env.action_size))
    assert float(out.done) == 1.0 and float(out.truncated) == 0.0
    assert float(out.metrics["termination/head_distance"]) == 1.0


def test_target_rig_pose_is_reachable_from_the_state(cmu_c_env):
    """The fourth skeleton: the simulated qpos mapped back onto the original rig."""
    from physanim_jax.ragdoll.mapping import pose_to_qpos

    state = cmu_c_env.reset(jax.random.key(9))
    translations, rotations = cmu_c_env.target_pose(state)
    assert rotations.shape == (cmu_c_env.ragdoll.rig.num_joints, 4)
    qpos = np.asarray(state.physics.qpos, np.float64)
    np.testing.assert_allclose(pose_to_qpos(cmu_c_env.ragdoll, translations[0], rotations), qpos, atol=1e-5)

"""The observation spec: its layout tiles the vector it builds, term by term, on a real env state.

On the C physics backend (only host kinematics run here, no MJX program is compiled)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.env import DReConEnv, EnvConfig
from physanim_jax.env.features import features, reference_features
from physanim_jax.env.observations import OBSERVATIONS, PER_HINGE, Inputs, Observation, Term
from physanim_jax.kinematic.clips import playback_pose


@pytest.fixture(scope="module")
def env(cmu_character):
    return DReConEnv(*cmu_character, EnvConfig(physics="mujoco", physics_threads=1))


@pytest.fixture(scope="module")
def controller(env):
    return env.controller.reset(jax.random.key(4))


@pytest.fixture(scope="module")
def inputs(env, controller):
    """A reference frame and a simulated ragdoll away from it (moved, bent, moving), so no
    reference-minus-simulated term is zero; a random previous action."""
    rng = np.random.default_rng(0)
    qpos, qvel = playback_pose(env.library, controller)
    qpos = qpos.at[env.qpos_adr].add(jnp.asarray(rng.uniform(-0.2, 0.2, env.action_size), jnp.float32)).at[:2].add(0.3)
    qvel = qvel + jnp.asarray(rng.normal(0.0, 0.5, qvel.shape), jnp.float32)
    sim = features(env.tables, env.physics.kinematics(env.physics.init(qpos, qvel)))
    ref = reference_features(env.reference, controller)
    prev = jnp.asarray(rng.uniform(-1.0, 1.0, env.action_size), jnp.float32)
    return Inputs(env.tables, sim, ref, env.controller.desired_velocity(controller), env.controller.flags(controller), prev)


def _term_value(spec: Observation, row: dict, x: Inputs, bodies: list[str]) -> np.ndarray:
    """What the row's term computes on its own (a per-body term: the row's body of it)."""
    if row["body"] is None:
        return np.asarray(spec.term(row["name"]).fn(x))
    return np.asarray(spec.term(row["quantity"]).fn(x))[bodies.index(row["body"])]


@pytest.mark.parametrize("name", sorted(OBSERVATIONS))
def test_layout_covers_exactly_the_vector_term_by_term(env, inputs, name):
    spec = OBSERVATIONS[name]
    bodies = [env.ragdoll.body_names[int(b)] for b in env.tables.observed]
    rows = spec.layout(bodies, env.action_size)
    obs = np.asarray(spec.observe(*inputs))
    assert obs.shape == (spec.size(env.action_size, len(bodies)),) == (sum(r["size"] for r in rows),)
    assert len({r["name"] for r in rows}) == len(rows)
    assert [r["start"] for r in rows] == list(np.cumsum([0] + [r["size"] for r in rows[:-1]]))
    for row in rows:
        part = obs[row["start"] : row["start"] + row["size"]]
        np.testing.assert_array_equal(part, _term_value(spec, row, inputs, bodies), err_msg=row["name"])
    differences = [r for r in rows if r.get("source") == "reference_minus_simulated"]
    assert differences and all(np.any(obs[r["start"] : r["start"] + r["size"]] != 0.0) for r in differences)


def test_the_env_reads_the_spec(env, controller, inputs):
    """The env's own layout, size and observation are the spec's for its config."""
    spec = OBSERVATIONS[env.config.observation]
    bodies = [env.ragdoll.body_names[int(b)] for b in env.tables.observed]
    assert env.observation_layout == spec.layout(bodies, env.action_size)
    assert env.observation_size == spec.size(env.action_size, len(bodies))
    x = inputs
    np.testing.assert_array_equal(env._observe_state(x.sim, x.ref, controller, x.prev_action), spec.observe(*x))


def test_drecon_pose_is_drecon_followed_by_the_pose_terms(env, inputs):
    drecon, pose = OBSERVATIONS["drecon"], OBSERVATIONS["drecon_pose"]
    assert pose.terms[: len(drecon.terms)] == drecon.terms
    bodies = [env.ragdoll.body_names[int(b)] for b in env.tables.observed]
    short, long = drecon.layout(bodies, env.action_size), pose.layout(bodies, env.action_size)
    assert long[: len(short)] == short
    n = drecon.size(env.action_size, len(bodies))
    np.testing.assert_array_equal(np.asarray(pose.observe(*inputs))[:n], np.asarray(drecon.observe(*inputs)))


def test_a_term_of_the_wrong_size_is_caught_while_tracing(inputs):
    spec = Observation(OBSERVATIONS["drecon"].terms + (Term("bad", PER_HINGE, None, "joint", lambda x: x.flags, "the flags, said to be per hinge"),))
    with pytest.raises(ValueError, match="'bad' computed shape"):
        jax.eval_shape(spec.observe, *inputs)


def test_spec_size_for_other_counts():
    """The documented formulas: N_dof + 15 + 12 N_observed and 4 N_dof + 27 + 12 N_observed."""
    for n_dof, n_obs in ((0, 0), (42, 6), (28, 3)):
        assert OBSERVATIONS["drecon"].size(n_dof, n_obs) == n_dof + 15 + 12 * n_obs
        assert OBSERVATIONS["drecon_pose"].size(n_dof, n_obs) == 4 * n_dof + 27 + 12 * n_obs

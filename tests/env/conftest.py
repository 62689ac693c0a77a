"""One DReCon env per character for the whole session (host setup once; jit caches reused).

An MJX program compiles for 30-180 s on 2 cores with a cold cache, the C engine's in seconds:
the tests of what the env computes run on the C engine (`cmu_c_env`, `deepmimic_env`); MJX
(`cmu_env`) is kept for what is MJX's own (its batched step, divergence and NaN handling:
test_batched.py) and for comparing the two engines (test_backends.py, test_perturbations.py)."""

import jax
import pytest
from shared_data import DATA

from physanim_jax.env import AutoReset, Batched, DReConEnv, EnvConfig
from physanim_jax.env.config import PerturbationConfig
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load


def _character(rig_path, motion_paths=()):
    rig, motions = load(rig_path, motion_paths)
    return build_ragdoll(rig, motions), motions


@pytest.fixture(scope="session")
def cmu_character():
    return _character(DATA / "bvh/cmu_131_01_walk.bvh")


@pytest.fixture(scope="session")
def cmu_env(cmu_character):
    # Unperturbed: per-env friction and masses make MJX's program a quarter slower to compile,
    # and what they do is MJX's physics step, compared with the C engine's in test_backends.py.
    return DReConEnv(*cmu_character, EnvConfig(physics="mjx", perturbation=PerturbationConfig(enabled=False)))


@pytest.fixture(scope="session")
def cmu_c_env(cmu_character):
    return DReConEnv(*cmu_character, EnvConfig(physics="mujoco"))


@pytest.fixture(scope="session")
def deepmimic_env():
    return DReConEnv(*_character(DATA / "deepmimic/humanoid3d.txt", [DATA / "deepmimic/motions/humanoid3d_walk.txt"]), EnvConfig(physics="mujoco"))


def make_rollout_from(env, reset_share: float | None = None):
    """A jitted rollout of a batched, auto-resetting env from given states: (states [B, ...],
    actions [T, B, A]) -> states [T, B, ...] after each step. `reset_share`: `AutoReset`'s."""
    batched = Batched(AutoReset(env, reset_share))

    @jax.jit
    def rollout(states, actions):
        return jax.lax.scan(lambda s, a: (batched.step(s, a),) * 2, states, actions)[1]

    return rollout


def make_rollout(env, reset_share: float | None = None):
    """A jitted rollout of a batched, auto-resetting env: (key, actions [T, B, A]) -> states [T, B, ...]."""
    batched = Batched(AutoReset(env, reset_share))
    run = make_rollout_from(env, reset_share)
    return jax.jit(lambda key, actions: run(batched.reset(key, actions.shape[1]), actions))


@pytest.fixture(scope="session")
def rollout_from():
    """`make_rollout_from`, for the tests that start a rollout from states they changed."""
    return make_rollout_from


@pytest.fixture(scope="session")
def rollout_of():
    """`make_rollout`, for the tests that build their own env."""
    return make_rollout


@pytest.fixture(scope="session")
def deepmimic_rollout(deepmimic_env):
    return make_rollout(deepmimic_env)

"""One DReCon env per character for the whole session (host setup once; jit caches reused).

An MJX program compiles for 30-180 s on 2 cores with a cold cache, the C engine's in seconds:
the tests of what the env computes run on the C engine (`cmu_c_env`, `deepmimic_env`); MJX
(`cmu_env`) is kept for what is MJX's own (its batched step, divergence and NaN handling:
test_batched.py) and for comparing the two engines (test_backends.py, test_perturbations.py)."""

import jax
import pytest

from physanim_jax.env import AutoReset, Batched, DReConEnv, EnvConfig
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load
from shared_data import DATA


def _character(rig_path, motion_paths=()):
    rig, motions = load(rig_path, motion_paths)
    return build_ragdoll(rig, motions), motions


@pytest.fixture(scope="session")
def cmu_character():
    return _character(DATA / "bvh/cmu_131_01_walk.bvh")


@pytest.fixture(scope="session")
def cmu_env(cmu_character):
    return DReConEnv(*cmu_character, EnvConfig(physics="mjx"))


@pytest.fixture(scope="session")
def cmu_c_env(cmu_character):
    return DReConEnv(*cmu_character, EnvConfig(physics="mujoco"))


@pytest.fixture(scope="session")
def deepmimic_env():
    return DReConEnv(*_character(DATA / "deepmimic/humanoid3d.txt", [DATA / "deepmimic/motions/humanoid3d_walk.txt"]), EnvConfig(physics="mujoco"))


def make_rollout(env):
    """A jitted rollout of a batched, auto-resetting env: (key, actions [T, B, A]) -> states [T, B, ...]."""
    batched = Batched(AutoReset(env))

    @jax.jit
    def rollout(key, actions):
        states = batched.reset(key, actions.shape[1])

        def body(s, a):
            s = batched.step(s, a)
            return s, s

        return jax.lax.scan(body, states, actions)[1]

    return rollout


@pytest.fixture(scope="session")
def deepmimic_rollout(deepmimic_env):
    return make_rollout(deepmimic_env)

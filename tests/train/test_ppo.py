"""PPO end to end: it learns a small task, is deterministic, compiles once, runs the real
ragdoll task, and gives the same result data-parallel over two devices."""

from __future__ import annotations

import json
import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import TINY_PPO, subprocess_env
from point_mass import PointMass

from physanim_jax.env import DReConEnv, EnvConfig
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load
from physanim_jax.train.config import PPOConfig
from physanim_jax.train.evaluate import make_evaluator
from physanim_jax.train.networks import make_policy
from physanim_jax.train.ppo import make_trainer

POINT_PPO = PPOConfig(
    num_envs=32, unroll_length=16, num_minibatches=4, policy_hidden=(32, 32), value_hidden=(32, 32), learning_rate=3e-3, entropy_cost=0.0,
    lr_schedule="linear", gamma=0.99, init_log_std=-0.5,
)


def params_of(state) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves(state.params)]


@pytest.fixture(scope="module")
def point_trainer():
    return make_trainer(PointMass(), POINT_PPO, num_iterations=40)


def test_learns_point_mass(point_trainer):
    env = PointMass()
    evaluate = make_evaluator(env, num_envs=128, max_steps=env.episode_steps)
    state = point_trainer.init(jax.random.key(0))
    before = float(evaluate(make_policy(point_trainer.networks, state.params, state.normalizer, True), jax.random.key(1))["episode/return"])
    for _ in range(40):
        state, metrics = point_trainer.iterate(state)
    after = float(evaluate(make_policy(point_trainer.networks, state.params, state.normalizer, True), jax.random.key(1))["episode/return"])
    # Standing still scores about 20 * (1 - mean distance ~1.04) ~ 0; reaching the target in a
    # few steps and staying scores about 15.
    assert before < 3.0, before
    assert after > before + 8.0, (before, after)
    assert np.isfinite(float(metrics["loss/total"]))


def test_same_seed_same_parameters(point_trainer):
    def run(seed):
        state = point_trainer.init(jax.random.key(seed))
        for _ in range(2):
            state, _ = point_trainer.iterate(state)
        return params_of(state)

    a, b, c = run(3), run(3), run(4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


def test_iterate_compiles_once(point_trainer):
    """An iteration is two programs (the rollout, the update), each compiled once."""
    state = point_trainer.init(jax.random.key(0))
    state, _ = point_trainer.iterate(state)
    sizes = point_trainer.collect._cache_size(), point_trainer.update._cache_size()
    state, _ = point_trainer.iterate(state)
    assert (point_trainer.collect._cache_size(), point_trainer.update._cache_size()) == sizes == (1, 1)


def test_iterate_donates_its_input(point_trainer):
    state = point_trainer.init(jax.random.key(0))
    leaf = jax.tree.leaves(state.params)[0]
    point_trainer.iterate(state)
    assert leaf.is_deleted()


def test_one_iteration_of_the_ragdoll_task():
    rig, motions = load_default()
    env = DReConEnv(build_ragdoll(rig, motions), motions, EnvConfig(physics="mujoco", physics_threads=2))
    trainer = make_trainer(env, TINY_PPO, num_iterations=2)
    state = trainer.init(jax.random.key(0))
    state, metrics = trainer.iterate(state)
    metrics = jax.device_get(metrics)
    # Every reward term and every termination and truncation flag the env reports, by name.
    expected = {f"reward/{t}" for t in ("pos", "vel", "local", "com", "drift", "heading", "fall_factor")}
    expected |= {f"termination/{t}" for t in ("head_distance", "diverged")} | {f"truncation/{t}" for t in ("clip_end", "time_limit")}
    expected |= {"loss/policy", "loss/value", "loss/entropy", "loss/approx_kl", "loss/clip_fraction", "episode/return", "value/explained_variance"}
    expected |= {"episode/pushes"}  # training's perturbations (on by default): pushes per finished episode
    assert expected <= set(metrics)
    for k in expected - {"episode/return", "episode/length", "episode/pushes"}:  # NaN there means "no episode finished"
        assert np.isfinite(metrics[k]), k
    assert float(state.normalizer.count) == TINY_PPO.batch_size
    assert int(state.iteration) == 1
    assert all(np.all(np.isfinite(x)) for x in params_of(state))


def load_default():
    from physanim_jax.assets import DEFAULT_CHARACTER

    return load(DEFAULT_CHARACTER)


TWO_DEVICES = """
import json, jax, numpy as np
import physanim_jax
from point_mass import PointMass
from physanim_jax.train.config import PPOConfig
from physanim_jax.train.ppo import make_trainer
cfg = PPOConfig(**json.loads({cfg!r}))
trainer = make_trainer(PointMass(), cfg, num_iterations=3)
state = trainer.init(jax.random.key(0))
for _ in range(3):
    state, m = trainer.iterate(state)
obs = state.env_state.obs
print(json.dumps({{"devices": len(jax.devices()), "shards": len(obs.sharding.device_set),
                  "params": [np.asarray(x).ravel().tolist() for x in jax.tree.leaves(state.params)]}}))
"""


def test_data_parallel_over_two_devices_matches_one(point_trainer):
    cfg = {"num_envs": 32, "unroll_length": 16, "num_minibatches": 4, "policy_hidden": [32, 32], "value_hidden": [32, 32], "learning_rate": 3e-3, "entropy_cost": 0.0}
    out = {}
    for n in (1, 2):
        env = subprocess_env(XLA_FLAGS=f"--xla_force_host_platform_device_count={n}", JAX_PLATFORMS="cpu")
        proc = subprocess.run([sys.executable, "-c", TWO_DEVICES.format(cfg=json.dumps(cfg))], env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[n] = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out[2]["devices"] == 2 and out[2]["shards"] == 2 and out[1]["shards"] == 1
    # Same program, same keys; only the order of the cross-device sums differs.
    for a, b in zip(out[1]["params"], out[2]["params"], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-5)


def test_adaptive_step_size_follows_the_kl():
    import jax.numpy as jnp

    from physanim_jax.train.ppo import ADAPTIVE_LR_RANGE, adapt_learning_rate, learning_rate, make_optimizer

    config = PPOConfig(lr_schedule="adaptive", learning_rate=1e-4, desired_kl=0.02)
    state = make_optimizer(config, 10).init({"w": jnp.zeros(3)})
    lr = lambda kl, s=state: float(learning_rate(adapt_learning_rate(s, jnp.float32(kl), config)))
    assert lr(0.05) == pytest.approx(1e-4 / 1.5) and lr(0.005) == pytest.approx(1.5e-4) and lr(0.02) == pytest.approx(1e-4)
    for _ in range(40):
        state = adapt_learning_rate(state, jnp.float32(1.0), config)
    assert float(learning_rate(state)) == pytest.approx(ADAPTIVE_LR_RANGE[0])

"""Checkpoints through the real training loop: exact resume, keep-k, what a checkpoint holds,
and clear errors for corrupted, incompatible or unexpected checkpoints."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import TINY_PPO, tiny_config

from physanim_jax.character import Character
from physanim_jax.checkpoints import Checkpointer, CheckpointError
from physanim_jax.env.drecon import DReConEnv
from physanim_jax.train.config import TrainConfig, from_dict
from physanim_jax.train.loop import train
from physanim_jax.train.metrics import read_metrics

BATCH = tiny_config().ppo.batch_size


def perturbed_config(iterations: int = 4, **experiment) -> TrainConfig:
    """`tiny_config` with training's perturbations and failure-weighted starts on: every resume
    here then also restores each env's push state, key and model factors and the start
    sampler's statistics."""
    from physanim_jax.env.config import FailureStartConfig, PerturbationConfig

    config = tiny_config(iterations=iterations, **experiment)
    env = dataclasses.replace(config.env, perturbation=PerturbationConfig(), failure_starts=FailureStartConfig(enabled=True))
    return dataclasses.replace(config, env=env)


class Interrupt(Exception):
    pass


def leaves(state) -> list[np.ndarray]:
    return [np.asarray(jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x) for x in jax.tree.leaves(state)]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run = tmp_path_factory.mktemp("uninterrupted")
    return train(perturbed_config(iterations=4), run)


def assert_resume_equals_uninterrupted(config: TrainConfig, uninterrupted, run_dir: Path):
    """Train `config` (4 iterations) in `run_dir`, crash after the third, resume: the final
    state and every logged metric equal the `uninterrupted` run's (same config) bit for bit."""

    def crash_after_third(steps, metrics, state):
        if steps == 3 * BATCH:
            raise Interrupt

    with pytest.raises(Interrupt):
        train(config, run_dir, on_iteration=crash_after_third)
    assert Checkpointer(run_dir / "checkpoints").latest_step() == 2 * BATCH
    assert [r["step"] for r in read_metrics(run_dir)] == [BATCH, 2 * BATCH, 3 * BATCH]

    resumed = train(config, run_dir)
    # The whole state (parameters, Adam, normaliser, every environment, keys) is bit-identical.
    for a, b in zip(leaves(uninterrupted.state), leaves(resumed.state), strict=True):
        np.testing.assert_array_equal(a, b)
    rows = read_metrics(run_dir)
    assert [r["step"] for r in rows] == [BATCH * i for i in (1, 2, 3, 4)]
    reference = read_metrics(uninterrupted.run_dir)
    for mine, theirs in zip(rows, reference, strict=True):
        for k, v in theirs.items():
            if not k.startswith("perf/") and k != "time":
                assert mine[k] == v or (np.isnan(mine[k]) and np.isnan(v)), k
    return resumed


def test_resume_equals_uninterrupted(uninterrupted, tmp_path):
    """Exact resume, training's perturbations (each env's push state, key and model factors) and
    the start sampler's statistics included: saved, restored, continued."""
    stats = uninterrupted.state.start_stats
    assert float(np.sum(stats.visits)) > 0 and float(np.sum(stats.failures)) > 0
    assert uninterrupted.state.env_state.perturbation.scales.mass.shape[0] == TINY_PPO.num_envs
    resumed = assert_resume_equals_uninterrupted(perturbed_config(iterations=4), uninterrupted, tmp_path)
    np.testing.assert_array_equal(np.asarray(resumed.state.start_stats.failures), np.asarray(stats.failures))
    assert 0 < read_metrics(tmp_path)[-1]["starts/max_probability"] <= 1


def test_checkpoint_contents_and_keep(uninterrupted):
    ckpt = Checkpointer(uninterrupted.run_dir / "checkpoints")
    # checkpoint_every=2 over 4 iterations: steps 2 and 4 (the end), keep 3.
    assert ckpt.all_steps() == [2 * BATCH, 4 * BATCH]
    step, config, character = ckpt.restore_metadata()
    assert step == 4 * BATCH
    assert from_dict(TrainConfig, config) == perturbed_config(iterations=4)
    stored = Character.from_dict(character)
    motions = stored.motions
    env = DReConEnv(stored.ragdoll(from_dict(TrainConfig, config).ragdoll), motions, from_dict(TrainConfig, config).env)
    assert env.observation_size == character["observation_size"] == 4 * 42 + 27 + 12 * 6
    assert env.action_size == character["action_size"] == 42
    assert "previous_smoothed_actions" in [row["name"] for row in character["observation_layout"]]
    assert len(motions) == 1 and motions[0].translations.shape[0] == 994
    assert json.loads((uninterrupted.run_dir / "config.json").read_text()) == config


def test_keep_last_k(tmp_path):
    config = tiny_config(iterations=4)
    config = dataclasses.replace(config, experiment=dataclasses.replace(config.experiment, checkpoint_every=1, keep_checkpoints=2))
    train(config, tmp_path)
    assert Checkpointer(tmp_path / "checkpoints").all_steps() == [3 * BATCH, 4 * BATCH]
    assert not list((tmp_path / "checkpoints").glob("*tmp*"))


def copy_run(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_corrupted_checkpoint_is_a_clear_error(uninterrupted, tmp_path):
    run = copy_run(uninterrupted.run_dir, tmp_path / "run")
    state_dir = run / "checkpoints" / str(4 * BATCH) / "state"
    files = [p for p in state_dir.rglob("*") if p.is_file() and p.stat().st_size > 0 and "metadata" not in p.name]
    assert files
    for p in files:
        p.write_bytes(b"\0garbage" * 8)
    config = perturbed_config(iterations=6)
    with pytest.raises(CheckpointError, match=str(4 * BATCH)):
        train(config, run)


def test_other_config_refuses_to_resume(uninterrupted, tmp_path):
    run = copy_run(uninterrupted.run_dir, tmp_path / "run")
    config = perturbed_config(iterations=6)
    other = dataclasses.replace(config, ppo=dataclasses.replace(config.ppo, policy_hidden=(16, 16)))
    before = (run / "config.json").read_text()
    with pytest.raises(CheckpointError, match=r"ppo\.policy_hidden"):
        train(other, run)
    assert (run / "config.json").read_text() == before  # the refused config never replaces the run's own


def test_incompatible_shapes_are_named(uninterrupted):
    ckpt = Checkpointer(uninterrupted.run_dir / "checkpoints")
    state = uninterrupted.state
    wrong = state.replace(episode_return=jax.ShapeDtypeStruct((3,), np.float32))
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), wrong)
    with pytest.raises(CheckpointError, match="episode_return"):
        ckpt.restore(abstract)


def test_existing_checkpoints_without_resume_are_not_overwritten(uninterrupted, tmp_path):
    run = copy_run(uninterrupted.run_dir, tmp_path / "run")
    config = perturbed_config(iterations=4, resume=False)
    with pytest.raises(CheckpointError, match="resume is off"):
        train(config, run)
    assert Checkpointer(run / "checkpoints").all_steps() == [2 * BATCH, 4 * BATCH]


def test_no_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        Checkpointer(tmp_path / "empty").restore_metadata()


def test_time_budget_stops_a_run_and_resuming_continues_it(uninterrupted, tmp_path):
    # A budget already spent by the first iteration's setup and compilation: one iteration, then
    # the final checkpoint; resumed with the same budget, nothing is left to do.
    config = perturbed_config(iterations=4, time_budget_minutes=1e-4)
    first = train(config, tmp_path)
    assert first.env_steps == BATCH and Checkpointer(tmp_path / "checkpoints").all_steps() == [BATCH]
    spent = Checkpointer(tmp_path / "checkpoints").restore_progress()["train_seconds"]
    assert spent >= 60 * 1e-4
    assert train(config, tmp_path).env_steps == BATCH
    # A larger budget resumes where it stopped and finishes as the uninterrupted run did.
    longer = dataclasses.replace(config, experiment=dataclasses.replace(config.experiment, time_budget_minutes=60.0))
    result = train(longer, tmp_path)
    assert result.env_steps == 4 * BATCH
    assert Checkpointer(tmp_path / "checkpoints").restore_progress()["train_seconds"] > spent
    assert all(np.array_equal(a, b) for a, b in zip(leaves(result.state.params), leaves(uninterrupted.state.params)))

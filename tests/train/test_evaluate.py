"""Tracking evaluation: `physanim evaluate` on the suite's tiny run, the evaluator against a
simulation that replays the reference exactly, pushes, and the checkpoint evaluation a run logs."""

from __future__ import annotations

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from physanim_jax.cli import main
from physanim_jax.checkpoints.policy import load_policy
from physanim_jax.train.evaluate import EvalConfig, make_tracking_evaluator, push_forces, start_states, zero_actor

FIGURES = {"starts", "survival", "seconds_survived", "position_error_cm", "joint_error_deg", "root_drift_cm", "push_survival", "command"}


@pytest.fixture(scope="module")
def policy(trained_run):
    return load_policy(trained_run)


@pytest.fixture(scope="module")
def env(policy):
    return policy.make_env()


def replay(env):
    """A 'simulation' that puts the ragdoll exactly on the reference every step (no physics)."""

    def step(state, action, push, inputs=None):
        reference = env.controller.step(state.reference, inputs)
        ended = env.controller.done(reference).astype(jnp.float32)
        return state.replace(physics=env.physics.init(*env.controller.pose(reference)), reference=reference, truncated=ended)

    return step


def test_evaluate_command_writes_the_schema(trained_run, tmp_path, capsys):
    out = tmp_path / "evaluation.json"
    assert main(["evaluate", str(trained_run), "--starts", "3", "--horizon", "0.5", "--push", "50", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result["policy"] == "trained" and result["step"] == 256
    (name, row), = result["clips"].items()
    assert name in printed and "survival" in printed
    assert set(row) == FIGURES and row["starts"] == 3
    for figure in ("seconds_survived", "position_error_cm", "joint_error_deg", "root_drift_cm"):
        assert all(math.isfinite(v) and v >= 0 for v in row[figure].values()), figure
    assert 0 <= row["survival"] <= 1 and 0 <= row["push_survival"] <= 1
    assert 0 < row["seconds_survived"]["min"] <= row["seconds_survived"]["mean"] <= 0.5 + 1e-6


def test_zero_policy_baseline_and_bad_checkpoint(trained_run, tmp_path, capsys):
    out = tmp_path / "zero.json"
    assert main(["evaluate", str(trained_run), "--policy", "zero", "--starts", "2", "--horizon", "0.3", "--out", str(out)]) == 0
    row = next(iter(json.loads(out.read_text())["clips"].values()))
    assert row["push_survival"] is None and row["starts"] == 2
    assert main(["evaluate", str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_starts_are_evenly_spaced_from_the_clip_start(env):
    starts = start_states(env.library, 4)
    last = int(env.library.num_frames[0]) - 2
    assert np.asarray(starts.frame).tolist() == [0, (last + 1) // 4, (last + 1) // 2, 3 * (last + 1) // 4]


def test_exact_replay_scores_zero_error_and_counts_the_clip_end_as_survival(env):
    # The bundled clip lasts about 8 s: every start ends before the 10 s horizon.
    evaluate = make_tracking_evaluator(env, EvalConfig(starts=4, horizon_seconds=10.0), step=replay(env))
    row = evaluate(zero_actor(env.action_size), None)[env.clip_names[0]]
    assert row["survival"] == 1.0
    assert row["seconds_survived"]["min"] < 3.0 < row["seconds_survived"]["mean"] < 10.0
    assert row["position_error_cm"]["mean"] < 1e-3 and row["position_error_cm"]["p95"] < 1e-3
    assert row["joint_error_deg"]["mean"] < 1e-3 and row["root_drift_cm"]["max"] < 1e-3


def test_a_pushed_zero_action_ragdoll_falls(env):
    # Pushes every 0.1 s from 0.1 s on, against the same starts unpushed for 0.3 s.
    config = EvalConfig(starts=4, horizon_seconds=0.3, push_newtons=3000.0, push_every_seconds=0.1, push_seconds=0.1)
    row = make_tracking_evaluator(env, config)(zero_actor(env.action_size), None)[env.clip_names[0]]
    assert row["survival"] >= 0.75
    assert row["push_survival"] == 0.0


def test_push_schedule():
    f = np.asarray(push_forces(jax.random.key(0), 3, 120, 1 / 30, EvalConfig(push_newtons=100.0)))
    on = np.linalg.norm(f, axis=-1) > 0
    assert np.allclose(np.linalg.norm(f[on], axis=-1), 100.0) and np.all(f[..., 2] == 0)
    assert np.nonzero(on[:, 0])[0].tolist() == [*range(60, 66)]  # 0.2 s at 2 s (the 4 s push is past 120 steps)


def test_a_run_logs_its_checkpoint_evaluations(trained_result):
    from physanim_jax.checkpoints import Checkpointer
    from physanim_jax.train.metrics import read_metrics

    rows = read_metrics(trained_result.run_dir)
    assert all(0 <= r["eval/survival"] <= 1 and r["eval/position_error_cm"] >= 0 for r in rows)  # a checkpoint every iteration
    progress = Checkpointer(trained_result.run_dir / "checkpoints", read_only=True).restore_progress()
    assert progress["train_seconds"] > 0 and progress["env_steps"] == trained_result.env_steps
    assert set(next(iter(progress["evaluation"].values()))) == FIGURES


def test_eval_config_is_checked():
    with pytest.raises(ValueError, match="starts"):
        EvalConfig(starts=0)
    assert dataclasses.replace(EvalConfig(), push_newtons=10.0).push_newtons == 10.0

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
from training_runs import tiny_config

from physanim_jax.cli import main
from physanim_jax.train.evaluate import (
    EvalConfig,
    failure_context,
    flat_metrics,
    format_failures,
    format_table,
    make_tracking_evaluator,
    parse_pushes,
    policy_actor,
    push_forces,
    push_recovery,
    start_states,
    zero_actor,
)
from physanim_jax.train.policy import load_policy

FIGURES = {"starts", "survival", "seconds_survived", "position_error_cm", "joint_error_deg", "facing_error_deg", "root_drift_cm", "push_survival", "pushes", "command", "failures"}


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
    assert main(["evaluate", str(trained_run), "--starts", "3", "--horizon", "0.5", "--push", "50,100", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result["policy"] == "trained" and result["step"] == 256
    (name, row), = result["clips"].items()
    assert name in printed and "survival" in printed
    assert set(row) == FIGURES and row["starts"] == 3
    for figure in ("seconds_survived", "position_error_cm", "joint_error_deg", "facing_error_deg", "root_drift_cm"):
        assert all(math.isfinite(v) and v >= 0 for v in row[figure].values()), figure
    assert 0 <= row["survival"] <= 1 and 0 <= row["push_survival"] <= 1
    assert 0 < row["seconds_survived"]["min"] <= row["seconds_survived"]["mean"] <= 0.5 + 1e-6
    assert [p["newtons"] for p in row["pushes"]] == [50.0, 100.0] and row["push_survival"] == row["pushes"][0]["survival"]
    assert result["config"]["push_newtons"] == [50.0, 100.0]
    assert "push 50 N" in printed and "push 100 N" in printed


@pytest.mark.parametrize("value", ["nan", "50,-1", "abc", "100,100", "inf"])
def test_bad_push_forces_are_one_line(trained_run, tmp_path, capsys, value):
    assert main(["evaluate", str(trained_run), "--push", value, "--out", str(tmp_path / "e.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("physanim evaluate: error: ") and "push" in err[0], err
    assert not (tmp_path / "e.json").exists()


def test_push_list_and_recovery_time_on_the_tiny_run(policy, env):
    # Pushes every 0.2 s for 0.1 s, so a 0.6 s episode of the tiny run's policy meets two of each force.
    config = EvalConfig(starts=4, horizon_seconds=0.6, push_newtons=(20.0, 60.0), push_every_seconds=0.2, push_seconds=0.1)
    clips = make_tracking_evaluator(env, config)(policy_actor(policy.networks), (policy.params, policy.normalizer))
    (_name, row), = clips.items()
    assert [p["newtons"] for p in row["pushes"]] == [20.0, 60.0]
    for p in row["pushes"]:
        assert 0 <= p["survival"] <= 1 and p["counted"] > 0
        assert math.isfinite(p["recovery_seconds"]) and 0 <= p["recovery_seconds"] <= 0.2
        assert 0 <= p["never_recovered"] <= 1
    metrics = flat_metrics(clips)
    assert metrics["eval/push_survival"] == row["pushes"][0]["survival"]  # TensorBoard's curve: the first force
    assert all(math.isfinite(metrics[f"eval/{k}_{n}N"]) for k in ("push_survival", "push_recovery_s", "push_never_recovered") for n in (20, 60))
    table = format_table(clips)
    assert "push 20 N (surv/rec s/never)" in table and "push 60 N" in table and "push survival" not in table


def test_recovery_time_counts_from_the_push_end_until_the_error_is_back():
    # Period 10 steps, pushes of 2 (steps 10-11, 20-21), dt 0.1 s, 28 steps (the second push's
    # window is cut short by the horizon); three episodes, baseline 1 cm.
    steps, dt = 28, 0.1
    error = np.full((steps, 3), 0.01)
    error[11:15, 0] = 0.05  # back under 3 cm at frame 15: 0.4 s after the push's last step (frame 11)
    error[11:, 1] = 0.05  # never back, alive throughout: never recovers (both pushes)
    alive = np.ones((steps, 3))
    failed = np.zeros((steps, 3))
    error[11:13, 2] = 0.05
    alive[13:, 2], failed[13, 2] = 0.0, 1.0  # falls during the first push's window, before it is back
    out = push_recovery(error, alive, failed, np.full(3, 0.01), (10, 2), dt)
    # Counted: episode 0 both pushes (0.4 s, 0 s), episode 1 the first (the second's window is
    # cut by the horizon: not counted), episode 2 the first (fell); its second came after the fall.
    assert out["counted"] == 4 and out["recovery_seconds"] == pytest.approx(0.2) and out["never_recovered"] == 0.5


def test_failure_context_says_how_and_when_episodes_failed():
    # dt 0.1 s (a 1 s window is 10 frames), 30 frames, three episodes: 0 falls at frame 20 with its
    # head 40 cm low and 30 cm aside, 0.5 s after a command change at frame 15; 1 is off the path
    # upright (head 0 cm low, 50 cm aside) at frame 25, 1 s after that change (outside the window);
    # 2 survives. The reference turns at 10 deg/s, 50 deg/s from frame 18 in episode 0.
    steps, dt = 30, 0.1
    alive, failed = np.ones((steps, 3)), np.zeros((steps, 3))
    failed[20, 0], alive[20:, 0] = 1.0, 0.0
    failed[25, 1], alive[25:, 1] = 1.0, 0.0
    offset = np.zeros((steps, 3, 3))
    offset[20, 0] = [0.3, 0.0, -0.4]
    offset[25, 1] = [0.0, 0.5, 0.0]
    desired = np.zeros((steps, 3, 2))
    desired[:, :, 0] = 1.0
    desired[15:, :, :] = [0.0, 1.0]  # a 90 degree turn of the command at frame 15
    rate = np.full((steps, 3), np.radians(10.0))
    rate[18:, 0] = np.radians(50.0)
    heading = np.cumsum(rate * dt, axis=0)
    frames = {"alive": alive, "failed": failed, "head_offset": offset, "desired_velocity": desired, "ref_heading": heading}
    out = failure_context(frames, dt)
    assert out["failed"] == 2
    assert out["head_drop_cm"] == pytest.approx(20.0) and out["head_beside_cm"] == pytest.approx(40.0)
    assert out["after_command_change"] == 0.5
    # Frames 15-24 are within 1 s of the change: 5 of episode 0's 20 surviving frames, 10 of 25, 10 of 30.
    assert out["after_command_change_frames"] == pytest.approx(25 / 75)
    # Episode 0's last 10 frames (11-20): 7 at 10 deg/s, 3 at 50; episode 1's: 10 deg/s.
    assert out["reference_turn_deg_s"] == pytest.approx(((7 * 10 + 3 * 50) / 10 + 10) / 2)
    assert out["reference_turn_deg_s_frames"] < out["reference_turn_deg_s"]
    line = format_failures({"clip": {"failures": out}})
    assert line.startswith("2 failure(s)") and "20 cm below and 40 cm beside" in line and "50% within 1 s of a command change" in line
    # Without a command only the head's figures; without failures no line.
    plain = failure_context({k: frames[k] for k in ("alive", "failed", "head_offset")}, dt)
    assert set(plain) == {"failed", "head_drop_cm", "head_beside_cm"}
    none = failure_context({"alive": np.ones((5, 2)), "failed": np.zeros((5, 2)), "head_offset": np.zeros((5, 2, 3))}, dt)
    assert none == {"failed": 0, "head_drop_cm": None, "head_beside_cm": None}
    assert format_failures({"clip": {"failures": none}}) == ""


def test_zero_policy_baseline_and_bad_checkpoint(trained_run, tmp_path, capsys):
    out = tmp_path / "zero.json"
    assert main(["evaluate", str(trained_run), "--policy", "zero", "--starts", "2", "--horizon", "0.3", "--out", str(out)]) == 0
    row = next(iter(json.loads(out.read_text())["clips"].values()))
    assert row["push_survival"] is None and row["starts"] == 2
    assert main(["evaluate", str(tmp_path / "missing"), "--out", str(out), "--force"]) == 2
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
    assert row["facing_error_deg"]["mean"] < 1e-3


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
    assert dataclasses.replace(EvalConfig(), push_newtons=10.0).push_newtons == (10.0,)
    assert EvalConfig(push_newtons=0.0).push_newtons == () and parse_pushes("0") == ()
    assert parse_pushes("50, 100,200") == (50.0, 100.0, 200.0)
    for bad in (math.nan, -5.0, (10.0, 0.0)):
        with pytest.raises(ValueError, match="finite and above 0"):
            EvalConfig(push_newtons=bad)


def test_a_run_ends_with_the_zero_action_baseline_beside_its_evaluation(trained_result, env):
    from physanim_jax.app import closing_summary

    m = trained_result.metrics
    exp = tiny_config(iterations=2, checkpoint_every=1, eval_starts=2).experiment
    # Zeroed weights are the zero-action policy: the same figures as zero_actor on the same starts.
    zero = make_tracking_evaluator(env, EvalConfig(starts=exp.eval_starts, horizon_seconds=exp.eval_horizon_seconds))
    expected = flat_metrics(zero(zero_actor(env.action_size), None, seed=exp.seed))
    assert {k.replace("eval/", "zero_action/", 1): v for k, v in expected.items()} == {k: m[k] for k in m if k.startswith("zero_action/")}
    summary = closing_summary(trained_result)
    assert "zero action: survival" in summary and f"physanim evaluate {trained_result.run_dir} --push 100" in summary

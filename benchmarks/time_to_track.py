"""Wall-clock time to track: the default recipe trained on a rig and its clips for a time budget,
evaluated every few minutes, beside the zero-action policy on the same starts, in one run.

  python benchmarks/time_to_track.py [--rig FILE] [--motion CLIP ...] [--minutes 60]
      [--eval-every 5] [--starts 16] [--horizon 10] [--push 100[,200,...]] [--run DIR] [section.key=value ...]

Training is `physanim_jax.train.loop.train` (the same loop as `physanim train`) with
`experiment.time_budget_minutes`; every --eval-every minutes the current policy plays the
`physanim evaluate` episodes (--starts evenly spaced starts per clip, --horizon seconds, and the
same starts pushed with each of --push's forces, newtons). It prints one row per evaluation:
training minutes (wall clock, evaluations excluded), env steps, survival, position error, push
survival at each force; then the final policy's per-clip table beside the zero-action policy's
(with each force's recovery time). The rows are also written to
RUN/time_to_track.json. Overrides take the config's dotted names, e.g. `ppo.num_envs=128`; with
`env.kinematic=motion_matching` (or state_machine) the episodes follow the controller's random
input, and the rows add the simulated character's velocity and heading error against it and its
facing error against the reference's heading.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import yaml

import physanim_jax  # noqa: F401  (sets the XLA:CPU workaround flag before JAX starts)
from physanim_jax.checkpoints import Checkpointer
from physanim_jax.train.config import TrainConfig, from_dict, to_dict
from physanim_jax.train.evaluate import (
    EvalConfig,
    flat_metrics,
    format_failures,
    format_table,
    make_tracking_evaluator,
    parse_pushes,
    policy_actor,
    zero_actor,
)
from physanim_jax.train.loop import load_source, make_env, train
from physanim_jax.train.networks import make_networks


def configured(args: argparse.Namespace) -> TrainConfig:
    """The default TrainConfig with the rig, the budget and the command line's overrides."""
    data = to_dict(TrainConfig())
    data["rig"] |= {"path": args.rig, "motions": args.motion}
    data["experiment"] |= {
        "name": "time_to_track",
        "total_env_steps": 10**12,
        "time_budget_minutes": args.minutes,
        "checkpoint_every": 200,
        "eval_starts": 0,  # this script evaluates on its own schedule
        "progress": False,
    }
    for item in args.overrides:
        key, _, value = item.partition("=")
        *sections, name = key.split(".")
        node = data
        for s in sections:
            node = node[s]
        node[name] = yaml.safe_load(value)
    return from_dict(TrainConfig, data)


def summary_row(minutes: float, steps: int, clips: dict) -> dict:
    return {"minutes": round(minutes, 2), "env_steps": steps} | flat_metrics(clips)


def print_row(row: dict, forces: tuple[float, ...]) -> None:
    pushed = "".join(f" {100 * row[f'eval/push_survival_{n:g}N']:>7.0f}%" for n in forces) or f" {'-':>8}"
    command = ""
    if "eval/velocity_error_m_s" in row:  # a controller with inputs: how well the command is followed
        command = f" {row['eval/velocity_error_m_s']:>11.2f} {row['eval/heading_error_deg']:>11.0f} {row['eval/facing_error_deg']:>10.0f}"
    print(
        f"{row['minutes']:>8.1f} {row['env_steps']:>12,} {100 * row['eval/survival']:>8.0f}% {row['eval/seconds_survived']:>9.1f}"
        f" {row['eval/position_error_cm']:>10.1f}{pushed}{command}",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rig", default=None, help="BVH, USD or DeepMimic character (default: the bundled CMU walk)")
    parser.add_argument("--motion", action="append", default=[], help="clip of the same rig (repeatable; DeepMimic needs one)")
    parser.add_argument("--minutes", type=float, default=60.0, help="training wall-clock budget")
    parser.add_argument("--eval-every", type=float, default=5.0, help="minutes between evaluations")
    parser.add_argument("--starts", type=int, default=16)
    parser.add_argument("--horizon", type=float, default=10.0)
    parser.add_argument("--push", default="100", help="push forces (N) of the pushed evaluations, e.g. 100 or 100,200,300; 0: none")
    parser.add_argument("--run", default="runs/time_to_track", help="run folder (re-running resumes it)")
    parser.add_argument("overrides", nargs="*", help="section.key=value")
    args = parser.parse_args()

    forces = parse_pushes(args.push)
    config = configured(args)
    rig, motions = load_source(config)
    env = make_env(config, rig, motions)  # the evaluation's own env (same ragdoll and clips; it never applies training's perturbations)
    evaluate = make_tracking_evaluator(env, EvalConfig(starts=args.starts, horizon_seconds=args.horizon, push_newtons=forces))
    act = policy_actor(make_networks(env.observation_size, env.action_size, config.ppo))
    zero = evaluate(zero_actor(env.action_size), None)
    print(f"{rig.name}: {len(motions)} clip(s), {env.ragdoll.num_dof} DoF, {env.observation_size} observations; budget {args.minutes:g} min")
    command = f" {'vel err m/s':>11} {'heading deg':>11} {'facing deg':>10}" if env.controller.inputs else ""
    pushed = "".join(f" {f'{n:g} N':>8}" for n in forces) or f" {'pushed':>8}"
    print(f"{'minutes':>8} {'env steps':>12} {'survival':>9} {'s alive':>9} {'pos err cm':>10}{pushed}{command}")
    rows = [summary_row(0.0, 0, zero) | {"policy": "zero"}]
    print_row(rows[0], forces)

    checkpoints = Path(args.run) / "checkpoints"
    resumed_at = (Checkpointer(checkpoints, read_only=True).latest_step() or 0) if checkpoints.is_dir() else 0
    if resumed_at:  # the table's minutes and the rate below are this resumption's
        print(f"resuming {args.run} at {resumed_at:,} env steps")
    t0 = time.perf_counter()
    evaluating = 0.0  # seconds spent evaluating, not training
    last = [0.0]

    def hook(steps, metrics, state):
        nonlocal evaluating
        if time.perf_counter() - t0 - evaluating - last[0] < 60.0 * args.eval_every:
            return
        t = time.perf_counter()
        clips = evaluate(act, (state.params, state.normalizer))
        last[0] = t - t0 - evaluating
        evaluating += time.perf_counter() - t
        rows.append(summary_row(last[0] / 60.0, steps, clips) | {"policy": "trained"})
        print_row(rows[-1], forces)

    result = train(config, args.run, on_iteration=hook)
    minutes = (time.perf_counter() - t0 - evaluating) / 60.0
    final = evaluate(act, (result.state.params, result.state.normalizer))
    rows.append(summary_row(minutes, result.env_steps, final) | {"policy": "trained"})
    print_row(rows[-1], forces)
    print(f"\nenv steps/s over the run, setup and compilation included: {(result.env_steps - resumed_at) / (60.0 * minutes):,.0f}")
    print("\nzero action:\n" + format_table(zero))
    print(f"\ntrained ({minutes:.1f} min, {result.env_steps:,} env steps):\n" + format_table(final))
    if failures := format_failures(final):
        print(failures)
    out = Path(args.run) / "time_to_track.json"
    out.write_text(json.dumps({"config": to_dict(config), "rows": rows, "zero": zero, "final": final}, indent=1) + "\n")
    print(f"\nWrote {out}")


if __name__ == "__main__":
    main()

"""The Python API: what `physanim train`, `evaluate`, `export` and `play` do, as functions.

    from physanim_jax import api
    from physanim_jax.train import TrainConfig

    result = api.train(TrainConfig(), "runs/walk")        # or resumes the run there
    figures = api.evaluate("runs/walk", push=(100,))       # the evaluation.json content
    api.export("runs/walk", "policy.onnx")                 # policy.onnx and policy.json
    played = api.play("runs/walk", clip=0)                 # a PlayResult (play.write writes it)

A run folder's checkpoints are what every function after `train` reads (the newest, or `step`),
exactly as the commands do; the commands are these functions plus argument parsing and printing.
Configs are the typed dataclasses of `physanim_jax.train.config` (`TrainConfig` and its
sections), not Hydra's YAML: presets are for the command line.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where used: `physanim --help` starts without JAX
    from physanim_jax.play.rollout import PlayResult
    from physanim_jax.train.config import TrainConfig
    from physanim_jax.train.loop import TrainResult
    from physanim_jax.train.policy import LoadedPolicy

POLICIES = ("trained", "zero")
"""What `evaluate` plays: the checkpoint's deterministic policy, or the zero action beside it."""


def train(
    config: TrainConfig | None = None,
    run_dir: str | os.PathLike = "runs/api",
    *,
    render: bool = True,
    on_iteration: Callable | None = None,
) -> TrainResult:
    """Train `config` (None: the defaults, `TrainConfig()`) in `run_dir` (resuming the run there when `config.experiment.resume`, the
    default) as `physanim train` does; `render`: the checkpoint renders in TensorBoard (when it is
    on). Raises what `train.loop.train` raises (`Preempted`, `TrainingDiverged`, a `PhysanimError`)."""
    from physanim_jax.play.render import make_checkpoint_render
    from physanim_jax.train.config import TrainConfig
    from physanim_jax.train.loop import train as train_loop

    return train_loop(TrainConfig() if config is None else config, run_dir, on_iteration=on_iteration, make_render=make_checkpoint_render if render else None)


def evaluate(
    run: str | os.PathLike | LoadedPolicy,
    *,
    starts: int | None = None,
    horizon: float | None = None,
    push: float | Sequence[float] = (),
    motions: Sequence[str | os.PathLike] = (),
    joystick: str | os.PathLike | None = None,
    policy: str = "trained",
    step: int | None = None,
    seed: int = 0,
) -> dict:
    """`physanim evaluate`: survival, tracking error (cm) and, with `push` forces (N), push
    survival and recovery per clip, over `starts` evenly spaced starts of `horizon` seconds (None: `EvalConfig`'s 16 and 10); on the
    run's own clips or `motions` (files of its rig); a steered run follows its random input or
    the `joystick` script. Returns what `evaluate` writes to evaluation.json."""
    from physanim_jax.train.evaluate import EvalConfig, make_tracking_evaluator, parse_pushes, policy_actor, zero_actor

    if policy not in POLICIES:
        raise ValueError(f"policy {policy!r}: one of {', '.join(POLICIES)}")
    loaded = _loaded(run, step)
    given = {"starts": starts, "horizon_seconds": horizon}
    pushes = parse_pushes(push) if isinstance(push, str) else push
    config = EvalConfig(push_newtons=pushes, **{k: v for k, v in given.items() if v is not None})
    clips_of = _clips(loaded, motions)
    env = loaded.make_env(clips_of)
    script = None
    if joystick is not None:
        from physanim_jax.kinematic.joystick import load_joystick

        script = load_joystick(joystick, env.controller.inputs)
    run_eval = make_tracking_evaluator(env, config, joystick=script)
    if policy == "zero":
        clips = run_eval(zero_actor(env.action_size), None, seed=seed)
    else:
        clips = run_eval(policy_actor(loaded.networks), (loaded.params, loaded.normalizer), seed=seed)
    return {"run": str(loaded.path.parent.parent), "step": loaded.step, "policy": policy, "config": dataclasses.asdict(config), "clips": clips}


def export(
    run: str | os.PathLike,
    out: str | os.PathLike,
    *,
    flavour: str = "mlagents",
    step: int | None = None,
    vectors: str | os.PathLike | None = None,
    vector_steps: int = 60,
) -> tuple[Path, Path]:
    """`physanim export`: the deterministic policy as ONNX at `out` (`flavour`: the engine's
    graph contract) and its sidecar beside it (`.json`), optionally test vectors; returns the
    ONNX and sidecar paths."""
    from physanim_jax.export.policy import export_policy

    return export_policy(run, out, flavour=flavour, step=step, vectors=vectors, vector_steps=vector_steps)


def play(
    run: str | os.PathLike | LoadedPolicy,
    *,
    clip: int = 0,
    frame: int = 0,
    duration: float | None = None,
    motions: Sequence[str | os.PathLike] = (),
    joystick: str | os.PathLike | None = None,
    step: int | None = None,
) -> PlayResult:
    """`physanim play`: the policy simulated from `clip`'s `frame` (a cyclic clip several loops
    unless `duration` or a `joystick` script says otherwise), as a `PlayResult`: the simulated
    and reference motions on the original rig, the tracking error, where it fell.
    `play.write.write_result(result, path)` writes it as `play --out` does."""
    from physanim_jax.play.rollout import default_duration
    from physanim_jax.play.rollout import play as play_policy

    loaded = _loaded(run, step)
    clips_of = _clips(loaded, motions)
    if 0 <= clip < len(clips_of):
        duration = default_duration(clips_of[clip], duration, joystick is not None)
    return play_policy(loaded, clips_of, clip=clip, start_frame=frame, duration=duration, joystick=joystick)


def _loaded(run, step: int | None) -> LoadedPolicy:
    """`run` itself if it is a loaded policy, else its checkpoint's (`step`, or the newest)."""
    from physanim_jax.train.policy import LoadedPolicy, load_policy

    return run if isinstance(run, LoadedPolicy) else load_policy(run, step)


def _clips(loaded: LoadedPolicy, motions: Sequence[str | os.PathLike]) -> list:
    """The clips to play: `motions` (files of the policy's rig), else the ones it trained on."""
    from physanim_jax.play.rollout import load_motions_for

    return load_motions_for(loaded, motions) if motions else loaded.motions

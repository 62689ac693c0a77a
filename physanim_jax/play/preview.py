"""`physanim reference`: the kinematic controller alone, no physics and no policy.

`preview(env, ...)` runs the env's reference character (`DReConEnv.controller`) on a scripted or
random joystick and reports how well it follows it (`kinematic.steering`); `write_preview` puts
the first episode on the original rig: the HTML viewer of `physanim view` (reference only, the
command velocity error as its curve) or any rig writer (`play.write.write_tracks`). What a
user sees here is what a policy would be trained to track.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from physanim_jax.kinematic import steering
from physanim_jax.kinematic.joystick import load_joystick
from physanim_jax.play.write import SUFFIXES, check_output, write_tracks
from physanim_jax.ragdoll.mapping import qpos_to_motion

HTML_SUFFIXES = (".html", ".htm")
DEFAULT_SECONDS = 30.0
"""Preview length without a joystick script: long enough for several random commands."""


class Preview(NamedTuple):
    """env: the env whose controller played; frames: `steering.ReferenceFrames` [T + 1, E];
    report: the figures (`steering.steering_figures` plus controller, episodes, joystick)."""

    env: object
    frames: steering.ReferenceFrames
    report: dict


def check_preview(out: str | os.PathLike) -> Path:
    """`out` if a preview can be written there (checked before anything runs), else ValueError/OSError."""
    out = Path(out)
    if out.suffix.lower() in HTML_SUFFIXES:
        return check_output(out.with_suffix(".bvh")).with_suffix(out.suffix)  # the same folder checks
    if out.suffix.lower() not in SUFFIXES:
        raise ValueError(f"{out}: the output must end in .html, {', '.join(SUFFIXES)}")
    return check_output(out)


def preview(env, joystick: str | os.PathLike | None = None, duration: float | None = None, episodes: int | None = None, seed: int = 0) -> Preview:
    """Run `env.controller` for `duration` seconds (default: the joystick script's length, else
    `DEFAULT_SECONDS`) in `episodes` episodes (default 1 with a script, else 16): the first from
    the first clip's first frame, the others from random clip frames; `joystick` a script file
    (`load_joystick`) every episode follows, or None: each its own random input (from `seed`)."""
    controller, dt = env.controller, env.control_dt
    script = None if joystick is None else load_joystick(joystick, controller.inputs)
    seconds = duration if duration is not None else (script.duration if script is not None else DEFAULT_SECONDS)
    steps = int(round(seconds / dt))
    if steps < 1:
        raise ValueError(f"nothing to play: {seconds:g} s is under one control step ({dt:g} s)")
    episodes = episodes if episodes is not None else (1 if script is not None else 16)
    if not 1 <= episodes <= 4096:
        raise ValueError(f"--episodes must be 1 to 4096, got {episodes}")
    key_starts, key_run = jax.random.split(jax.random.key(seed))
    first = steering.first_frame(1)
    starts = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), first, steering.random_starts(env.library, key_starts, episodes - 1))
    inputs = None if script is None else jnp.asarray(script.inputs(steps, dt))
    frames = steering.make_reference_rollout(controller, steps)(starts, jax.random.split(key_run, episodes), inputs)
    figures = steering.reference_figures(frames, env.ragdoll, env.library, env.clip_names)
    head = {"controller": env.config.kinematic, "episodes": episodes, "joystick": None if joystick is None else os.fspath(joystick)}
    return Preview(env, frames, head | figures)


def write_preview(result: Preview, out: str | os.PathLike) -> list[Path]:
    """Write the first episode of `result` at `out` (see `check_preview`); the paths written."""
    from physanim_jax.play.rollout import PlayResult

    out = check_preview(out)
    env, dt = result.env, result.env.control_dt
    qpos = np.asarray(result.frames.qpos[:, 0], np.float64)
    name = f"{env.clip_names[0]}_{env.config.kinematic}"
    motion = qpos_to_motion(env.ragdoll, qpos, 1.0 / dt, name=name)
    if out.suffix.lower() not in HTML_SUFFIXES:
        return write_tracks(env.ragdoll.rig, {"reference": motion}, out)
    from physanim_jax.play.view import write_view

    velocity, _ = steering.root_velocity(result.frames, dt)
    error = np.nan_to_num(np.linalg.norm(velocity[:, 0] - result.frames.desired[:, 0], axis=-1))
    shown = PlayResult(env.ragdoll.rig, motion, motion, error, None, env.ragdoll, qpos, qpos)
    return [write_view(shown, out, f"{env.ragdoll.rig.name}: {env.config.kinematic}", reference_only=True)]

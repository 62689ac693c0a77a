"""How well a kinematic controller follows its joystick, with no physics and no training.

`make_reference_rollout` runs a controller (batched, jitted) on a scripted joystick or its own
random one and returns the reference character's frames; `steering_figures` turns them into the
figures `physanim reference` reports and `benchmarks/steering.py` tabulates:

- velocity error (m/s): |horizontal root velocity (mean over `VELOCITY_WINDOW`) - command|;
- heading error (degrees): the angle between the two, where the command's speed is over
  `MIN_COMMAND_SPEED`;
- foot sliding (cm/s): how fast the point a foot stands on moves along the floor while the
  frame played plants it (`foot_sliding`), beside the same figure of the source clips weighted
  by how much each played;
- the share of frames each clip played, and transitions (jumps between clips or frames) per second.

Both errors leave out `RESPONSE_TIME` after each command change (and the start): the time a
controller takes to respond. `COURSES` are the scripted joysticks of the benchmark, as data.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from physanim_jax.geometry import planar
from physanim_jax.kinematic.clips import ClipLibrary, KinematicController, PlaybackState, playback_reset
from physanim_jax.kinematic.feet import STANCE_HEIGHT, Soles, make_soles, planted_table, world_sole_points
from physanim_jax.kinematic.joystick import JoystickScript
from physanim_jax.kinematic.motion_matching import foot_bodies, leg_bodies
from physanim_jax.ragdoll.builder import Ragdoll

VELOCITY_WINDOW = 0.5
"""Seconds over which the root's horizontal velocity is averaged (a stride or two)."""
RESPONSE_TIME = 1.0
"""Seconds after a command change (and the start) that the errors leave out."""
MIN_COMMAND_SPEED = 0.3
"""m/s: slower commands have no direction to compare headings with."""

COURSES: dict[str, list[dict]] = {
    "straight_0.8": [{"time": 0.0, "direction": 0.0, "speed": 0.8}, {"time": 10.0}],
    "straight_1.7": [{"time": 0.0, "direction": 0.0, "speed": 1.7}, {"time": 10.0}],
    "straight_2.6": [{"time": 0.0, "direction": 0.0, "speed": 2.6}, {"time": 10.0}],
    "straight_3.5": [{"time": 0.0, "direction": 0.0, "speed": 3.5}, {"time": 10.0}],
    "turn_90": [{"time": 0.0, "direction": 0.0, "speed": 1.0}, {"time": 4.0, "direction": 1.5708}, {"time": 10.0}],
    "turn_180": [{"time": 0.0, "direction": 0.0, "speed": 1.0}, {"time": 4.0, "direction": 3.1416}, {"time": 10.0}],
    "slalom": [
        {"time": 0.0, "direction": 0.0, "speed": 1.2},
        *({"time": 2.0 * k, "direction": 0.7854 * (-1) ** k} for k in range(1, 7)),
        {"time": 14.0},
    ],
}
"""Scripted joysticks for a controller whose inputs are (direction, speed) (motion matching):
straight runs at four speeds spaced evenly from 0.8 to 3.5 m/s, a 90 and a 180 degree turn at
a walk, and a slalom (45 degrees either side every 2 s). Rows as `--joystick` files hold them."""


def course_script(name: str, names: Sequence[str]) -> JoystickScript:
    """The `COURSES` entry `name` as a `JoystickScript` for a controller with inputs `names`."""
    rows = COURSES[name]
    times = np.array([r["time"] for r in rows], np.float64)
    values, current = [], np.zeros(len(names))
    for r in rows:
        current = current.copy()
        for i, n in enumerate(names):
            current[i] = r.get(n, current[i])
        values.append(current)
    return JoystickScript(tuple(names), times, np.stack(values))


class ReferenceFrames(NamedTuple):
    """A rollout's frames [T + 1, E, ...] (the start, then every control step): qpos [nq];
    desired [2] (the controller's desired velocity, world); clip, frame [] (what plays)."""

    qpos: np.ndarray
    desired: np.ndarray
    clip: np.ndarray
    frame: np.ndarray


def make_reference_rollout(controller: KinematicController, steps: int):
    """`rollout(starts (PlaybackState [E]), keys [E], inputs) -> ReferenceFrames` of the
    controller alone for `steps` control steps, jitted; `inputs` [steps, I] the same joystick for
    every env, [steps, E, I] one per env, or None: each env's own random input (seeded by its key)."""

    def one(start, key, inputs):
        def frame(state):
            return controller.pose(state)[0], controller.desired_velocity(state), controller.playing(state)

        def step(state, command):
            state = controller.step(state) if command is None else controller.step(state, command)
            return state, frame(state)

        state = controller.start(start, key)
        first = frame(state)
        _, rest = jax.lax.scan(step, state, inputs, length=steps)
        return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, rest)

    @jax.jit
    def rollout(starts, keys, inputs):
        shared = inputs is None or inputs.ndim == 2
        if not shared:
            inputs = jnp.swapaxes(inputs, 0, 1)
        qpos, desired, playing = jax.vmap(one, in_axes=(0, 0, None if shared else 0), out_axes=1)(starts, keys, inputs)
        return qpos, desired, playing.clip, playing.frame

    def run(starts: PlaybackState, keys: jax.Array, inputs: jax.Array | None) -> ReferenceFrames:
        return ReferenceFrames(*(np.asarray(a) for a in jax.device_get(rollout(starts, keys, inputs))))

    return run


def foot_sliding(points: np.ndarray, stands: np.ndarray, dt: float, height: float = STANCE_HEIGHT) -> tuple[float, int]:
    """(sum of sliding speeds (cm/s), samples) of sole points [T, ..., F, P, 3]: per foot and
    step, the horizontal speed of its lowest point to the next frame, where the animation plants
    that foot in both frames (`stands` [T, ..., F], `feet.planted_table` of the frames played)
    and the point is within `height` of the floor (z = 0: the env grounds its clips). A planted
    foot's contact point does not move; a rolling foot's passes from point to point."""
    lowest = np.argmin(points[:-1, ..., 2], axis=-1)[..., None, None]  # [T - 1, ..., F, 1, 1]
    now = np.take_along_axis(points[:-1], lowest, axis=-2)[..., 0, :]
    then = np.take_along_axis(points[1:], lowest, axis=-2)[..., 0, :]
    counted = stands[:-1] & stands[1:] & (now[..., 2] < height)
    speed = np.linalg.norm(then[..., :2] - now[..., :2], axis=-1) / dt * 100.0
    return float(speed[counted].sum()), int(counted.sum())


def clip_sliding(ragdoll: Ragdoll, library: ClipLibrary, soles: Soles, table: np.ndarray) -> np.ndarray:
    """[C] each clip's mean foot sliding (cm/s, `foot_sliding`) over its frames as they play
    (`table`: `feet.planted_table`; NaN for a clip whose feet never stand)."""
    out = np.full(len(library.num_frames), np.nan)
    for c, n in enumerate(np.asarray(library.num_frames)):
        points = world_sole_points(ragdoll, soles, np.asarray(library.qpos[c, :n], np.float64))
        total, count = foot_sliding(points, table[c, :n], library.dt)
        out[c] = total / count if count else np.nan
    return out


def reference_figures(frames: ReferenceFrames, ragdoll: Ragdoll, library: ClipLibrary, clip_names: Sequence[str]) -> dict:
    """`steering_figures` of a rollout of a controller over `library` (the env's: grounded, at
    the control rate), the feet and the clips' own sliding measured here."""
    steps, envs = frames.qpos.shape[:2]
    if any(p == "foot" for p in ragdoll.topology.part):
        soles = make_soles(ragdoll, leg_bodies(ragdoll, foot_bodies(ragdoll)))
        table = planted_table(ragdoll, soles, library)
        points = world_sole_points(ragdoll, soles, frames.qpos.reshape(steps * envs, -1).astype(np.float64))
        points = points.reshape((steps, envs) + points.shape[1:])
        stands = table[frames.clip, frames.frame]
        slide = clip_sliding(ragdoll, library, soles, table)
    else:  # nothing stands: no sliding to measure
        points, stands, slide = np.zeros((steps, envs, 0, 1, 3)), np.zeros((steps, envs, 0), bool), np.full(len(clip_names), np.nan)
    return steering_figures(frames, library.dt, clip_names, np.asarray(library.num_frames), points, stands, slide)


def random_starts(library: ClipLibrary, key: jax.Array, num: int) -> PlaybackState:
    """`num` random clip frames (`playback_reset`'s reference state initialisation)."""
    return jax.vmap(lambda k: playback_reset(library, k))(jax.random.split(key, num))


def first_frame(num: int, clip: int = 0, frame: int = 0) -> PlaybackState:
    """`num` starts at one clip frame."""
    return PlaybackState(jnp.full(num, clip, jnp.int32), jnp.full(num, frame, jnp.int32), jnp.zeros((num, 3), jnp.float32))


def _transitions(clip: np.ndarray, frame: np.ndarray, num_frames: np.ndarray) -> np.ndarray:
    """[T - 1, E] whether each step jumped: to another clip, or to a frame that is not 0-2
    frames on (the most rate warping plays in a step), a loop's wrap to its start aside."""
    step = frame[1:] - frame[:-1]
    wrap = (frame[1:] <= 1) & (frame[:-1] >= num_frames[clip[:-1]] - 3)
    return (clip[1:] != clip[:-1]) | ~(((step >= 0) & (step <= 2)) | wrap)


def root_velocity(frames: ReferenceFrames, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(the root's horizontal velocity averaged over the last `VELOCITY_WINDOW` [T + 1, E, 2]
    (NaN before a full window), whether each frame counts [T + 1, E]: a full window and at
    least `RESPONSE_TIME` since the command last changed (the start counts as a change))."""
    root = frames.qpos[..., :2]
    window = max(int(round(VELOCITY_WINDOW / dt)), 1)
    velocity = np.full_like(root, np.nan)
    velocity[window:] = (root[window:] - root[:-window]) / (window * dt)
    command = frames.desired
    changed = np.zeros(command.shape[:2], bool)
    changed[0] = True
    changed[1:] = np.any(np.abs(command[1:] - command[:-1]) > 1e-4, axis=-1)
    steps = np.arange(len(command))[:, None]
    last_change = np.maximum.accumulate(np.where(changed, steps, 0), axis=0)
    return velocity, (steps >= window) & (steps - last_change >= int(round(RESPONSE_TIME / dt)))


def _stats(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"mean": None, "p95": None}
    return {"mean": round(float(values.mean()), 4), "p95": round(float(np.percentile(values, 95)), 4)}


def steering_figures(
    frames: ReferenceFrames,
    dt: float,
    clip_names: Sequence[str],
    num_frames: np.ndarray,
    soles: np.ndarray,
    stands: np.ndarray,
    clip_slide: np.ndarray,
) -> dict:
    """The report of a rollout (see the module doc): velocity_error_m_s and heading_error_deg
    {mean, p95} pooled over every env's counted frames, foot_sliding_cm_s {reference, clips},
    clip_share {name: share of frames}, transitions_per_s. `soles` [T + 1, E, F, P, 3]: the
    reference's sole points (`feet.world_sole_points`); `stands` [T + 1, E, F]: which feet the
    frames played plant; `clip_slide` [C]: `clip_sliding`."""
    velocity, counted = root_velocity(frames, dt)
    command = frames.desired
    error = np.linalg.norm(velocity - command, axis=-1)
    moving = counted & (np.linalg.norm(command, axis=-1) > MIN_COMMAND_SPEED)
    turn = np.arctan2(velocity[..., 1], velocity[..., 0]) - np.arctan2(command[..., 1], command[..., 0])
    heading = np.degrees(np.abs(planar.wrap(turn)))

    share = np.bincount(frames.clip.ravel(), minlength=len(clip_names)) / frames.clip.size
    total, count = foot_sliding(soles, stands, dt)
    weighted = np.nansum(share * clip_slide) / max(np.sum(share[np.isfinite(clip_slide)]), 1e-9)
    jumps = _transitions(frames.clip, frames.frame, np.asarray(num_frames))
    seconds = (len(command) - 1) * dt
    return {
        "seconds": round(seconds, 3),
        "velocity_error_m_s": _stats(error[counted]),
        "heading_error_deg": _stats(heading[moving]),
        "foot_sliding_cm_s": {"reference": round(total / count, 3) if count else None, "clips": round(float(weighted), 3)},
        "clip_share": {name: round(float(s), 4) for name, s in zip(clip_names, share) if s > 0},
        "transitions_per_s": round(float(jumps.sum() / (seconds * jumps.shape[1])), 4),
    }

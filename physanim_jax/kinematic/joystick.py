"""The desired trajectory from a joystick, pure JAX (vmappable, jittable).

A `Command` (direction, speed, in world or in the character's frame) gives a goal velocity and
facing; a `Trajectory` (the "simulation object" of Holden's motion matching: velocity with an
acceleration state, facing with an angular velocity) follows the goal through critically damped
springs, and `predict` evaluates those springs in closed form at future times, which is the
trajectory part of a motion-matching query. `decay` is the same spring with a zero goal, used
to fade inertialization offsets. `random_command` is the random joystick DReCon trains with;
`load_joystick` reads the scripted one play and evaluation use.

Springs use Holden's damping y = 2 ln 2 / halflife; every update is the exact solution for a
constant goal, so k steps of dt equal one step of k dt.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from physanim_jax.checks import MAX_SECONDS
from physanim_jax.errors import PhysanimError
from physanim_jax.geometry import planar

LN2 = 0.6931471805599453


class Command(NamedTuple):
    """A joystick command: `direction` [] (radians, world; relative to the character's heading
    when `local`), `speed` [] (m/s), `local` [] bool."""

    direction: jax.Array
    speed: jax.Array
    local: jax.Array


def command(direction: float | jax.Array, speed: float | jax.Array, local: bool | jax.Array = False) -> Command:
    """A `Command` with the dtypes the controller state holds (float32, float32, bool)."""
    return Command(jnp.asarray(direction, jnp.float32), jnp.asarray(speed, jnp.float32), jnp.asarray(local, jnp.bool_))


class Trajectory(NamedTuple):
    """The desired motion's spring state, world frame: `velocity` [2] and `acceleration` [2]
    (m/s, m/s^2, horizontal), `facing` [] (yaw, rad) and `angular_velocity` [] (rad/s)."""

    velocity: jax.Array
    acceleration: jax.Array
    facing: jax.Array
    angular_velocity: jax.Array


def damping(halflife: float) -> float:
    """Holden's spring damping y for a halflife (s)."""
    return 2.0 * LN2 / halflife


def goal(cmd: Command, heading: jax.Array, facing: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(goal velocity [2] world, goal facing []) of a command for a character heading `heading`;
    the goal facing is along the goal velocity, or the current `facing` when the stick is idle."""
    direction = cmd.direction + jnp.where(cmd.local, heading, 0.0)
    velocity = cmd.speed * jnp.stack([jnp.cos(direction), jnp.sin(direction)])
    return velocity, jnp.where(cmd.speed > 1e-3, direction, facing)


def spring_velocity(velocity, acceleration, goal_velocity, halflife: float, t):
    """Critically damped velocity spring after `t` seconds: (displacement, velocity, acceleration),
    the displacement being the exact integral of the velocity from 0 to t."""
    y = damping(halflife)
    j0 = velocity - goal_velocity
    j1 = acceleration + j0 * y
    e = jnp.exp(-y * t)
    displacement = e * (-j1 / (y * y) + (-j0 - j1 * t) / y) + j1 / (y * y) + j0 / y + goal_velocity * t
    return displacement, e * (j0 + j1 * t) + goal_velocity, e * (acceleration - j1 * y * t)


def spring_angle(angle, angular_velocity, goal_angle, halflife: float, t):
    """Critically damped angle spring after `t` seconds: (angle, angular velocity); the goal is
    reached the short way round."""
    y = damping(halflife)
    j0 = planar.wrap(angle - goal_angle)
    j1 = angular_velocity + j0 * y
    e = jnp.exp(-y * t)
    return goal_angle + e * (j0 + j1 * t), e * (angular_velocity - j1 * y * t)


def decay(x: jax.Array, v: jax.Array, halflife: float, t: float) -> tuple[jax.Array, jax.Array]:
    """Offsets (x, v) decayed toward zero by a critically damped spring over `t` seconds."""
    y = damping(halflife)
    j1 = v + x * y
    e = jnp.exp(-y * t)
    return e * (x + j1 * t), e * (v - j1 * y * t)


COMMAND_CHANGE_M_S = 0.3
"""A step whose desired velocity moves by more than this (m/s, a vector difference: a turn of
the command by 20 degrees at 0.9 m/s, or a change of speed) is a command change (the env's
`EnvConfig.command_slack_seconds`, evaluation's `failure_context`)."""


def command_changed(before: jax.Array, after: jax.Array) -> jax.Array:
    """Whether the desired velocity [..., 2] (m/s) moved from `before` to `after` by more than
    `COMMAND_CHANGE_M_S`."""
    return jnp.linalg.norm(after - before, axis=-1) > COMMAND_CHANGE_M_S


def fade(x: jax.Array, v: jax.Array, halflife: float, t: float) -> tuple[jax.Array, jax.Array]:
    """Offsets (x, v) after `t` seconds of a velocity fading exponentially with `halflife`: the
    distance it covers is added to x and kept (no spring pulls x back)."""
    rate = np.log(2.0) / halflife
    keep = np.exp(-rate * t)
    return x + v * ((1.0 - keep) / rate), v * keep


def trajectory_step(traj: Trajectory, goal_velocity, goal_facing, halflife: float, dt: float) -> Trajectory:
    """The spring state one step of `dt` later (the displacement is not kept: the character's
    own root says where it is)."""
    _, velocity, acceleration = spring_velocity(traj.velocity, traj.acceleration, goal_velocity, halflife, dt)
    facing, angular_velocity = spring_angle(traj.facing, traj.angular_velocity, goal_facing, halflife, dt)
    return Trajectory(velocity, acceleration, planar.wrap(facing), angular_velocity)


def predict(traj: Trajectory, goal_velocity, goal_facing, halflife: float, times: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The desired trajectory at future `times` [K] (s) for a constant goal: (displacements
    [K, 2] world, from the present position; facings [K] yaw)."""
    displacement, _, _ = spring_velocity(traj.velocity, traj.acceleration, goal_velocity, halflife, times[:, None])
    facing, _ = spring_angle(traj.facing, traj.angular_velocity, goal_facing, halflife, times)
    return displacement, facing


def random_command(key: jax.Array, speeds: Sequence[tuple[float, float]]) -> Command:
    """A random world-frame command: direction uniform on the circle, speed uniform over the
    union of the disjoint intervals `speeds` ((low, high) m/s, e.g. one: a plain range)."""
    key_dir, key_speed = jax.random.split(key)
    direction = jax.random.uniform(key_dir, (), jnp.float32, -jnp.pi, jnp.pi)
    low = np.array([lo for lo, _ in speeds], np.float32)
    width = np.array([hi - lo for lo, hi in speeds], np.float32)
    # One uniform draw over the intervals laid end to end, then mapped back into its interval.
    u = jax.random.uniform(key_speed, (), jnp.float32, 0.0, float(width.sum()))
    edges = np.cumsum(width) - width
    which = jnp.clip(jnp.searchsorted(jnp.asarray(edges), u, side="right") - 1, 0, len(speeds) - 1)
    speed = jnp.asarray(low)[which] + u - jnp.asarray(edges)[which]
    return Command(direction, speed, jnp.bool_(False))


# ---------------------------------------------------------------------------------------------
# Scripted input (play and evaluation), host side


class JoystickError(PhysanimError):
    """A joystick script that cannot be read; the message is one line naming the file."""


MAX_SCRIPT_BYTES = 16 * 2**20
"""Largest joystick script read: an hour of rows at 30 Hz is about 4 MB."""

MAX_INPUT = 100.0
"""Largest size of an input value: speeds (m/s), angles (rad) and flags are all far below it,
and float32 holds it exactly enough (1e308 would become inf there)."""


class JoystickScript(NamedTuple):
    """A scripted input: at `times` [N] (s, ascending from 0) the input vector becomes `values`
    [N, I] (in `names` order) and holds until the next row; the script ends at `times[-1]`."""

    names: tuple[str, ...]
    times: np.ndarray
    values: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def inputs(self, steps: int, dt: float) -> np.ndarray:
        """[steps, I] float32: the input in force during each control step (step k starts at k dt)."""
        row = np.searchsorted(self.times, np.arange(steps) * dt + 1e-9, side="right") - 1
        return self.values[np.maximum(row, 0)].astype(np.float32)


def _script_rows(path: str) -> list[dict]:
    with open(path, encoding="utf-8") as f:
        text = f.read(MAX_SCRIPT_BYTES + 1)  # bounded: the path may be /dev/zero
    if len(text) > MAX_SCRIPT_BYTES:
        raise ValueError(f"larger than {MAX_SCRIPT_BYTES // 2**20} MB; a joystick script is a few rows per second")
    if path.lower().endswith(".json"):
        try:
            data = json.loads(text)
        except RecursionError:
            raise ValueError("nested too deeply (a joystick script is a flat list of rows)") from None
        rows = data.get("inputs") if isinstance(data, dict) else data
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise ValueError('expected a list of {"time": seconds, <input>: value} rows (or {"inputs": [...]})')
        return rows
    lines = [line for line in csv.reader(io.StringIO(text)) if line and not line[0].lstrip().startswith("#")]
    if not lines:
        raise ValueError("no header row (time,<input>,...)")
    header = [h.strip() for h in lines[0]]
    rows = []
    for n, line in enumerate(lines[1:], start=2):
        if len(line) != len(header):
            raise ValueError(f"row {n} has {len(line)} fields, the header {len(header)}")
        rows.append({h: v.strip() for h, v in zip(header, line) if v.strip() != ""})
    return rows


def load_joystick(path: str | os.PathLike, names: Sequence[str]) -> JoystickScript:
    """Read a joystick script for a controller whose inputs are `names`: JSON (a list of
    {"time": seconds, <input>: value} rows) or CSV (a header "time,<input>,..." then rows).
    A row sets the inputs it names; the others keep their value (0 before any row sets them).
    Errors: `JoystickError`, one line naming the file."""
    source = os.fspath(path)
    names = tuple(names)
    if not names:
        raise JoystickError(source, "this run's kinematic controller takes no joystick input (env.kinematic=playback)")
    try:
        rows = _script_rows(source)
        if not rows:
            raise ValueError("no rows")
        times, values, current = [], [], np.zeros(len(names))
        for n, row in enumerate(rows, start=1):
            unknown = sorted(set(row) - {"time", *names})
            if unknown:
                raise ValueError(f"row {n}: unknown inputs {unknown} (this controller's: {', '.join(names)})")
            if "time" not in row:
                raise ValueError(f"row {n} has no time")
            t = float(row["time"])
            current = current.copy()
            for i, name in enumerate(names):
                if name in row:
                    current[i] = float(row[name])
            if not (np.isfinite(t) and np.isfinite(current).all()):
                raise ValueError(f"row {n}: time and values must be finite numbers")
            if t > MAX_SECONDS or np.abs(current).max() > MAX_INPUT:
                raise ValueError(f"row {n}: times must be at most {MAX_SECONDS:g} s and input values within +-{MAX_INPUT:g}")
            if t < 0 or (times and t < times[-1]):
                raise ValueError(f"row {n}: times must start at 0 or later and never decrease, got {t:g}")
            times.append(t)
            values.append(current)
    except (OSError, ValueError, TypeError, json.JSONDecodeError) as e:
        raise JoystickError(source, e) from None
    return JoystickScript(names, np.asarray(times), np.stack(values))

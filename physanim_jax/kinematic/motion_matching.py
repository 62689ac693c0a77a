"""Motion matching (Clavet 2016; Holden's open implementation; DReCon's kinematic controller).

Host side, once: `build_database` turns a `ClipLibrary` and its `Ragdoll` into a feature
database: per frame, in the character frame (a smoothed root heading on the ground), the feet's
positions and velocities, the root's velocity, and the future trajectory (positions and
facings at three horizons), normalised per group with Holden's weights. The ragdoll is needed
besides the library for the foot kinematics and to find the feet (its topology's "foot" parts);
the library gives exactly the frames the controller plays, at the control rate.

Device side, pure JAX over an explicit `MatchingState` (vmappable, jittable):
`matching_reset`, `matching_start`, `matching_step` (random joystick, or an explicit
`Command`), `matching_pose`, `matching_desired_velocity`, `matching_flags`;
`make_motion_matching` packs them as a `KinematicController`. Each step the joystick moves the
desired trajectory (`joystick`); on schedule (every 0.1 s, when the command changes, at a clip
end) the database is searched by brute force for the frame whose features are nearest to the
query (the playing frame's pose features + the desired trajectory made local), staying on the
playing frame winning ties; a transition re-roots the new clip under the character and starts
inertialization offsets that hide the jump and decay with a critically damped spring (loop
wraps get the same treatment: the mocap loops do not close exactly).

Steering beyond Holden's: clips play at a rate that brings their speed toward the command's
(searches compare each frame's trajectory at its rate), the heading turns toward the desired
facing beyond the clip's own turn about the stance foot, and each step the character moves back
by how far a planted foot slid (`kinematic.feet`); `MatchingConfig` says why each is bounded.

Cyclic clips differ from Holden's (60 Hz, long takes): ours are single 1 s loops, so the future
trajectory runs on through the loop (with the clip's per-cycle SE(2) displacement, exactly as
playback loops) instead of clamping at the end, and every frame of a cyclic clip is a
candidate; the end-clamp and end margin apply to non-cyclic clips only.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from physanim_jax.batching import where_due
from physanim_jax.geometry import planar, quat
from physanim_jax.kinematic.clips import (
    NUM_FLAGS,
    ClipLibrary,
    KinematicController,
    PlaybackState,
    playback_pose,
    playback_reset,
    playback_step,
    translate_playback,
)
from physanim_jax.kinematic.config import MatchingConfig
from physanim_jax.kinematic.feet import STANCE_HEIGHT, Soles, make_soles, planted_slip, planted_table, sole_points
from physanim_jax.kinematic.joystick import (
    Command,
    Trajectory,
    command,
    decay,
    fade,
    goal,
    predict,
    random_command,
    trajectory_step,
)
from physanim_jax.ragdoll.builder import Ragdoll

__all__ = ["MatchingConfig", "MatchingState", "MotionDatabase", "build_database", "make_motion_matching"]


class MotionDatabase(struct.PyTreeNode):
    """The feature database and the tables the device step indexes.

    Attributes:
      library: the clips played (`ClipLibrary`).
      features: [C, T, F] normalised features per clip and frame; layout `groups`.
      mean, scale: [F] normalisation: features = (raw - mean) / scale.
      candidate: [C, T] frames a search may jump to.
      frame: [C, T, 3] the character frame (x, y, heading) in the clip's coordinates.
      frame_velocity: [C, T, 3] its rate of change (vx, vy, yaw rate).
      speed: [C, T] the character frame's horizontal speed (m/s), what playback-rate warping scales.
      trajectory: [C, T, K, 3] the future trajectory before normalisation: (x, y) in the
        character frame and the heading change, at each horizon (rate warping rescales them).
      feet_local: [C, T, F, 2] each foot in the character frame (x, y).
      planted: [C, T, F] whether each foot is planted (`feet.planted_table`).
      soles: the feet's sole points (`feet.Soles`), for the planted-foot correction.
      period: [C] frames of one loop (cyclic clips: T_c - 1, whose last frame repeats the first;
        others: T_c), for the distance between frames.
      qpos_adr, dof_adr: [H] hinge addresses in qpos / qvel.
      feet: body indices of the feet whose features are matched.
      speeds: the command speeds (m/s) the clips reach with rate warping, as disjoint
        (low, high) intervals within `MatchingConfig.speed_range` (what the random joystick draws).
      max_speed: the fastest any frame moves (m/s) at the highest rate.
      groups: (name, start, stop) of each feature group.
      horizons: future trajectory samples, in control steps.
      search_every, exclude_window: in control steps.
      config: the `MatchingConfig` it was built with.
    """

    library: ClipLibrary
    features: jax.Array
    mean: jax.Array
    scale: jax.Array
    candidate: jax.Array
    frame: jax.Array
    frame_velocity: jax.Array
    speed: jax.Array
    trajectory: jax.Array
    feet_local: jax.Array
    planted: jax.Array
    soles: Soles
    period: jax.Array
    qpos_adr: jax.Array
    dof_adr: jax.Array
    feet: tuple[int, ...] = struct.field(pytree_node=False)
    speeds: tuple[tuple[float, float], ...] = struct.field(pytree_node=False)
    max_speed: float = struct.field(pytree_node=False)
    groups: tuple[tuple[str, int, int], ...] = struct.field(pytree_node=False)
    horizons: tuple[int, ...] = struct.field(pytree_node=False)
    search_every: int = struct.field(pytree_node=False)
    exclude_window: int = struct.field(pytree_node=False)
    config: MatchingConfig = struct.field(pytree_node=False)

    @property
    def trajectory_start(self) -> int:
        """Index of the first trajectory feature: the features before it describe the pose."""
        return {n: a for n, a, _ in self.groups}["trajectory_position"]

    @property
    def warps_rate(self) -> bool:
        """Whether clips play at rates other than 1 (`MatchingConfig.rate_range`)."""
        return tuple(self.config.rate_range) != (1.0, 1.0)


class PoseOffsets(NamedTuple):
    """Inertialization offsets in the tangent space [nv]: x = (root position (3, world), root
    rotation (3, rotation vector, world, applied on the left), hinge angles (H)); v = (root
    linear velocity (3, world), root angular velocity (3, world), hinge velocities (H))."""

    x: jax.Array
    v: jax.Array


class MatchingState(NamedTuple):
    """One motion-matching character.

    Attributes:
      playback: the playing clip, frame and SE(2) root offset (`PlaybackState`).
      offsets: inertialization offsets added to the played pose (`PoseOffsets`).
      trajectory: the desired trajectory's spring state (`joystick.Trajectory`).
      command: the joystick (`joystick.Command`).
      timer: [] control steps until the random joystick draws a new command.
      since_search: [] control steps since the last search.
      key: the random joystick's PRNG key.
      phase: [] the fraction of a frame played beyond `playback.frame` (rate warping).
      rate: [] frames played per control step (1: the clip's own speed).
      turn: [] the orientation warp's yaw rate (rad/s).
      pivot: [2] the world point the warp turns the character about (its stance feet).
      soles: [F, P, 3] the feet's sole points in the pose now (`feet.sole_points`).
      slip: [2] the planted-foot correction's velocity (m/s, world) this step.
    """

    playback: PlaybackState
    offsets: PoseOffsets
    trajectory: Trajectory
    command: Command
    timer: jax.Array
    since_search: jax.Array
    key: jax.Array
    phase: jax.Array
    rate: jax.Array
    turn: jax.Array
    pivot: jax.Array
    soles: jax.Array
    slip: jax.Array


# ---------------------------------------------------------------------------------------------
# Host side: the database.


def foot_bodies(ragdoll: Ragdoll) -> tuple[int, ...]:
    """The first foot body of each leg (a "foot" part whose parent is not one), in body order."""
    topo = ragdoll.topology
    parent_part = [topo.part[p] if p >= 0 else None for p in topo.parent]
    feet = tuple(b for b, p in enumerate(topo.part) if p == "foot" and parent_part[b] != "foot")
    if not feet:
        raise ValueError("motion matching needs the ragdoll's feet: its topology has no 'foot' part")
    return feet


def leg_bodies(ragdoll: Ragdoll, feet: Sequence[int]) -> list[list[int]]:
    """Per foot body of `feet`, the foot bodies of its leg: itself and the "foot" parts below it (toes)."""
    topo = ragdoll.topology

    def below(b: int, f: int) -> bool:
        while b >= 0 and b != f:
            b = int(topo.parent[b])
        return b == f

    return [[b for b, p in enumerate(topo.part) if p == "foot" and below(b, f)] for f in feet]


def reachable_speeds(clip_speeds: Sequence[float], config: MatchingConfig) -> tuple[tuple[float, float], ...]:
    """The command speeds the clips reach: each moving clip's speed (m/s) times
    `config.rate_range`, merged, within `config.speed_range` (all of it when none overlaps or
    `reachable_commands` is off)."""
    low, high = config.speed_range
    if not config.reachable_commands:
        return ((float(low), float(high)),)
    spans = sorted((max(low, v * config.rate_range[0]), min(high, v * config.rate_range[1])) for v in clip_speeds if v >= MIN_CLIP_SPEED)
    merged: list[list[float]] = []
    for lo, hi in spans:
        if hi < lo:
            continue
        if merged and lo <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    return tuple((float(a), float(b)) for a, b in merged) or ((float(low), float(high)),)


MIN_CLIP_SPEED = 0.3
"""m/s: a clip (or frame) slower than this stands rather than moves; rate warping leaves it at its own rate."""


def _root_track(raw: np.ndarray, cyclic: bool, cycle: np.ndarray, first: int, last: int) -> np.ndarray:
    """Root (x, y, yaw) [last - first + 1, 3] at frames first..last of a clip with frames `raw`
    [n, 3]: a cyclic clip loops as playback does (frame m P + r is cycle^m * raw[r]); others
    hold their end frames."""
    n = len(raw)
    out = []
    for k in range(first, last + 1):
        if not cyclic:
            out.append(raw[min(max(k, 0), n - 1)])
            continue
        m, r = divmod(k, n - 1)
        step = cycle if m >= 0 else planar.inverse(cycle)
        g = np.zeros(3)
        for _ in range(abs(m)):
            g = planar.compose(g, step)
        out.append(planar.compose(g, raw[r]))
    track = np.array(out)
    track[:, 2] = np.unwrap(track[:, 2])
    return track


def _local(heading: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Horizontal parts of vectors v [T, ..., 2 or 3] rotated by -heading [T]."""
    c, s = np.cos(heading), np.sin(heading)
    c, s = c.reshape((-1,) + (1,) * (v.ndim - 2)), s.reshape((-1,) + (1,) * (v.ndim - 2))
    out = v.copy()
    out[..., 0] = c * v[..., 0] + s * v[..., 1]
    out[..., 1] = -s * v[..., 0] + c * v[..., 1]
    return out


def _foot_positions(ragdoll: Ragdoll, qpos: np.ndarray, feet: Sequence[int]) -> np.ndarray:
    """[T, F, 3] world positions of the foot bodies per frame (MuJoCo's C kinematics)."""
    data = mujoco.MjData(ragdoll.model)
    ids = ragdoll.body_ids[list(feet)]
    out = np.empty((len(qpos), len(feet), 3))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(ragdoll.model, data)
        out[t] = data.xpos[ids]
    return out


def build_database(library: ClipLibrary, ragdoll: Ragdoll, config: MatchingConfig = MatchingConfig()) -> MotionDatabase:
    """The motion-matching database of every frame of `library` (host side, NumPy)."""
    dt = library.dt
    horizons = tuple(max(1, round(h / dt)) for h in config.horizons)
    half = max(0, round(config.heading_window / dt)) // 2
    margin = max(1, round(config.end_margin / dt))
    feet = foot_bodies(ragdoll)
    soles = make_soles(ragdoll, leg_bodies(ragdoll, feet))
    qpos_all, qvel_all = np.asarray(library.qpos, np.float64), np.asarray(library.qvel, np.float64)
    num_frames, cyclic_all = np.asarray(library.num_frames), np.asarray(library.cyclic)
    cycles = np.asarray(library.cycle, np.float64)
    num_clips, length = qpos_all.shape[:2]

    raw = np.zeros((num_clips, length, 6 * len(feet) + 3 + 4 * len(horizons)))
    frame = np.zeros((num_clips, length, 3))
    frame_velocity = np.zeros((num_clips, length, 3))
    trajectory = np.zeros((num_clips, length, len(horizons), 3))
    feet_local = np.zeros((num_clips, length, len(feet), 2))
    candidate = np.zeros((num_clips, length), bool)
    valid = np.zeros((num_clips, length), bool)
    period = np.zeros(num_clips, np.int32)
    for c in range(num_clips):
        n, cyclic = int(num_frames[c]), bool(cyclic_all[c])
        q, v = qpos_all[c, :n], qvel_all[c, :n]
        root = np.stack([q[:, 0], q[:, 1], np.unwrap(quat.yaw(q[:, 3:7]))], -1)
        track = _root_track(root, cyclic, cycles[c], -half, n + max(horizons) + half)
        kernel = np.full(2 * half + 1, 1.0 / (2 * half + 1))
        smooth = np.stack([np.convolve(track[:, i], kernel, "valid") for i in range(3)], -1)  # frames 0..n+max(h)

        def future(k, n=n, cyclic=cyclic, smooth=smooth):
            idx = np.arange(n) + k
            return smooth[idx if cyclic else np.minimum(idx, n - 1)]

        now = smooth[:n]
        heading = now[:, 2]
        feet_pos = _foot_positions(ragdoll, q, feet)
        feet_vel = np.diff(feet_pos, axis=0, append=feet_pos[-1:]) / dt
        feet_vel[-1] = feet_vel[-2]  # the last frame has no successor: hold the previous velocity
        feet_pos = feet_pos - np.concatenate([now[:, None, :2], np.zeros((n, 1, 1))], -1)
        traj_pos = np.stack([_local(heading, future(k)[:, :2] - now[:, :2]) for k in horizons], 1)
        turn = np.stack([future(k)[:, 2] - heading for k in horizons], 1)
        traj_dir = np.stack([np.cos(turn), np.sin(turn)], -1)
        rows = np.concatenate(
            [
                _local(heading, feet_pos).reshape(n, -1),
                _local(heading, feet_vel).reshape(n, -1),
                _local(heading, v[:, :3]),
                traj_pos.reshape(n, -1),
                traj_dir.reshape(n, -1),
            ],
            -1,
        )
        vel = (smooth[1 : n + 1] - smooth[:n]) / dt

        def pad(a, n=n):
            return np.concatenate([a, np.repeat(a[-1:], length - n, 0)])

        raw[c] = pad(rows)
        frame[c] = pad(now)
        frame_velocity[c] = pad(vel)
        trajectory[c] = pad(np.concatenate([traj_pos, turn[..., None]], -1))
        feet_local[c] = pad(_local(heading, feet_pos)[..., :2])
        played = n - 1 if cyclic else n  # a cyclic clip's last frame repeats its first and never plays
        valid[c, :played] = True
        candidate[c, : (played if cyclic else max(1, n - margin))] = True
        period[c] = played

    sizes = [
        ("foot_position", 3 * len(feet), config.foot_position_weight),
        ("foot_velocity", 3 * len(feet), config.foot_velocity_weight),
        ("hip_velocity", 3, config.hip_velocity_weight),
        ("trajectory_position", 2 * len(horizons), config.trajectory_position_weight),
        ("trajectory_direction", 2 * len(horizons), config.trajectory_direction_weight),
    ]
    speed = np.linalg.norm(frame_velocity[..., :2], axis=-1)
    clip_speeds = [float(speed[c][valid[c]].mean()) for c in range(num_clips)]
    rows = raw[valid]
    mean = rows.mean(0)
    std = rows.std(0)
    scale = np.empty_like(mean)
    groups, start = [], 0
    for name, size, weight in sizes:
        group_std = std[start : start + size].mean()
        scale[start : start + size] = (group_std if group_std > 1e-8 else 1.0) / weight
        groups.append((name, start, start + size))
        start += size

    return MotionDatabase(
        library=library,
        features=jnp.asarray((raw - mean) / scale, jnp.float32),
        mean=jnp.asarray(mean, jnp.float32),
        scale=jnp.asarray(scale, jnp.float32),
        candidate=jnp.asarray(candidate),
        frame=jnp.asarray(frame, jnp.float32),
        frame_velocity=jnp.asarray(frame_velocity, jnp.float32),
        speed=jnp.asarray(speed, jnp.float32),
        trajectory=jnp.asarray(trajectory, jnp.float32),
        feet_local=jnp.asarray(feet_local, jnp.float32),
        planted=jnp.asarray(planted_table(ragdoll, soles, library)),
        soles=soles,
        period=jnp.asarray(period, jnp.int32),
        qpos_adr=jnp.asarray(ragdoll.qpos_adr, jnp.int32),
        dof_adr=jnp.asarray(ragdoll.dof_adr, jnp.int32),
        feet=feet,
        speeds=reachable_speeds(clip_speeds, config),
        max_speed=float(speed[valid].max() * config.rate_range[1]),
        groups=tuple(groups),
        horizons=horizons,
        search_every=max(1, round(config.search_every / dt)),
        exclude_window=round(config.exclude_window / dt),
        config=config,
    )


# ---------------------------------------------------------------------------------------------
# Device side: search.


def character_frame(db: MotionDatabase, playback: PlaybackState) -> jax.Array:
    """The character frame (x, y, heading) [3] in the world at a playback state."""
    return planar.compose(playback.offset, db.frame[playback.clip, playback.frame])


def query(db: MotionDatabase, state: MatchingState) -> jax.Array:
    """The normalised query [F]: the playing frame's pose features, then the desired trajectory
    (`joystick.predict` at the horizons) in the character frame."""
    pb = state.playback
    here = character_frame(db, pb)
    goal_velocity, goal_facing = goal(state.command, here[2], state.trajectory.facing)
    times = jnp.asarray(db.horizons, jnp.float32) * db.library.dt
    displacement, facing = predict(state.trajectory, goal_velocity, goal_facing, db.config.trajectory_halflife, times)
    c, s = jnp.cos(here[2]), jnp.sin(here[2])
    local = jnp.stack([c * displacement[:, 0] + s * displacement[:, 1], -s * displacement[:, 0] + c * displacement[:, 1]], -1)
    direction = jnp.stack([jnp.cos(facing - here[2]), jnp.sin(facing - here[2])], -1)
    start = db.trajectory_start
    trajectory = (jnp.concatenate([local.ravel(), direction.ravel()]) - db.mean[start:]) / db.scale[start:]
    return jnp.concatenate([db.features[pb.clip, pb.frame, :start], trajectory])


def rates(db: MotionDatabase, speed: jax.Array, frame_speed: jax.Array | None = None) -> jax.Array:
    """The playback rate frames moving at `frame_speed` (m/s; default every frame's, [C, T])
    would take for a command of `speed`: the one that brings their speed to the command's,
    within `rate_range`; 1 for a frame that stands."""
    lo, hi = db.config.rate_range
    frame_speed = db.speed if frame_speed is None else frame_speed
    moving = frame_speed >= MIN_CLIP_SPEED
    return jnp.where(moving, jnp.clip(speed / jnp.where(moving, frame_speed, 1.0), lo, hi), 1.0)


def _warped_trajectory(db: MotionDatabase, rate: jax.Array) -> jax.Array:
    """[4K, C, T] normalised trajectory features of every frame played at `rate` [C, T],
    feature-major (`search`'s layout): its future positions and turns at the horizons scale
    with the rate (to first order)."""
    start = db.trajectory_start
    position = jnp.moveaxis(db.trajectory[..., :2], (2, 3), (0, 1)) * rate  # [K, 2, C, T]
    sin, cos = planar.sincos(jnp.moveaxis(db.trajectory[..., 2], 2, 0) * rate)  # [K, C, T]
    raw = jnp.concatenate([position.reshape((-1,) + rate.shape), jnp.stack([cos, sin], 1).reshape((-1,) + rate.shape)])
    return (raw - db.mean[start:, None, None]) / db.scale[start:, None, None]


def search(
    db: MotionDatabase, q: jax.Array, clip: jax.Array, frame: jax.Array, force: jax.Array, speed: jax.Array | float = 1.0
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Brute-force nearest neighbour of the query `q` [F] over every candidate frame, frames of
    the playing clip within `exclude_window` of `frame` left out; the playing frame's own cost,
    less `continuing_bias`, seeds the best, so staying wins ties (unless `force`, e.g. at a clip end).
    With rate warping each frame's trajectory is compared as it would play for a command of
    `speed` (m/s). Returns (clip, frame, switched, the new frame's rate)."""
    # Feature-major ([F, C, T]: the sum runs over the leading axis, each term a contiguous row of
    # frames) and the warp's turns through `planar.sincos`: under vmap on XLA:CPU the frame-major
    # sum and jnp.sin/cos made a due search 2.4x slower (2.36 against 0.98 ms per 512 rows), for the same decisions.
    features = jnp.moveaxis(db.features, -1, 0)
    if db.warps_rate:
        rate = rates(db, speed)
        start = db.trajectory_start
        cost = jnp.sum(jnp.square(features[:start] - q[:start, None, None]), 0) + jnp.sum(
            jnp.square(_warped_trajectory(db, rate) - q[start:, None, None]), 0
        )
    else:
        rate = jnp.ones(db.features.shape[:2], jnp.float32)
        cost = jnp.sum(jnp.square(features - q[:, None, None]), 0)  # [C, T]
    length = cost.shape[1]
    distance = jnp.abs(jnp.arange(length) - frame)
    distance = jnp.where(db.library.cyclic[clip], jnp.minimum(distance, db.period[clip] - distance), distance)
    near = (jnp.arange(cost.shape[0])[:, None] == clip) & (distance <= db.exclude_window)
    stay = jnp.where(force, jnp.inf, cost[clip, frame] - db.config.continuing_bias)
    cost = jnp.where(db.candidate & ~near, cost, jnp.inf).ravel()
    best = jnp.argmin(cost)
    switched = cost[best] < stay
    new_clip, new_frame = jnp.where(switched, best // length, clip), jnp.where(switched, best % length, frame)
    return new_clip, new_frame, switched, rate[new_clip, new_frame]


# ---------------------------------------------------------------------------------------------
# Device side: inertialization.


def apply_offsets(db: MotionDatabase, qpos: jax.Array, qvel: jax.Array, offsets: PoseOffsets) -> tuple[jax.Array, jax.Array]:
    """A pose (qpos [nq], qvel [nv]) with inertialization offsets added."""
    rot = quat.mul(quat.exp(offsets.x[3:6]), qpos[3:7])
    angular = quat.rotate(qpos[3:7], qvel[3:6]) + offsets.v[3:6]  # MuJoCo's root angular velocity is local
    qpos = qpos.at[:3].add(offsets.x[:3]).at[3:7].set(rot).at[db.qpos_adr].add(offsets.x[6:])
    qvel = qvel.at[:3].add(offsets.v[:3]).at[3:6].set(quat.rotate(quat.conj(rot), angular)).at[db.dof_adr].add(offsets.v[6:])
    return qpos, qvel


def pose_difference(db: MotionDatabase, src: tuple[jax.Array, jax.Array], dst: tuple[jax.Array, jax.Array]) -> PoseOffsets:
    """The offsets that take pose `dst` to pose `src` (each (qpos, qvel)): apply_offsets(dst, d) == src."""
    (sq, sv), (dq, dv) = src, dst
    x = jnp.concatenate([sq[:3] - dq[:3], quat.log(quat.mul(sq[3:7], quat.conj(dq[3:7]))), sq[db.qpos_adr] - dq[db.qpos_adr]])
    angular = quat.rotate(sq[3:7], sv[3:6]) - quat.rotate(dq[3:7], dv[3:6])
    v = jnp.concatenate([sv[:3] - dv[:3], angular, sv[db.dof_adr] - dv[db.dof_adr]])
    return PoseOffsets(x, v)


# ---------------------------------------------------------------------------------------------
# Device side: the controller.


def _command_steps(db: MotionDatabase, key: jax.Array) -> jax.Array:
    lo, hi = (max(1, round(t / db.library.dt)) for t in db.config.command_interval)
    return jax.random.randint(key, (), lo, max(lo, hi) + 1)


def matching_start(db: MotionDatabase, playback: PlaybackState, key: jax.Array) -> MatchingState:
    """A state playing `playback`, no offsets, the desired trajectory and the command moving as
    the clip does there (so the first search keeps to it); `key` seeds the random joystick,
    whose first new command comes after a random interval."""
    key, key_timer = jax.random.split(key)
    here = character_frame(db, playback)
    rate = db.frame_velocity[playback.clip, playback.frame]
    velocity = planar.rotate(playback.offset[2], rate[:2])
    nv = db.library.qvel.shape[-1]
    state = MatchingState(
        playback=playback,
        offsets=PoseOffsets(jnp.zeros(nv, jnp.float32), jnp.zeros(nv, jnp.float32)),
        trajectory=Trajectory(velocity, jnp.zeros(2, jnp.float32), here[2], rate[2]),
        command=command(jnp.arctan2(velocity[1], velocity[0]), jnp.linalg.norm(velocity)),
        timer=_command_steps(db, key_timer),
        since_search=jnp.int32(db.search_every),
        key=key,
        phase=jnp.float32(0.0),
        rate=jnp.float32(1.0),
        turn=jnp.float32(0.0),
        pivot=here[:2],
        soles=jnp.zeros(db.soles.points.shape, jnp.float32),
        slip=jnp.zeros(2, jnp.float32),
    )
    return state._replace(soles=sole_points(db.soles, matching_pose(db, state)[0]))


def matching_reset(db: MotionDatabase, key: jax.Array) -> MatchingState:
    """A random clip at a random frame (as `playback_reset`), then `matching_start`."""
    key_playback, key = jax.random.split(key)
    return matching_start(db, playback_reset(db.library, key_playback), key)


def _same(a: Command, b: Command, tolerance: float) -> jax.Array:
    return (jnp.abs(planar.wrap(a.direction - b.direction)) <= tolerance) & (
        jnp.abs(a.speed - b.speed) <= tolerance
    ) & (a.local == b.local)


def _select(pick: jax.Array, a, b):
    return jax.tree.map(lambda x, y: jnp.where(pick, x, y), a, b)


def played_pose(db: MotionDatabase, state: MatchingState) -> tuple[jax.Array, jax.Array]:
    """The played pose (qpos [nq], qvel [nv]) before inertialization: `phase` of the way from
    the playing frame to the next, its velocities `rate` times the clip's, plus the orientation
    warp's turn about its pivot."""
    pb, lib = state.playback, db.library
    qpos, qvel = playback_pose(lib, pb)
    if db.warps_rate:  # a cyclic clip's frame after T - 2 is T - 1 (the first pose moved on by its cycle)
        q1, v1 = playback_pose(lib, pb._replace(frame=jnp.minimum(pb.frame + 1, lib.num_frames[pb.clip] - 1)))
        t = state.phase
        nlerp = qpos[3:7] + t * (jnp.where(jnp.dot(qpos[3:7], q1[3:7]) < 0.0, -q1[3:7], q1[3:7]) - qpos[3:7])
        root = jnp.where(t > 0.0, nlerp / jnp.linalg.norm(nlerp), qpos[3:7])
        qpos = (qpos + t * (q1 - qpos)).at[3:7].set(root)
        qvel = (qvel + t * (v1 - qvel)) * state.rate
    qvel = qvel.at[:2].add(state.slip)
    if db.config.turn_warp_rate > 0:
        spin = jnp.stack([0.0, 0.0, state.turn])
        arm = qpos[:2] - state.pivot
        qvel = qvel.at[:2].add(state.turn * jnp.stack([-arm[1], arm[0]])).at[3:6].add(quat.rotate(quat.conj(qpos[3:7]), spin))
    return qpos, qvel


def _advance(db: MotionDatabase, playback: PlaybackState, offsets: PoseOffsets) -> tuple[PlaybackState, PoseOffsets]:
    """One frame on. A loop wrap is a transition too: our mocap loops do not close exactly (up to
    0.9 rad on a hinge, 0.15 m on the root), so the seam between the last frame and the first is
    hidden by inertialization offsets the same way."""
    nxt = playback_step(db.library, playback)
    unwrapped = playback._replace(frame=jnp.minimum(playback.frame + 1, db.library.num_frames[playback.clip] - 1))
    wrapped = nxt.frame != unwrapped.frame
    seam = pose_difference(db, apply_offsets(db, *playback_pose(db.library, unwrapped), offsets), playback_pose(db.library, nxt))
    return nxt, _select(wrapped, seam, offsets)


def _turn_warp(db: MotionDatabase, state: MatchingState, goal_facing: jax.Array) -> MatchingState:
    """The orientation warp: turn the character toward `goal_facing` beyond the clip's own turn
    (bounded), about its stance feet, so a planted foot stays where it is."""
    cfg, pb = db.config, state.playback
    here = character_frame(db, pb)
    own = db.frame_velocity[pb.clip, pb.frame, 2] * state.rate
    turn = jnp.clip(cfg.turn_warp_gain * planar.wrap(goal_facing - here[2]) - own, -cfg.turn_warp_rate, cfg.turn_warp_rate)
    weight = db.planted[pb.clip, pb.frame].astype(jnp.float32)
    local = jnp.sum(weight[:, None] * db.feet_local[pb.clip, pb.frame], 0) / jnp.maximum(weight.sum(), 1.0)
    pivot = here[:2] + planar.rotate(here[2], local)
    delta = turn * db.library.dt
    about = jnp.concatenate([pivot - planar.rotate(delta, pivot), delta[None]])  # rotation by delta about the pivot
    x, v = state.offsets
    # World-frame offsets turn with the character: positions, velocities, rotation vectors.
    x = x.at[0:2].set(planar.rotate(delta, x[0:2])).at[3:5].set(planar.rotate(delta, x[3:5]))
    v = v.at[0:2].set(planar.rotate(delta, v[0:2])).at[3:5].set(planar.rotate(delta, v[3:5]))
    return state._replace(playback=pb._replace(offset=planar.compose(about, pb.offset)), offsets=PoseOffsets(x, v), turn=turn, pivot=pivot)


def _search_and_jump(db: MotionDatabase, state: MatchingState, here: jax.Array, at_end: jax.Array, speed: jax.Array) -> MatchingState:
    """A due search: `state` jumped to the best frame (re-rooted so its character frame lands
    on `here`, the current one, and the pose's jump handed to the inertialization offsets), or
    `state` itself when staying wins."""
    pb = state.playback
    clip, frame, switched, jump_rate = search(db, query(db, state), pb.clip, pb.frame, at_end, speed)
    dst = state._replace(
        playback=PlaybackState(clip=clip, frame=frame, offset=planar.compose(here, planar.inverse(db.frame[clip, frame]))),
        phase=jnp.float32(0.0),
        rate=jump_rate,
    )
    jumped = pose_difference(db, apply_offsets(db, *played_pose(db, state), state.offsets), played_pose(db, dst))
    return _select(switched, dst._replace(offsets=jumped), state)


def matching_step(db: MotionDatabase, state: MatchingState, cmd: Command | None = None) -> MatchingState:
    """One control step. `cmd`: the joystick now (scripted play); None: the random joystick
    (a new world-frame command at random intervals, `MatchingConfig.command_interval`, at a
    speed the database reaches, `MotionDatabase.speeds`)."""
    cfg, dt, pb = db.config, db.library.dt, state.playback
    key, timer = state.key, state.timer
    if cmd is None:
        key, key_command, key_timer = jax.random.split(key, 3)
        draw = timer <= 1
        cmd = _select(draw, random_command(key_command, db.speeds), state.command)
        timer = jnp.where(draw, _command_steps(db, key_timer), timer - 1)
        changed = draw
    else:
        cmd = Command(*(jnp.asarray(a, b.dtype) for a, b in zip(cmd, state.command)))
        changed = ~_same(cmd, state.command, cfg.command_tolerance)

    here = character_frame(db, pb)
    goal_velocity, goal_facing = goal(cmd, here[2], state.trajectory.facing)
    trajectory = trajectory_step(state.trajectory, goal_velocity, goal_facing, cfg.trajectory_halflife, dt)
    state = state._replace(command=cmd, trajectory=trajectory, timer=timer, key=key)

    at_end = ~db.candidate[pb.clip, pb.frame]
    due = (state.since_search + 1 >= db.search_every) | changed | at_end
    speed = jnp.linalg.norm(goal_velocity)
    state = where_due(due, functools.partial(_search_and_jump, db), (state, here, at_end, speed), state, cfg.batch_search_share)

    playback, offsets, rate, phase = state.playback, state.offsets, state.rate, state.phase
    if db.warps_rate:
        target = rates(db, speed, db.speed[playback.clip, playback.frame])
        rate = rate + (target - rate) * (1.0 - math.exp(-math.log(2.0) * dt / cfg.rate_halflife))
        phase = phase + rate
        steps = jnp.floor(phase)
        phase = phase - steps
    else:
        steps = jnp.float32(1.0)
    for k in range(math.ceil(cfg.rate_range[1])):  # frames to play this step: 0, 1 or 2 with rates up to 2
        moved = _advance(db, playback, offsets)
        playback, offsets = _select(k < steps, moved, (playback, offsets))

    x, v = decay(offsets.x, offsets.v, cfg.inertialization_halflife, dt)
    # The spring would also pull the root back onto the new clip's path (braking below the new
    # clip's speed, then catching up); instead the root keeps the distance and only its
    # velocity offset fades.
    root_x, root_v = fade(offsets.x[:2], offsets.v[:2], cfg.root_velocity_halflife, dt)
    # Frequent jumps between frames whose root velocities differ in direction (one long take,
    # a walk that curves) would pile the kept velocity offsets up: the CMU walk's reference
    # reached 4 m/s. The root never moves faster than the fastest frame plays.
    played = planar.rotate(playback.offset[2], db.frame_velocity[playback.clip, playback.frame, :2]) * rate
    moving = played + root_v
    root_v = moving * jnp.minimum(1.0, db.max_speed / jnp.maximum(jnp.linalg.norm(moving), 1e-9)) - played
    # The kept distance moves the clip itself (its root offset), so the character frame the
    # search, the orientation warp and the planted feet work in stays where the character is.
    x, v = x.at[:2].set(0.0), v.at[:2].set(root_v)
    state = state._replace(
        playback=playback._replace(offset=playback.offset.at[:2].add(root_x)),
        offsets=PoseOffsets(x, v),
        since_search=jnp.where(due, 0, state.since_search + 1).astype(jnp.int32),
        phase=phase,
        rate=rate,
    )
    if cfg.turn_warp_rate > 0:
        state = _turn_warp(db, state, goal_facing)
    return _plant_feet(db, state) if cfg.plant_feet else state


def _plant_feet(db: MotionDatabase, state: MatchingState) -> MatchingState:
    """Move the character back, rigidly, by how far the point each planted foot stands on slid
    along the floor this step (`feet.planted_slip`): inertialization offsets decaying, a kept
    root velocity offset and the warps would otherwise skate it (a seam's hinge offsets of up
    to 0.9 rad decaying over 0.2 s move a stance foot by centimetres)."""
    pb = state.playback
    after = sole_points(db.soles, matching_pose(db, state)[0])
    stands = db.planted[pb.clip, pb.frame] & (state.soles[..., 2].min(-1) < STANCE_HEIGHT)
    back = -planted_slip(state.soles, after, stands)
    return state._replace(
        playback=pb._replace(offset=pb.offset.at[:2].add(back)),
        soles=after.at[..., :2].add(back),
        slip=back / db.library.dt,
    )


def matching_translate(state: MatchingState, shift: jax.Array) -> MatchingState:
    """`state` moved rigidly along the floor by `shift` [2] (world, m): the clip's root offset,
    the orientation warp's pivot and the sole points (the offsets and the trajectory are
    relative: they stay)."""
    return state._replace(
        playback=translate_playback(state.playback, shift), pivot=state.pivot + shift, soles=state.soles.at[..., :2].add(shift)
    )


def matching_pose(db: MotionDatabase, state: MatchingState) -> tuple[jax.Array, jax.Array]:
    """The reference ragdoll's (qpos [nq], qvel [nv]): the played pose plus the offsets."""
    return apply_offsets(db, *played_pose(db, state), state.offsets)


def matching_desired_velocity(db: MotionDatabase, state: MatchingState) -> jax.Array:
    """[2] the joystick's goal velocity (world, m/s): what the user asks for, not the spring's lag."""
    heading = character_frame(db, state.playback)[2]
    return goal(state.command, heading, state.trajectory.facing)[0]


def matching_flags(db: MotionDatabase, state: MatchingState) -> jax.Array:
    """[NUM_FLAGS] zeros: locomotion has no discrete actions (jump, backflip) yet."""
    return jnp.zeros(NUM_FLAGS, jnp.float32)


INPUTS = ("direction", "speed")
"""The joystick input vector of motion matching: direction (rad, world, counter-clockwise from
+x) and speed (m/s)."""


def make_motion_matching(
    library: ClipLibrary, ragdoll: Ragdoll, config: MatchingConfig = MatchingConfig()
) -> KinematicController:
    """Motion matching as a `KinematicController` (its state a `MatchingState`; `done` is always
    False: a search leaves a clip before it ends). `step(state)` follows the random joystick,
    `step(state, inputs)` the joystick `inputs` = [direction, speed] (`INPUTS`).
    `functools.partial(make_motion_matching, ragdoll=ragdoll)` fits `DReConEnv(controller=...)`."""
    db = build_database(library, ragdoll, config)

    def step(state, inputs=None):
        cmd = None if inputs is None else command(inputs[0], inputs[1])
        return matching_step(db, state, cmd)

    return KinematicController(
        reset=lambda key: matching_reset(db, key),
        start=lambda playback, key: matching_start(db, playback, key),
        step=step,
        pose=lambda state: matching_pose(db, state),
        done=lambda state: jnp.bool_(False),
        desired_velocity=lambda state: matching_desired_velocity(db, state),
        flags=lambda state: matching_flags(db, state),
        inputs=INPUTS,
        playing=lambda state: state.playback,
        translate=matching_translate,
    )

"""Clip playback, the simplest kinematic controller: the reference character's pose per control step.

Host side, once: `make_clip_library` resamples every clip at the control rate and maps each
frame to ragdoll qpos / qvel (`physanim_jax.ragdoll.mapping`), padded into one array.
Device side, pure JAX (vmappable, jittable): `playback_reset`, `playback_step`,
`playback_pose`, `playback_done` over an explicit `PlaybackState`.

Looping: a cyclic clip's last frame is its first frame's pose, so it plays frames 0..T-2 and
then continues at frame 0 with its root moved by the clip's per-cycle displacement and turn
(an SE(2) element), so the character keeps walking forward instead of jumping back.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from physanim_jax.geometry import planar, quat
from physanim_jax.ragdoll.builder import Ragdoll
from physanim_jax.ragdoll.mapping import motion_to_qpos
from physanim_jax.rig.skeleton import Motion, resample


class ClipLibrary(struct.PyTreeNode):
    """Every clip sampled at the control rate, as ragdoll coordinates.

    Attributes:
      qpos: [C, T, nq] per clip and frame (clips shorter than T repeat their last frame).
      qvel: [C, T, nv] finite differences of qpos (MuJoCo's convention: the root's linear
        velocity in world, its angular velocity in the root's frame).
      num_frames: [C] frames of each clip.
      cyclic: [C] whether each clip loops.
      cycle: [C, 3] (dx, dy, dyaw) per cycle of a cyclic clip: the SE(2) element carrying its
        first root pose onto its last (world frame, as offsets are applied).
      dt: seconds between frames (the control step).
    """

    qpos: jax.Array
    qvel: jax.Array
    num_frames: jax.Array
    cyclic: jax.Array
    cycle: jax.Array
    dt: float = struct.field(pytree_node=False)


class PlaybackState(NamedTuple):
    """Where the reference character is: clip, frame, and the SE(2) offset (x, y, yaw) of its root."""

    clip: jax.Array
    frame: jax.Array
    offset: jax.Array


def _cycle(qpos: np.ndarray) -> np.ndarray:
    """The SE(2) element (x, y, yaw) that carries the first root pose onto the last, as
    `playback_pose` applies an offset (about the world origin): turn by the heading change,
    then move by what remains, so a loop continues exactly where the clip ended."""
    dyaw = planar.wrap(quat.yaw(qpos[-1, 3:7]) - quat.yaw(qpos[0, 3:7]))
    c, s = np.cos(dyaw), np.sin(dyaw)
    p0, p1 = qpos[0, :2], qpos[-1, :2]
    return np.array([p1[0] - (c * p0[0] - s * p0[1]), p1[1] - (s * p0[0] + c * p0[1]), dyaw])


GROUND_PERCENTILE = 25.0
"""The sole height a grounded clip puts at z = 0: this percentile of the per-frame lowest sole
point, i.e. the stance frames (walks always have a foot down; runs about a third of the time)."""


def sole_heights(ragdoll: Ragdoll, qpos: np.ndarray) -> np.ndarray:
    """[T] the lowest point of any foot collider per frame (world z, m), host side."""
    model = ragdoll.model
    data = mujoco.MjData(model)
    feet = [b for b, part in enumerate(ragdoll.topology.part) if part == "foot"] or list(range(ragdoll.num_bodies))
    out = np.empty(len(qpos))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[t] = min(ragdoll.colliders[b].lowest_z(data.xpos[ragdoll.body_ids[b]], data.xquat[ragdoll.body_ids[b]]) for b in feet)
    return out


def ground_offset(ragdoll: Ragdoll, qpos: np.ndarray) -> float:
    """The root height change (m) that puts a clip's stance soles on the floor (see
    `GROUND_PERCENTILE`): mocap floors rarely sit at the ragdoll's z = 0, and a reference
    floating above or sunk into the floor cannot be tracked by a body that stands on it."""
    return -float(np.percentile(sole_heights(ragdoll, qpos), GROUND_PERCENTILE))


def make_clip_library(ragdoll: Ragdoll, motions: Sequence[Motion], dt: float, ground: bool = False) -> ClipLibrary:
    """Resample `motions` at 1/dt and convert them to ragdoll qpos/qvel (host side, NumPy);
    `ground`: move each clip's root by its `ground_offset`."""
    if not motions:
        raise ValueError("clip playback needs at least one motion")
    model = ragdoll.model
    qposes, qvels = [], []
    for m in motions:
        q = motion_to_qpos(ragdoll, resample(m, 1.0 / dt))
        if len(q) < 2:
            raise ValueError(f"{m.source}: clip {m.name!r} is shorter than two control steps ({dt} s)")
        if ground:
            q[:, 2] += ground_offset(ragdoll, q)
        v = np.zeros((len(q), model.nv))
        for t in range(len(q) - 1):
            mujoco.mj_differentiatePos(model, v[t], dt, q[t], q[t + 1])
        v[-1] = v[0] if m.cyclic else v[-2]
        qposes.append(q)
        qvels.append(v)
    length = max(len(q) for q in qposes)

    def pad(a):
        return np.concatenate([a, np.repeat(a[-1:], length - len(a), axis=0)])

    return ClipLibrary(
        qpos=jnp.asarray(np.stack([pad(q) for q in qposes]), jnp.float32),
        qvel=jnp.asarray(np.stack([pad(v) for v in qvels]), jnp.float32),
        num_frames=jnp.asarray([len(q) for q in qposes], jnp.int32),
        cyclic=jnp.asarray([m.cyclic for m in motions]),
        cycle=jnp.asarray(np.stack([_cycle(q) if m.cyclic else np.zeros(3) for q, m in zip(qposes, motions)]), jnp.float32),
        dt=float(dt),
    )


def _last_start(library: ClipLibrary, clip: jax.Array) -> jax.Array:
    """The last frame a reset may start on: one before the end (cyclic: before the repeat)."""
    return library.num_frames[clip] - 2


def playback_reset(library: ClipLibrary, key: jax.Array) -> PlaybackState:
    """A random clip at a random frame (reference state initialisation), no root offset."""
    key_clip, key_frame = jax.random.split(key)
    clip = jax.random.randint(key_clip, (), 0, library.num_frames.shape[0])
    frame = jax.random.randint(key_frame, (), 0, _last_start(library, clip) + 1)
    return PlaybackState(clip=clip, frame=frame, offset=jnp.zeros(3, jnp.float32))


def translate_playback(state: PlaybackState, shift: jax.Array) -> PlaybackState:
    """`state` with its root moved along the floor by `shift` [2] (world, m)."""
    return state._replace(offset=state.offset.at[:2].add(shift))


def playback_step(library: ClipLibrary, state: PlaybackState) -> PlaybackState:
    """One control step on: cyclic clips wrap with their root carried forward, others hold their last frame."""
    nxt = state.frame + 1
    wrap = library.cyclic[state.clip] & (nxt >= library.num_frames[state.clip] - 1)
    frame = jnp.where(wrap, 0, jnp.minimum(nxt, library.num_frames[state.clip] - 1))
    offset = jnp.where(wrap, planar.compose(state.offset, library.cycle[state.clip]), state.offset)
    return PlaybackState(clip=state.clip, frame=frame, offset=offset)


def playback_done(library: ClipLibrary, state: PlaybackState) -> jax.Array:
    """Whether a non-cyclic clip has reached its last frame."""
    return ~library.cyclic[state.clip] & (state.frame >= library.num_frames[state.clip] - 1)


def playback_pose(library: ClipLibrary, state: PlaybackState) -> tuple[jax.Array, jax.Array]:
    """The reference ragdoll's (qpos [nq], qvel [nv]) with the root offset applied."""
    qpos = library.qpos[state.clip, state.frame]
    qvel = library.qvel[state.clip, state.frame]
    c, s, yaw = jnp.cos(state.offset[2]), jnp.sin(state.offset[2]), state.offset[2]
    rot = jnp.array([[c, -s], [s, c]])
    root_xy = rot @ qpos[:2] + state.offset[:2]
    turn = jnp.array([jnp.cos(0.5 * yaw), 0.0, 0.0, jnp.sin(0.5 * yaw)])
    root_quat = quat.mul(turn, qpos[3:7])
    qpos = qpos.at[:2].set(root_xy).at[3:7].set(root_quat)
    qvel = qvel.at[:2].set(rot @ qvel[:2])  # the angular part is in the root frame: unchanged
    return qpos, qvel


NUM_FLAGS = 2
"""Width of a controller's flags (`KinematicController.flags`): two buttons (e.g. jump,
backflip), as the paper's observation has them."""


class KinematicController(NamedTuple):
    """The reference character's controller as pure JAX functions over its own state `S`.

    Every controller (clip playback, a state machine, motion matching) plays frames of a
    `ClipLibrary`; it says what the character should do through a desired horizontal velocity
    and two flags (e.g. jump, backflip), which the policy observes.
      reset(key) -> S: a random start (training); start(playback, key) -> S: a start at a clip
      frame (`PlaybackState`; evaluation and play), `key` seeding any randomness of its own;
      step(S, inputs=None) -> S: one control step under `inputs` [I] (a joystick, one value per
      name of `inputs`), or its own random input when None (training);
      pose(S) -> (qpos, qvel); done(S) -> bool (the clip ended); desired_velocity(S) -> [2]
      world; flags(S) -> [NUM_FLAGS].
    inputs: the names of the input vector (host side; empty: the controller takes none).
    clip_frame: S -> PlaybackState when the pose is exactly that clip frame (clip playback), so
      the reference ragdoll's features are a table lookup; None (blends, inertialization): the
      env runs the reference pose's kinematics each step.
    playing: S -> PlaybackState, the clip and frame playing (a blend's destination), for reports
      of what a controller plays (`kinematic.steering`); every controller here has one.
    translate: (S, shift [2]) -> S, the character moved rigidly along the floor (world, m), every
      position it holds with it, so it plays on from there: the env's leash
      (`EnvConfig.reference_leash`) for the steered controllers; None: the path is the clip's own,
      tracked as it is (clip playback).
    """

    reset: Callable[[jax.Array], Any]
    start: Callable[[PlaybackState, jax.Array], Any]
    step: Callable[..., Any]
    pose: Callable[[Any], tuple[jax.Array, jax.Array]]
    done: Callable[[Any], jax.Array]
    desired_velocity: Callable[[Any], jax.Array]
    flags: Callable[[Any], jax.Array]
    inputs: tuple[str, ...] = ()
    clip_frame: Callable[[Any], PlaybackState] | None = None
    playing: Callable[[Any], PlaybackState] | None = None
    translate: Callable[[Any, jax.Array], Any] | None = None


def make_clip_playback(library: ClipLibrary) -> KinematicController:
    """Clip playback as a `KinematicController` (its state a `PlaybackState`; no inputs): its
    desired velocity is the clip's own root velocity, its flags are zero."""
    return KinematicController(
        reset=lambda key: playback_reset(library, key),
        start=lambda playback, key: playback,
        step=lambda state, inputs=None: playback_step(library, state),
        pose=lambda state: playback_pose(library, state),
        done=lambda state: playback_done(library, state),
        desired_velocity=lambda state: playback_pose(library, state)[1][:2],
        flags=lambda state: jnp.zeros(NUM_FLAGS, jnp.float32),
        clip_frame=lambda state: state,
        playing=lambda state: state,
    )


PLAYBACK_RULES = {
    "frame": "the reference pose at (clip, frame, offset): qpos = clips[clip].qpos[frame], qvel = clips[clip].qvel[frame],"
    " then the root moved by the SE(2) offset (x, y, yaw): qpos[0:2] = Rz(yaw) qpos[0:2] + (x, y),"
    " qpos[3:7] = (cos(yaw / 2), 0, 0, sin(yaw / 2)) * qpos[3:7] (quaternion product), qvel[0:2] = Rz(yaw) qvel[0:2]"
    " (the root's angular velocity qvel[3:6] is in its own frame: unchanged)",
    "step": "frame + 1; a cyclic clip whose next frame is num_frames - 1 (its last frame repeats its first) goes to"
    " frame 0 with offset = offset * cycle (SE(2) product: (x + cos(yaw) dx - sin(yaw) dy, y + sin(yaw) dx + cos(yaw) dy,"
    " yaw + dyaw)); a non-cyclic clip holds its last frame",
    "start": "any frame 0 .. num_frames - 2, offset (0, 0, 0)",
}
"""Clip playback (`playback_pose`, `playback_step`, `playback_reset`) in words: the sidecar's
reference.playback, for an engine to re-implement."""

FROM_ANIMATION = {
    "resample": "each clip is sampled at 1 / reference.dt from its first frame over its span: translations linearly"
    " interpolated, rotations by slerp",
    "root": "qpos[0:3] = the root joint's world position, qpos[3:7] = its world rotation (w, x, y, z)",
    "hinge_angles": "per body b with hinges: H = conj(quat_in_parent) * (the rig's local rotations of"
    " ragdoll.bodies[b].rig_joints multiplied in order); with A the 3x3 matrix whose rows are b's three axes"
    " (swing1, swing2, twist; action.layout[].axis_in_body_frame, and for a body with fewer hinges the"
    " ragdoll's other axes of that body, ragdoll.bodies[b].axes), M = A R(H) A^T = Rx(a0) Ry(a1) Rz(a2) and"
    " a1 = asin(M[0][2]), a0 = atan2(-M[1][2], M[2][2]), a2 = atan2(-M[0][1], M[0][0]); each hinge takes its axis's"
    " angle, wrapped into the 2 pi window centred on (lower + upper) / 2",
    "grounding": "when reference.grounded, each clip's root z moves by minus the 25th percentile over its frames of"
    " the lowest point of any foot collider (the stance frames' soles land on z = 0)",
    "qvel": "a forward difference at the control rate: qvel[t] = mj_differentiatePos(q[t], q[t + 1], reference.dt)"
    " (root linear velocity in world, angular in the root frame, hinge rates); the last frame's is the first"
    " frame's for a cyclic clip, the one before for the others",
}
"""How `make_clip_library` makes the reference's frames from an animation, in words: the
sidecar's reference.from_animation, for an engine that drives the reference from its own
animation system."""

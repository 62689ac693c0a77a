"""Play a trained policy in one environment and map the result back onto the original rig.

The fourth skeleton: the simulated ragdoll's qpos, frame by frame, becomes local joint rotations
of the source rig (`ragdoll.mapping.qpos_to_motion`). Axes the ragdoll does not have (dropped by
the DoF threshold) are at their rest angle, merged helper joints and pruned joints (fingers...)
at their rest rotation, and every non-root joint at its rest offset: the written animation is
the simulation, never a blend with the source clip.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from physanim_jax.env.drecon import DReConEnv
from physanim_jax.kinematic.clips import PlaybackState
from physanim_jax.kinematic.joystick import JoystickScript, load_joystick
from physanim_jax.ragdoll.builder import Ragdoll
from physanim_jax.ragdoll.mapping import qpos_to_motion
from physanim_jax.rig.loaders import check_same_rig, load
from physanim_jax.rig.skeleton import Motion, Rig, motion_fk
from physanim_jax.train.networks import make_policy
from physanim_jax.train.policy import LoadedPolicy
from physanim_jax.train.unroll import unroll


class PlayResult(NamedTuple):
    """simulated: the target animation rig's clip; reference: the reference ragdoll's clip (what
    the policy tracked), both on the original rig at the control rate; tracking_error [T]: mean
    distance (m) between their mapped joints' world positions per frame; failed_at: the first
    frame at which the episode would have ended in a failure (head too far), or None;
    ragdoll and simulated_qpos / reference_qpos [T, nq]: the same frames as ragdoll coordinates
    (what `render` draws)."""

    rig: Rig
    simulated: Motion
    reference: Motion
    tracking_error: np.ndarray
    failed_at: int | None
    ragdoll: Ragdoll
    simulated_qpos: np.ndarray
    reference_qpos: np.ndarray


CYCLIC_SECONDS = 10.0
"""Default span of a cyclic clip in `play`, `render` and `view` (one loop of the DeepMimic walk lasts 1.3 s)."""

def default_duration(motion, duration: float | None, scripted: bool) -> float | None:
    """The span to play: `duration` if given; a cyclic clip's `CYCLIC_SECONDS` (several loops,
    not one) unless a joystick script sets the span; else None (to the clip's end)."""
    if duration is None and not scripted and motion.cyclic:
        return CYCLIC_SECONDS
    return duration


def load_motions_for(policy: LoadedPolicy, paths: Sequence[str | os.PathLike]) -> list[Motion]:
    """Clips of the checkpoint's rig read from `paths` (RigImportError if another rig's)."""
    rig = policy.ragdoll.rig
    motions = []
    for p in paths:
        if rig.source_format == "deepmimic":  # a DeepMimic clip is read through its character file
            other, clips = load(rig.source_info["character_path"], [p])
        else:
            other, clips = load(p, scale=rig.source_info.get("scale"))
        check_same_rig(rig, other, str(p))
        motions.extend(clips)
    return motions


def play(
    policy: LoadedPolicy,
    motions: Sequence[Motion] | None = None,
    clip: int = 0,
    start_frame: int = 0,
    duration: float | None = None,
    joystick: JoystickScript | str | os.PathLike | None = None,
) -> PlayResult:
    """Run the deterministic policy from `clip`'s frame `start_frame` (of `motions`, default the
    checkpoint's own clips) for `duration` seconds (default: to the joystick script's end, or
    the clip's end). `joystick`: the kinematic controller's input over time (a `JoystickScript`
    or its file, `load_joystick`); None: its own random input, from a fixed key. No auto-reset:
    after a failure the simulation simply continues (the fall is part of the result)."""
    ragdoll = policy.ragdoll
    motions = list(motions) if motions else policy.motions
    env = policy.make_env(motions)
    if not 0 <= clip < len(motions):
        raise ValueError(f"clip {clip} does not exist: there are {len(motions)} clips")
    frames = int(env.library.num_frames[clip])
    if not 0 <= start_frame < frames:
        raise ValueError(f"start frame {start_frame} is outside clip {clip}'s {frames} control frames")
    dt = env.control_dt
    if joystick is not None and not isinstance(joystick, JoystickScript):
        joystick = load_joystick(joystick, env.controller.inputs)
    if duration is None and joystick is not None:
        duration = joystick.duration
    steps = frames - 1 - start_frame if duration is None else int(round(duration / dt))
    if steps < 1:
        raise ValueError(f"nothing to play: {steps} control steps")
    if joystick is not None and joystick.names != env.controller.inputs:
        raise ValueError(f"the joystick script's inputs {list(joystick.names)} are not the controller's {list(env.controller.inputs)}")
    inputs = None if joystick is None else jnp.asarray(joystick.inputs(steps, dt))
    start = PlaybackState(clip=jnp.int32(clip), frame=jnp.int32(start_frame), offset=jnp.zeros(3, jnp.float32))
    episode = make_episode(env, policy.networks, steps)
    sim_q, ref_q, failed = jax.device_get(episode(policy.params, policy.normalizer, start, jax.random.key(0), inputs))
    return play_result(ragdoll, sim_q, ref_q, failed, 1.0 / dt, motions[clip].name)


def make_episode(env: DReConEnv, networks, steps: int):
    """`episode(params, normalizer, start, key, inputs) -> (simulated qpos [steps + 1, nq],
    reference qpos [steps + 1, nq], failed [steps + 1])`: the deterministic policy from the clip
    frame `start` (`PlaybackState`) for `steps` control steps, no auto-reset; `inputs` [steps, I]
    the controller's input per step, or None (its random input, from `key`). Jitted: a
    training run calls it with new parameters without recompiling."""

    def episode(params, normalizer, start, key, inputs):
        act = make_policy(networks, params, normalizer, deterministic=True)
        state = env.reset_from(start, key)
        # An explicit zero push: playback never applies training's perturbations.
        step = lambda state, action, command: env.step(state, action, jnp.zeros(3, jnp.float32), command)
        record = lambda totals, s: (totals, (env.physics.qpos(s.next.physics), env.controller.pose(s.next.reference)[0], s.next.terminated))
        first = (env.physics.qpos(state.physics), env.controller.pose(state.reference)[0], jnp.zeros((), jnp.float32))
        rest = unroll(step, lambda obs, _: (act(obs, None), None), state, (None, inputs), steps, record)[2]
        return tuple(jnp.concatenate([a[None], b]) for a, b in zip(first, rest))

    return jax.jit(episode)


def play_result(ragdoll: Ragdoll, sim_q: np.ndarray, ref_q: np.ndarray, failed: np.ndarray, fps: float, name: str) -> PlayResult:
    """A `PlayResult` from an episode's qpos [T, nq] (simulated, reference) and failure flags [T]."""
    sim_q, ref_q = np.asarray(sim_q, np.float64), np.asarray(ref_q, np.float64)
    simulated = qpos_to_motion(ragdoll, sim_q, fps, name=f"{name}_simulated")
    reference = qpos_to_motion(ragdoll, ref_q, fps, name=f"{name}_reference")
    mapped = ragdoll.joint_body >= 0
    sim_pos, _ = motion_fk(ragdoll.rig, simulated)
    ref_pos, _ = motion_fk(ragdoll.rig, reference)
    error = np.linalg.norm(sim_pos[:, mapped] - ref_pos[:, mapped], axis=-1).mean(axis=-1)
    fails = np.nonzero(np.asarray(failed) > 0)[0]
    failed_at = int(fails[0]) if len(fails) else None
    return PlayResult(ragdoll.rig, simulated, reference, error, failed_at, ragdoll, sim_q, ref_q)

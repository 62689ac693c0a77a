"""DReCon observations, and their layout as data (the export writes it beside the policy).

N_obs = N_dof + 15 + 12 * N_observed, in this order:
  kinematic COM velocity (3), simulated COM velocity (3), their difference (3), desired
  horizontal velocity (2), two controller flags (2), horizontal velocity difference (2);
  per observed body: simulated position (3) and velocity (3), reference minus simulated
  position (3) and velocity (3); the previous smoothed actions (N_dof).
Each character's quantities are in its own character frame (origin at its centre of mass,
axes rotated by its heading only).

"drecon_pose" appends the simulated ragdoll's own pose, which DReCon's six bodies leave the
policy to infer: the world up axis in the root's frame (3), the root height (1), the root's
angular velocity (3, character frame), hinge angles and velocities (N_dof each), reference
minus simulated hinge angles (N_dof), and where the reference is: its centre of mass in the
simulated character's frame (3) and the heading difference as (sin, cos) (2); so
N_obs = 4 N_dof + 27 + 12 N_observed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp

from physanim_jax.env.features import BodyTables, Features, to_character_frame

STATS = (
    ("kinematic_com_velocity", 3),
    ("simulated_com_velocity", 3),
    ("com_velocity_difference", 3),
    ("desired_horizontal_velocity", 2),
    ("controller_flags", 2),
    ("horizontal_velocity_difference", 2),
)
BODY_QUANTITIES = (
    ("position", 3, "simulated"),
    ("velocity", 3, "simulated"),
    ("position_difference", 3, "reference_minus_simulated"),
    ("velocity_difference", 3, "reference_minus_simulated"),
)


POSE_TERMS = (
    # name, size (None: one per hinge), source, frame
    ("simulated_root_up", 3, "simulated", "root"),
    ("simulated_root_height", 1, "simulated", "world"),
    ("simulated_root_angular_velocity", 3, "simulated", "character"),
    ("simulated_hinge_angles", None, "simulated", "joint"),
    ("simulated_hinge_velocities", None, "simulated", "joint"),
    ("hinge_angle_difference", None, "reference_minus_simulated", "joint"),
    ("reference_com_offset", 3, "reference_minus_simulated", "simulated_character"),
    ("heading_difference", 2, "reference_minus_simulated", "sin_cos"),
)


def drecon_layout(body_names: Sequence[str], num_actions: int) -> list[dict]:
    """The observation vector as a list of named slices: name, start, size, body, frame."""
    rows, start = [], 0
    for name, size in STATS:
        rows.append({"name": name, "start": start, "size": size, "body": None, "frame": "character"})
        start += size
    for body in body_names:
        for name, size, source in BODY_QUANTITIES:
            rows.append({"name": f"{body}/{name}", "start": start, "size": size, "body": body, "quantity": name, "source": source, "frame": "character"})
            start += size
    rows.append({"name": "previous_smoothed_actions", "start": start, "size": num_actions, "body": None, "frame": "action"})
    return rows


def drecon_observation(tables: BodyTables, sim: Features, ref: Features, desired_velocity: jax.Array, flags: jax.Array, prev_action: jax.Array) -> jax.Array:
    """The DReCon observation [N_obs] (see the module doc). `desired_velocity` is horizontal, world."""
    v_ref = to_character_frame(ref, ref.com_vel, positions=False)
    v_sim = to_character_frame(sim, sim.com_vel, positions=False)
    desired = to_character_frame(ref, jnp.concatenate([desired_velocity, jnp.zeros(1)]), positions=False)[:2]
    obs_ids = tables.observed
    p_sim = to_character_frame(sim, sim.body_pos[obs_ids], positions=True)
    u_sim = to_character_frame(sim, sim.body_vel[obs_ids], positions=False)
    p_ref = to_character_frame(ref, ref.body_pos[obs_ids], positions=True)
    u_ref = to_character_frame(ref, ref.body_vel[obs_ids], positions=False)
    per_body = jnp.concatenate([p_sim, u_sim, p_ref - p_sim, u_ref - u_sim], axis=-1).reshape(-1)
    return jnp.concatenate([v_ref, v_sim, v_ref - v_sim, desired, flags, desired - v_sim[:2], per_body, prev_action])


def pose_layout(body_names: Sequence[str], num_actions: int) -> list[dict]:
    """`drecon_layout` followed by `POSE_TERMS`."""
    rows = drecon_layout(body_names, num_actions)
    start = rows[-1]["start"] + rows[-1]["size"]
    for name, size, source, frame in POSE_TERMS:
        size = num_actions if size is None else size
        rows.append({"name": name, "start": start, "size": size, "body": None, "source": source, "frame": frame})
        start += size
    return rows


def pose_observation(tables: BodyTables, sim: Features, ref: Features, desired_velocity: jax.Array, flags: jax.Array, prev_action: jax.Array) -> jax.Array:
    """`drecon_observation` followed by the simulated pose (`POSE_TERMS`, in that order)."""
    root_rot = sim.local_rot[0]  # the root's world rotation
    extra = [
        root_rot[2],  # world z in the root's frame: R^T e_z
        sim.body_pos[0, 2:3],
        to_character_frame(sim, sim.root_ang_vel, positions=False),
        sim.hinge_pos,
        sim.hinge_vel,
        ref.hinge_pos - sim.hinge_pos,
        # DReCon's differences compare each character in its own frame, which hides how far the
        # reference has walked away; these two say it, so the policy can close the gap.
        to_character_frame(sim, ref.com, positions=True),
        jnp.stack([jnp.sin(ref.heading - sim.heading), jnp.cos(ref.heading - sim.heading)]),
    ]
    return jnp.concatenate([drecon_observation(tables, sim, ref, desired_velocity, flags, prev_action), *extra])


class Observation(NamedTuple):
    """An observation: `observe(tables, sim, ref, desired_velocity, flags, prev_action) -> [N_obs]`
    and `layout(observed body names, N_act) -> rows` describing the same vector."""

    observe: Callable[..., jax.Array]
    layout: Callable[[Sequence[str], int], list[dict]]


OBSERVATIONS = {"drecon": Observation(drecon_observation, drecon_layout), "drecon_pose": Observation(pose_observation, pose_layout)}

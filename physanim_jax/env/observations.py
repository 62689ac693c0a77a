"""DReCon observations, and their layout as data (the export writes it beside the policy).

N_obs = N_dof + 15 + 12 * N_observed, in this order:
  kinematic COM velocity (3), simulated COM velocity (3), their difference (3), desired
  horizontal velocity (2), two controller flags (2), horizontal velocity difference (2);
  per observed body: simulated position (3) and velocity (3), reference minus simulated
  position (3) and velocity (3); the previous smoothed actions (N_dof).
Each character's quantities are in its own character frame (origin at its centre of mass,
axes rotated by its heading only).
"""

from __future__ import annotations

from collections.abc import Sequence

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


def observation_layout(body_names: Sequence[str], num_actions: int) -> list[dict]:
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


OBSERVATIONS = {"drecon": drecon_observation}

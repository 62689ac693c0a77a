"""Rewards as named, unscaled terms plus their combination; chosen by `EnvConfig.reward`."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from physanim_jax.env.config import RewardConfig
from physanim_jax.env.features import Features, to_character_frame


def rotation_angle(rel: jax.Array) -> jax.Array:
    """Angle (radians) of rotation matrices [..., 3, 3]."""
    cos = 0.5 * (jnp.trace(rel, axis1=-2, axis2=-1) - 1.0)
    return jnp.arccos(jnp.clip(cos, -1.0, 1.0))


def head_distance(sim: Features, ref: Features, head: jax.Array) -> jax.Array:
    """World distance (m) between the simulated and reference heads."""
    return jnp.linalg.norm(sim.body_pos[head] - ref.body_pos[head])


def drecon_reward(sim: Features, ref: Features, head: jax.Array, config: RewardConfig) -> tuple[jax.Array, dict]:
    """DReCon: r = E_fall * (r_pos + r_vel + r_local + r_com + w r_drift), each term in [0, 1];
    max 4 + w.

    Positions and velocities of the six points per collider are compared in each character's
    own frame; local rotations per non-root body; r_drift and E_fall in the world (horizontal COM
    distance, head distance).
    """
    n_c = sim.points.shape[0]
    p_sim = to_character_frame(sim, sim.points, positions=True)
    p_ref = to_character_frame(ref, ref.points, positions=True)
    v_sim = to_character_frame(sim, sim.point_vel, positions=False)
    v_ref = to_character_frame(ref, ref.point_vel, positions=False)
    r_pos = jnp.exp(-config.pos_scale / n_c * jnp.sum((p_ref - p_sim) ** 2))
    r_vel = jnp.exp(-config.vel_scale / n_c * jnp.sum((v_ref - v_sim) ** 2))
    angles = rotation_angle(jnp.swapaxes(ref.local_rot[1:], -1, -2) @ sim.local_rot[1:])
    r_local = jnp.exp(-config.local_scale / (n_c - 1) * jnp.sum(angles**2))
    dv = to_character_frame(ref, ref.com_vel, positions=False) - to_character_frame(sim, sim.com_vel, positions=False)
    r_com = jnp.exp(-config.com_scale * jnp.sum(dv**2))
    r_drift = jnp.exp(-config.drift_scale * jnp.sum((ref.com[:2] - sim.com[:2]) ** 2))
    fall = jnp.clip(config.fall_offset - config.fall_slope * head_distance(sim, ref, head) ** 2, 0.0, 1.0)
    terms = {"pos": r_pos, "vel": r_vel, "local": r_local, "com": r_com, "drift": r_drift, "fall_factor": fall}
    return fall * (r_pos + r_vel + r_local + r_com + config.drift_weight * r_drift), terms


REWARDS = {"drecon": drecon_reward}

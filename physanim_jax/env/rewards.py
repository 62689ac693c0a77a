"""Rewards as named, unscaled terms plus their combination; chosen by `EnvConfig.reward`."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from physanim_jax.checks import FINITE, NON_NEGATIVE, check_fields
from physanim_jax.env.features import Features, to_character_frame
from physanim_jax.geometry import planar

REWARD_RANGES = {
    **dict.fromkeys(("pos_scale", "vel_scale", "local_scale", "com_scale", "drift_scale", "drift_weight", "heading_scale", "heading_weight"), NON_NEGATIVE),
    **dict.fromkeys(("fall_offset", "fall_slope"), FINITE),
}
"""The numbers each `RewardConfig` field takes (`checks.check_fields`)."""


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """DReCon's reward constants: r = E_fall * (r_pos + r_vel + r_local + r_com + w r_drift + w_h r_heading)."""

    pos_scale: float = 7.37
    """r_pos = exp(-pos_scale / N_c * sum of squared point distances), N_c colliders, 6 points each."""
    vel_scale: float = 1.0 / 6.0
    """r_vel = exp(-vel_scale / N_c * sum of squared point-velocity differences) (1 / (6 N_c))."""
    local_scale: float = 6.5
    """r_local = exp(-local_scale / N_j * sum of squared local rotation angles), N_j non-root joints."""
    com_scale: float = 1.0
    """r_com = exp(-com_scale * |COM velocity difference|^2)."""
    drift_scale: float = 20.0
    """r_drift = exp(-drift_scale * |horizontal world COM distance|^2): 0.93 at 6 cm, 0.17 at 30 cm."""
    drift_weight: float = 1.0
    """w: DReCon's four terms compare each character in its own frame, so nothing rewards staying
    where the reference is, and without it the world error is mostly drift (the README's
    tracking results). 0 gives the paper's reward."""
    heading_scale: float = 4.0
    """r_heading = exp(-heading_scale * d^2), d the heading difference (rad): 0.88 at 10 degrees,
    0.33 at 30."""
    heading_weight: float = 1.0
    """w_h: the rotational twin of the drift term. The character-frame terms cannot see which way
    the character faces, and the leash caps the drift a wrong heading causes: a steered policy
    trained without it walked 66 degrees off the reference's heading on average, at the right
    speed, dragging the leashed reference along. 0 gives the paper's reward."""
    fall_offset: float = 1.3
    """E_fall = clamp(fall_offset - fall_slope * d_head^2, 0, 1)."""
    fall_slope: float = 1.4
    """See `fall_offset`."""

    def __post_init__(self):
        check_fields(self, "env.reward_config", REWARD_RANGES)


def rotation_angle(rel: jax.Array) -> jax.Array:
    """Angle (radians) of rotation matrices [..., 3, 3]."""
    cos = 0.5 * (jnp.trace(rel, axis1=-2, axis2=-1) - 1.0)
    return jnp.arccos(jnp.clip(cos, -1.0, 1.0))


def head_distance(sim: Features, ref: Features, head: jax.Array) -> jax.Array:
    """World distance (m) between the simulated and reference heads."""
    return jnp.linalg.norm(sim.body_pos[head] - ref.body_pos[head])


def drecon_reward(sim: Features, ref: Features, head: jax.Array, config: RewardConfig) -> tuple[jax.Array, dict]:
    """DReCon: r = E_fall * (r_pos + r_vel + r_local + r_com + w r_drift + w_h r_heading), each
    term in [0, 1]; max 4 + w + w_h.

    Positions and velocities of the six points per collider are compared in each character's
    own frame; local rotations per non-root body; r_drift, r_heading and E_fall in the world
    (horizontal COM distance, heading difference, head distance).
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
    r_heading = jnp.exp(-config.heading_scale * planar.wrap(ref.heading - sim.heading) ** 2)
    fall = jnp.clip(config.fall_offset - config.fall_slope * head_distance(sim, ref, head) ** 2, 0.0, 1.0)
    terms = {"pos": r_pos, "vel": r_vel, "local": r_local, "com": r_com, "drift": r_drift, "heading": r_heading, "fall_factor": fall}
    return fall * (r_pos + r_vel + r_local + r_com + config.drift_weight * r_drift + config.heading_weight * r_heading), terms


REWARDS = {"drecon": drecon_reward}

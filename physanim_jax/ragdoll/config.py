"""`RagdollConfig`: every rule of the procedural ragdoll generator, with its default."""

from __future__ import annotations

import dataclasses

from physanim_jax.checks import FRACTION, NON_NEGATIVE, POSITIVE, Range, check_fields

# Names that mark fingers, facial helpers and tool sockets in common rigs (Mixamo, CMU,
# UE/Unity humanoids, Blender Rigify). Matched case-insensitively against joint names.
DEFAULT_PRUNE = (
    r"finger",
    r"thumb",
    r"index",
    r"middle",
    r"ring",
    r"pinky",
    r"little",
    r"eye",
    r"jaw",
    r"tongue",
    r"nub$",
    r"end$",
)


RAGDOLL_RANGES = {
    # A clip's range on an axis spans up to a full turn, so a threshold up to 360 degrees is meaningful (all DoF off).
    "dof_threshold_deg": Range(0, 360, unit="degrees"),
    "limit_margin_deg": Range(0, 180, unit="degrees"),
    **dict.fromkeys(
        (
            "radius_fraction", "radius", "head_radius_fraction", "torso_radius_fraction", "hip_span_factor",
            "min_foot_length_fraction", "foot_width_fraction", "foot_height_fraction", "leaf_length_fraction", "density", "omega",
            "max_servo_omega_dt",
        ),
        POSITIVE,
    ),
    **dict.fromkeys(
        (
            "merge_length", "min_radius", "torso_min_radius_fraction", "min_foot_height", "zeta", "min_inertia",
            "min_stiffness_fraction", "max_torque_angle", "torque_cap_fraction", "armature", "friction",
        ),
        NON_NEGATIVE,
    ),
    "foot_zone_fraction": FRACTION,
    # Above 0.1 s no servo is stable; below 0.1 ms a second of motion is 10,000 steps.
    "timestep": Range(1e-4, 0.1, unit="seconds"),
    **dict.fromkeys(("solver_iterations", "ls_iterations"), Range(1, 1000, integer=True)),
}
"""The numbers each `RagdollConfig` field takes (`checks.check_fields`)."""


@dataclasses.dataclass(frozen=True)
class RagdollConfig:
    """How a rig and its clips become a MuJoCo ragdoll."""

    prune: tuple[str, ...] = DEFAULT_PRUNE
    """Regexes (case-insensitive, `re.search`) of joints dropped with their whole subtree
    (fingers, eyes...). Their extent still sizes the parent's collider (the hand)."""
    keep: tuple[str, ...] = ()
    """Regexes of joints never pruned or merged, overriding `prune` and `merge_length`."""
    merge_length: float = 0.01
    """A joint closer than this (metres) to its parent is a helper: merged into its parent."""
    dof_threshold_deg: float = 5.0
    """An axis is kept when its range over all clips exceeds this many degrees."""
    limit_margin_deg: float = 10.0
    """Each kept axis's limits are the observed range widened by this much on each side."""
    radius_rule: str = "fraction"
    """Limb capsule radius: "fraction" (radius_fraction x bone length) or "fixed" (radius)."""
    radius_fraction: float = 0.18
    """Radius / length for `radius_rule="fraction"` (MarathonController's code uses 1/7)."""
    radius: float = 0.05
    """Radius in metres for `radius_rule="fixed"`."""
    min_radius: float = 0.03
    """Lower bound on every capsule radius (short bones such as hands would vanish)."""
    head_radius_fraction: float = 0.055
    """The head's radius is at least this fraction of the standing height (a head End Site
    often marks only the top of the neck's bone, not the skull)."""
    torso_radius_fraction: float = 0.28
    """Horizontal spine/hip capsules: radius as a fraction of the shoulder (or hip) span,
    at least half the vertical distance to the next spine joint."""
    torso_min_radius_fraction: float = 0.065
    """...and at least this fraction of the standing height (narrow-shouldered rigs)."""
    hip_span_factor: float = 1.6
    """The hip capsule spans the distance between the hip joints times this (the pelvis is
    wider than the hip-joint centres)."""
    foot_zone_fraction: float = 0.12
    """Leg bodies whose joint is lower than this fraction of the standing height are feet
    (ankles sit at 2-8 % of the height in common rigs, knees near 28 %)."""
    min_foot_length_fraction: float = 0.06
    """Each foot/toe box is at least this fraction of the height long, forward from its joint."""
    foot_width_fraction: float = 0.055
    """Foot and toe box width as a fraction of the character's standing height."""
    foot_height_fraction: float = 0.04
    """The foot box (from the ankle down to the sole) is at least this fraction of the
    standing height: rest poses often hold the foot flat with the ankle near the floor."""
    feet_from_stance: bool = False
    """Foot and toe boxes lie flat in the pose the clips stand in (`builder.stance_up`) instead
    of the rest pose. Off by default: on the CMU walk it lowered the ankle boxes' median stance
    tilt from 17.6-23.1 to 11.8-23.9 degrees but not the toes' (34-37), which roll through the
    stance; DeepMimic's feet are already flat (2 degrees) either way."""
    min_foot_height: float = 0.025
    """Smallest toe box height in metres (a toe joint at sole level)."""
    leaf_length_fraction: float = 0.5
    """A leaf with no End Site and nothing pruned below it extends this fraction of its
    parent bone's length, along that bone."""
    density: float = 1000.0
    """kg / m^3, the same for every collider."""
    omega: float = 40.0
    """PD natural frequency (rad/s): stiffness = omega^2 I, damping = 2 zeta omega I, with I
    the rest-pose moment of inertia about the axis of everything the joint moves."""
    zeta: float = 1.0
    """PD damping ratio."""
    min_inertia: float = 0.05
    """Floor on I (kg m^2) in the gain rule, so distal joints (ankles) can carry load."""
    min_stiffness_fraction: float = 0.85
    """Every hinge's stiffness is at least this fraction of M g h_COM (N m / rad; total mass,
    rest-pose centre-of-mass height): what an ankle needs to hold the whole body upright as an
    inverted pendulum, so the floor scales with the character instead of being a fixed inertia.
    0.85 gives the DeepMimic humanoid's ankles 405 (DeepMimic's own: 400), the CMU walk's 310; 0: the
    paper's rule.
    Higher floors push the lightest bodies (toes, hands) near the explicit stability limit of
    120 Hz physics."""
    max_torque_angle: float = 1.0
    """Force limit = stiffness x this angle (radians), at most `torque_cap_fraction` x
    total mass x g x size (0.3 gives ~250 N m for a 1.7 m, 50 kg ragdoll; the size is the rest
    pose's longest side, its height for a standing character)."""
    torque_cap_fraction: float = 0.3
    """See `max_torque_angle`."""
    armature: float = 0.01
    """Smallest joint armature (kg m^2)."""
    max_servo_omega_dt: float = 1.0
    """Each hinge's armature is at least kp (timestep / this)^2, so no servo mode of the whole
    body oscillates faster than this many radians per timestep: the joint-space inertia is then
    at least diag(kp) timestep^2 / this^2, which bounds every eigenfrequency of stiffness over
    inertia (explicit integration of a stiffness diverges near 2). Light bodies between stiff
    joints (CMU's clavicles, hip joints, toes) otherwise diverge: random full-range targets blew
    up 29 of 30 CMU walk rollouts at 120 Hz with armature 0.01, none with this rule at 1.0, which
    adds ~11 % of the subtree inertia to servos at `omega` and dominates only on the light ones."""
    self_collision: bool = False
    """Whether ragdoll bodies collide with each other (parent/child never do). Off by default
    because every collision pair costs MJX time; the floor always collides."""
    timestep: float = 1.0 / 120.0
    """Physics timestep (s) written into the model, and the one `max_servo_omega_dt` keeps stable;
    an env stepping coarser than this refuses the ragdoll."""
    solver_iterations: int = 4
    """Constraint solver iterations (MJX cost grows with them)."""
    ls_iterations: int = 8
    """Line-search iterations of the solver."""
    friction: float = 1.0
    """Sliding friction of every geom."""

    def __post_init__(self):
        if self.radius_rule not in ("fraction", "fixed"):
            raise ValueError(f"radius_rule must be 'fraction' or 'fixed', got {self.radius_rule!r}")
        check_fields(self, "ragdoll", RAGDOLL_RANGES)

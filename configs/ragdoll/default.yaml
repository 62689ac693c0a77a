# The procedural ragdoll's rules (physanim_jax/ragdoll/config.py: RagdollConfig), the paper's defaults.
# Regexes (case-insensitive, `re.search`) of joints dropped with their whole subtree (fingers,
# eyes...). Their extent still sizes the parent's collider (the hand).
prune: [finger, thumb, index, middle, ring, pinky, little, eye, jaw, tongue, nub$, end$]
# Regexes of joints never pruned or merged, overriding `prune` and `merge_length`.
keep: []
# A joint closer than this (metres) to its parent is a helper: merged into its parent.
merge_length: 0.01
# An axis is kept when its range over all clips exceeds this many degrees.
dof_threshold_deg: 5.0
# Each kept axis's limits are the observed range widened by this much on each side.
limit_margin_deg: 10.0
# Limb capsule radius: "fraction" (radius_fraction x bone length) or "fixed" (radius).
radius_rule: fraction
# Radius / length for `radius_rule="fraction"` (MarathonController's code uses 1/7).
radius_fraction: 0.18
# Radius in metres for `radius_rule="fixed"`.
radius: 0.05
# Lower bound on every capsule radius (short bones such as hands would vanish).
min_radius: 0.03
# The head's radius is at least this fraction of the standing height (a head End Site often marks
# only the top of the neck's bone, not the skull).
head_radius_fraction: 0.055
# Horizontal spine/hip capsules: radius as a fraction of the shoulder (or hip) span, at least half
# the vertical distance to the next spine joint.
torso_radius_fraction: 0.28
# ...and at least this fraction of the standing height (narrow-shouldered rigs).
torso_min_radius_fraction: 0.065
# The hip capsule spans the distance between the hip joints times this (the pelvis is wider than the
# hip-joint centres).
hip_span_factor: 1.6
# Leg bodies whose joint is lower than this fraction of the standing height are feet (ankles sit at
# 2-8 % of the height in common rigs, knees near 28 %).
foot_zone_fraction: 0.12
# Each foot/toe box is at least this fraction of the height long, forward from its joint.
min_foot_length_fraction: 0.06
# Foot and toe box width as a fraction of the character's standing height.
foot_width_fraction: 0.055
# The foot box (from the ankle down to the sole) is at least this fraction of the standing height:
# rest poses often hold the foot flat with the ankle near the floor.
foot_height_fraction: 0.04
# Smallest toe box height in metres (a toe joint at sole level).
min_foot_height: 0.025
# A leaf with no End Site and nothing pruned below it extends this fraction of its parent bone's
# length, along that bone.
leaf_length_fraction: 0.5
# kg / m^3, the same for every collider.
density: 1000.0
# PD natural frequency (rad/s): stiffness = omega^2 I, damping = 2 zeta omega I, with I the rest-
# pose moment of inertia about the axis of everything the joint moves.
omega: 40.0
# PD damping ratio.
zeta: 1.0
# Floor on I (kg m^2) in the gain rule, so distal joints (ankles) can carry load.
min_inertia: 0.05
# Force limit = stiffness x this angle (radians), at most `torque_cap_fraction` x total mass x g x
# height (0.3 gives ~250 N m for a 1.7 m, 50 kg ragdoll).
max_torque_angle: 1.0
# See `max_torque_angle`.
torque_cap_fraction: 0.3
# Joint armature (kg m^2), which keeps light distal bodies stable at coarse timesteps.
armature: 0.01
# Whether ragdoll bodies collide with each other (parent/child never do). Off by default because
# every collision pair costs MJX time; the floor always collides.
self_collision: false
# Physics timestep in seconds written into the model (the env may override).
timestep: 0.005
# Constraint solver iterations (MJX cost grows with them).
solver_iterations: 4
# Line-search iterations of the solver.
ls_iterations: 8
# Sliding friction of every geom.
friction: 1.0

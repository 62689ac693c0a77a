# The DReCon tracking task (physanim_jax/env/config.py: EnvConfig), absolute PD targets.
# Physics timestep (s); overrides the ragdoll model's.
physics_dt: 0.008333333333333333
# Physics steps per control step: control runs at 1 / (physics_dt * substeps) (30 Hz).
substeps: 4
# Physics backend: "mjx" (MuJoCo XLA, any JAX device), "mujoco" (MuJoCo's C engine on the host CPU's
# threads, about 10x MJX there), or "auto": "mujoco" when JAX runs on the CPU, else "mjx".
physics: auto
# Worker threads of the "mujoco" backend; 0 uses every core.
physics_threads: 0
# "absolute": PD target = midpoint + y * half range; "residual": target = reference + y *
# residual_scale.
motor: absolute
# beta in y_t = beta * a_t + (1 - beta) * y_{t-1}.
action_smoothing: 0.2
# Radians per unit action in the "residual" motor mode.
residual_scale: 0.5
# Reward function (see `physanim_jax.env.rewards.REWARDS`).
reward: drecon
# Reward constants.
reward_config:
  # r_pos = exp(-pos_scale / N_c * sum of squared point distances), N_c colliders, 6 points each.
  pos_scale: 7.37
  # r_vel = exp(-vel_scale / N_c * sum of squared point-velocity differences) (1 / (6 N_c)).
  vel_scale: 0.16666666666666666
  # r_local = exp(-local_scale / N_j * sum of squared local rotation angles), N_j non-root joints.
  local_scale: 6.5
  # r_com = exp(-com_scale * |COM velocity difference|^2).
  com_scale: 1.0
  # E_fall = clamp(fall_offset - fall_slope * d_head^2, 0, 1).
  fall_offset: 1.3
  # See `fall_offset`.
  fall_slope: 1.4
# Termination function (see `physanim_jax.env.termination.TERMINATIONS`).
termination: drecon
# End the episode when the simulated head is farther than this (m) from the reference's.
max_head_distance: 1.0
# Time limit in control steps (a truncation, not a failure).
episode_steps: 1000
# Rig joint names of the observed bodies; empty: the ragdoll's hips, hands, feet and head.
observed_bodies: []

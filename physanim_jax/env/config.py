"""`EnvConfig`: the DReCon environment's settings, each with its default."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """DReCon's reward constants: r = E_fall * (r_pos + r_vel + r_local + r_com + w r_drift)."""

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
    where the reference is, and the world error is mostly drift (CMU walk, 120 min: 6.2 of 8.8 cm
    mean position error). 0 gives the paper's reward."""
    fall_offset: float = 1.3
    """E_fall = clamp(fall_offset - fall_slope * d_head^2, 0, 1)."""
    fall_slope: float = 1.4
    """See `fall_offset`."""


PHYSICS_BACKENDS = ("auto", "mujoco", "mjx")
"""The names `EnvConfig.physics` takes; `physics.make_physics` builds each one."""


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """How the simulated ragdoll is driven, observed, rewarded and ended."""

    substeps: int = 4
    """Physics steps per control step: control runs at 1 / (ragdoll.timestep * substeps) (30 Hz).
    The physics timestep is the ragdoll's own (`RagdollConfig.timestep`, written in its MJCF), the
    one its servo armature is sized for."""
    physics: str = "auto"
    """Physics backend: "mjx" (MuJoCo XLA, any JAX device), "mujoco" (MuJoCo's C engine on the
    host CPU's threads, about 10x MJX there), or "auto": "mujoco" when JAX runs on the CPU, else
    "mjx"."""
    physics_threads: int = 0
    """Worker threads of the "mujoco" backend; 0 uses every core."""
    kinematic: str = "playback"
    """The reference character's controller (`kinematic.controllers.CONTROLLERS`): "playback"
    (the clips as they are), "state_machine" (`state_machine`'s states under a random command)
    or "motion_matching" (a feature database of the clips on a random joystick, as DReCon)."""
    state_machine: str = ""
    """The state machine's YAML file (kinematic="state_machine"); empty: the bundled DeepMimic
    locomotion machine (`assets/state_machines/deepmimic_locomotion.yaml`)."""
    ground_reference: bool = True
    """Move each clip's root up or down so its stance soles touch the floor
    (`kinematic.clips.ground_offset`); off: the clip's heights as imported."""
    observation: str = "drecon_pose"
    """Observation (see `physanim_jax.env.observations.OBSERVATIONS`): "drecon" (the paper's) or
    "drecon_pose" (DReCon's plus the simulated pose, its difference to the reference, and where
    the reference is: without that the policy cannot see its drift, which ends the episode)."""
    motor: str = "residual"
    """"absolute": PD target = midpoint + y * half range (the paper's); "residual": target =
    reference + y * residual_scale (DReCon's feedback: zero action already tracks the pose, the
    policy learns the corrections; measured here, zero action scores 1.94 reward/step against
    1.20, and residual at 0.65M steps matched absolute at 4M)."""
    velocity_feedforward: bool = False
    """Servo damping relative to the reference's joint velocities, kd (qdot_ref - qdot), instead of
    MuJoCo's plain -kd qdot (which drags every motion the reference makes)."""
    action_smoothing: float = 0.2
    """beta in y_t = beta * a_t + (1 - beta) * y_{t-1}."""
    residual_scale: float = 0.5
    """Radians per unit action in the "residual" motor mode."""
    reward: str = "drecon"
    """Reward function (see `physanim_jax.env.rewards.REWARDS`)."""
    reward_config: RewardConfig = RewardConfig()
    """Reward constants."""
    termination: str = "drecon"
    """Termination function (see `physanim_jax.env.termination.TERMINATIONS`)."""
    max_head_distance: float = 0.3
    """End the episode when the simulated head is farther than this (m) from the reference's.
    DReCon's 1 m spends about 30% of the samples falling; 0.3 m cut the position error from
    17-18 to 12-14 cm at equal steps on the DeepMimic walk and learned as fast as 0.5 m."""
    episode_steps: int = 1000
    """Time limit in control steps (a truncation, not a failure)."""
    observed_bodies: tuple[str, ...] = ()
    """Rig joint names of the observed bodies; empty: the ragdoll's hips, hands, feet and head."""

    def __post_init__(self):
        # The registries (name -> function) import this module, for RewardConfig: imported here,
        # when a config is checked, their keys stay the one list of names (no copy to drift).
        from physanim_jax.env.motors import MOTORS
        from physanim_jax.env.observations import OBSERVATIONS
        from physanim_jax.env.rewards import REWARDS
        from physanim_jax.env.termination import TERMINATIONS
        from physanim_jax.kinematic.controllers import CONTROLLERS

        for name, choices in (
            ("physics", PHYSICS_BACKENDS),
            ("reward", REWARDS),
            ("termination", TERMINATIONS),
            ("observation", OBSERVATIONS),
            ("motor", MOTORS),
            ("kinematic", CONTROLLERS),
        ):
            if getattr(self, name) not in choices:
                raise ValueError(f"env.{name} must be one of {list(choices)}, got {getattr(self, name)!r}")
        if self.substeps < 1:
            raise ValueError("env.substeps must be >= 1")
        if not 0.0 < self.action_smoothing <= 1.0:
            raise ValueError("action_smoothing (beta) must be in (0, 1]")

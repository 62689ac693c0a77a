"""`EnvConfig`: the DReCon environment's settings, each with its default."""

from __future__ import annotations

import dataclasses

from physanim_jax.checks import COUNT, COUNT_OR_ZERO, MAX_SECONDS, NON_NEGATIVE, POSITIVE, SECONDS, Range, check_fields
from physanim_jax.env.motors import MOTORS
from physanim_jax.env.observations import OBSERVATIONS
from physanim_jax.env.physics import PHYSICS_BACKENDS
from physanim_jax.env.rewards import REWARDS, RewardConfig
from physanim_jax.env.termination import TERMINATIONS
from physanim_jax.kinematic.config import MatchingConfig
from physanim_jax.kinematic.controllers import CONTROLLERS

PERTURBATION_RANGES = {
    # Finite: a push every inf seconds or of inf m/s would turn into NaN physics, not an error.
    **dict.fromkeys(("interval_seconds", "duration_seconds"), Range(0, MAX_SECONDS, unit="seconds")),
    "velocity_change": Range(0, 100, unit="m/s"),
    **dict.fromkeys(("friction_scale", "mass_scale"), Range(0, 100)),
}
"""The numbers each of `PerturbationConfig`'s [low, high] ranges holds (`checks.check_fields`)."""


@dataclasses.dataclass(frozen=True)
class PerturbationConfig:
    """Training's perturbations (DReCon, MuJoCo Playground and ProtoMotions train with them so a
    policy recovers instead of only replaying): random horizontal pushes, and each episode's
    friction and body masses drawn around the ragdoll's own. Drawn per environment from its own
    key (`env.perturbations`), so they are pure, vmapped and reproducible from the seed, on both
    physics backends. Evaluation (`train.evaluate`) and playback never apply them: they pass
    their own push (zero or `--push`'s schedule) and simulate the nominal ragdoll."""

    enabled: bool = True
    """Perturb training episodes. Off: the env steps exactly as before perturbations existed
    (same states, same keys)."""
    interval_seconds: tuple[float, float] = (1.0, 3.0)
    """Seconds from the start of an episode to its first push, and from the end of one push to
    the start of the next, uniform in this range (ProtoMotions: every 1-3 s): several pushes per
    episode of the 2-10 s a policy survives early on, with time to recover between them."""
    duration_seconds: tuple[float, float] = (0.1, 0.3)
    """How long a push lasts, uniform in this range (rounded to control steps: 3-9 at 30 Hz);
    evaluation's push lasts 0.2 s, the middle of it."""
    velocity_change: tuple[float, float] = (0.0, 0.5)
    """A push's size as the velocity change it gives the whole character, m/s, uniform in this
    range: force = total mass x velocity change / duration, so the same setting is as hard for a
    45 kg as for an 80 kg ragdoll. 0.5 m/s is ProtoMotions' and BeyondMimic's largest push (on
    the 50 kg CMU ragdoll: 250 N for 0.1 s or 83 N for 0.3 s); evaluation's 100 N for 0.2 s
    there is 0.4 m/s."""
    torso_probability: float = 0.6
    """Probability that a push acts on a torso body (root or spine, chosen by mass: where pushes
    in evaluation and in games land); otherwise it acts on any body, chosen by mass (so a light
    hand is rarely pushed with a force sized for the whole character)."""
    friction_scale: tuple[float, float] = (0.8, 1.2)
    """Each episode scales every geom's friction (the floor's too: MuJoCo takes the larger of a
    pair's coefficients) by one factor uniform in this range, as Playground's tasks randomise
    friction; (1, 1): no friction randomisation."""
    mass_scale: tuple[float, float] = (0.85, 1.15)
    """Each episode scales each body's mass and inertia (its density) by its own factor uniform
    in this range (+-15%, within the +-10-20% of Playground and ProtoMotions); (1, 1): none."""

    def __post_init__(self):
        check_fields(self, "env.perturbation", PERTURBATION_RANGES)
        for name in PERTURBATION_RANGES:
            if len(getattr(self, name)) != 2:
                raise ValueError(f"env.perturbation.{name} must be a range [low, high], got {list(getattr(self, name))}")
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ValueError(f"env.perturbation.{name} must be a range [low, high] with 0 <= low <= high, got {[lo, hi]}")
        if self.duration_seconds[0] <= 0 or self.friction_scale[0] <= 0 or self.mass_scale[0] <= 0:
            raise ValueError("env.perturbation: duration_seconds, friction_scale and mass_scale must be above 0")
        if not 0.0 <= self.torso_probability <= 1.0:
            raise ValueError("env.perturbation.torso_probability must be in [0, 1]")

    @property
    def randomises_model(self) -> bool:
        """Whether episodes draw their own friction or masses."""
        return tuple(self.friction_scale) != (1.0, 1.0) or tuple(self.mass_scale) != (1.0, 1.0)


@dataclasses.dataclass(frozen=True)
class FailureStartConfig:
    """Reference state initialisation weighted by where episodes fail (BeyondMimic's adaptive
    sampling): each clip's start frames are split into bins; the training state keeps, per
    (clip, bin), exponentially smoothed counts of the control steps spent there and of the
    failures there; a reset draws its bin from (1 - uniform_share) x the failure rates (each
    also lifting the bin before it by `lookback`), normalised, + uniform_share x the uniform
    start, and its frame uniformly in the bin (`env.starts`). Clip playback by default; `steered`
    extends it to the state machine and motion matching."""

    enabled: bool = True
    """On by default: at equal steps it survived more pushes than uniform starts on the pushed
    DeepMimic walk (the README's defaults table). Off: the uniform start (DeepMimic's reference
    state initialisation)."""
    steered: bool = False
    """Also for the steered controllers (state machine, motion matching): a step is binned by the
    clip frame the controller plays (`KinematicController.playing`, a blend's destination) and a
    start drawn at a bin's frame goes through the controller's `start` (its command then follows
    that clip, as in evaluation). Off by default: they then start as their own reset says (a
    uniform clip and frame); a run with it on is in the README's steering results."""
    bin_seconds: float = 1.0
    """Width of a start bin (BeyondMimic: one second of motion), so a 1 s walk cycle is one bin
    and an 8 s clip eight."""
    uniform_share: float = 0.3
    """The uniform part of the mixture (BeyondMimic 0.1, the brief 0.2-0.5): every frame keeps
    being trained on, and a bin with no failures yet is still visited, so its rate is measured."""
    smoothing: float = 0.05
    """Weight of each iteration's counts in the smoothed statistics: they remember about 20
    iterations (160k steps of the default batch, 20-40 s of training on 2 cores), enough
    failures per bin to compare, recent enough to follow the policy."""
    lookback: float = 0.5
    """A bin's failure rate also weights the bin before it by this (BeyondMimic's kernel): the
    policy meets a hard moment from its lead-up, not only from inside it."""

    def __post_init__(self):
        check_fields(self, "env.failure_starts", {"bin_seconds": SECONDS})
        if not self.bin_seconds > 0 or not 0.0 <= self.uniform_share <= 1.0 or not 0.0 < self.smoothing <= 1.0 or self.lookback < 0:
            raise ValueError(
                "env.failure_starts needs bin_seconds > 0, uniform_share in [0, 1], smoothing in (0, 1] and lookback >= 0"
            )


ENV_RANGES = {
    "substeps": Range(1, 1000, integer=True),
    "physics_threads": COUNT_OR_ZERO,
    "episode_steps": COUNT,
    **dict.fromkeys(("residual_scale", "max_head_distance", "pushed_head_distance"), POSITIVE),
    **dict.fromkeys(("push_slack_seconds", "command_slack_seconds", "reference_leash"), NON_NEGATIVE),
}
"""The numbers each `EnvConfig` field takes (`checks.check_fields`; the sections check their own)."""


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
    matching: MatchingConfig = MatchingConfig()
    """Motion matching's settings (kinematic="motion_matching"): features, search, warping, the
    random joystick (`kinematic.config.MatchingConfig`)."""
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
    policy learns the corrections; the README's defaults table has the comparison)."""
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
    DReCon's 1 m spends many samples falling (the README's defaults table has the comparison)."""
    pushed_head_distance: float = 1.0
    """The head distance that ends an episode for `push_slack_seconds` after a push (training's
    or evaluation's): a hit moves the character off its reference's path (evaluation's 100 N
    for 0.2 s is 0.4 m/s on the 50 kg CMU ragdoll, some 0.3 m within a second), and catching it
    with a step is what a pushed character should do; 1 m is DReCon's fall threshold. Equal to
    `max_head_distance`: no slack."""
    push_slack_seconds: float = 2.0
    """Seconds after a push ends during which `pushed_head_distance` applies, time to recover
    and walk back onto the reference; then `max_head_distance` holds again."""
    command_slack_seconds: float = 0.0
    """For the steered controllers: seconds after a joystick command change (the desired
    velocity moving by more than `kinematic.joystick.COMMAND_CHANGE_M_S` in a step) during
    which `pushed_head_distance` applies, as after a push: the reference turns onto the new
    command faster than a simulated body can follow it step for step (see the README's
    steering results). 0: off (every step `max_head_distance`)."""
    reference_leash: float = 0.1
    """The steered reference characters (the state machine, motion matching: their path is the
    joystick's, not a clip's) stay within this horizontal distance (m) of the simulated root:
    after each physics step, a reference farther away moves rigidly along the floor back onto
    that circle, as a game clamps its animated character to the capsule that carries it. Without
    it a simulated character walking a little slower than its reference falls behind step by
    step until the head distance ends the episode (see the README's steering results). 0: off.
    Clip playback is never leashed: its path is the clip's, tracked as it is."""
    episode_steps: int = 1000
    """Time limit in control steps (a truncation, not a failure)."""
    observed_bodies: tuple[str, ...] = ()
    """Rig joint names of the observed bodies; empty: the ragdoll's hips, hands, feet and head."""
    perturbation: PerturbationConfig = PerturbationConfig()
    """Training's random pushes and friction and mass randomisation (`PerturbationConfig`; on by
    default, never in evaluation); `env.perturbation.enabled=false` turns them off."""
    failure_starts: FailureStartConfig = FailureStartConfig()
    """Episode starts weighted by where the policy fails (`FailureStartConfig`; off by default)."""

    def __post_init__(self):
        # Each choice is checked against its registry's keys: the one list of names.
        for name, choices in (
            ("physics", ("auto", *PHYSICS_BACKENDS)),
            ("reward", REWARDS),
            ("termination", TERMINATIONS),
            ("observation", OBSERVATIONS),
            ("motor", MOTORS),
            ("kinematic", CONTROLLERS),
        ):
            if getattr(self, name) not in choices:
                raise ValueError(f"env.{name} must be one of {list(choices)}, got {getattr(self, name)!r}")
        check_fields(self, "env", ENV_RANGES)
        if not 0.0 < self.action_smoothing <= 1.0:
            raise ValueError("action_smoothing (beta) must be in (0, 1]")

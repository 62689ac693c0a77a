"""`MatchingConfig`: motion matching's settings, each with its default (`EnvConfig.matching`,
`physanim train env.matching.KEY=VALUE`, `physanim reference env.matching.KEY=VALUE`)."""

from __future__ import annotations

import dataclasses

from physanim_jax.checks import NON_NEGATIVE, SECONDS, Range, check_fields

MATCHING_RANGES = {
    **dict.fromkeys(
        (
            "foot_position_weight", "foot_velocity_weight", "hip_velocity_weight", "trajectory_position_weight",
            "trajectory_direction_weight", "exclude_window", "end_margin", "continuing_bias", "command_tolerance",
        ),
        NON_NEGATIVE,
    ),
    # Times: a halflife or window of 0 divides by zero, and inf never ends.
    **dict.fromkeys(
        (
            "horizons", "heading_window", "search_every", "inertialization_halflife", "root_velocity_halflife",
            "trajectory_halflife", "command_interval",
        ),
        SECONDS,
    ),
    "speed_range": Range(0, 100, open_low=True, unit="m/s"),
    "batch_search_share": Range(0, 1, open_low=True),
}
"""The numbers each `MatchingConfig` field takes (`checks.check_fields`)."""


@dataclasses.dataclass(frozen=True)
class MatchingConfig:
    """Motion matching settings (times in seconds, converted to control steps on the host)."""

    horizons: tuple[float, ...] = (1.0 / 3.0, 2.0 / 3.0, 1.0)
    """Future trajectory sample times (Holden's +20/+40/+60 frames at 60 Hz)."""
    foot_position_weight: float = 0.75
    foot_velocity_weight: float = 1.0
    hip_velocity_weight: float = 1.0
    trajectory_position_weight: float = 2.0
    """Holden's is 1.0. Our loops hold no transitions (no walk-to-run take), so every jump between
    a walk and the run pays a large pose cost; with rate warping bringing a clip's speed within
    reach of the command, 1.0 left a run playing slowly under a 1.2 m/s command for ever and kept
    a walk under a 3 m/s one (benchmarks/steering.py: random joystick 0.75 -> 0.43 m/s)."""
    trajectory_direction_weight: float = 1.5
    heading_window: float = 0.5
    """Width of the moving average that smooths the root's position and heading into the
    character frame (the pelvis sways and twists each step; Holden smooths over ~1 s)."""
    search_every: float = 0.1
    """Seconds between scheduled searches (Holden: 0.1 s)."""
    exclude_window: float = 0.2
    """Frames of the playing clip within this time of the playing frame are never candidates
    (Holden: 20 frames at 60 Hz; shorter here because our loops last 0.8-1.3 s)."""
    end_margin: float = 1.0 / 3.0
    """Non-cyclic clips: frames this close to the end are never candidates."""
    inertialization_halflife: float = 0.1
    root_velocity_halflife: float = 0.5
    """Halflife of the exponential decay of a transition's root horizontal velocity offset; the
    distance it adds is kept. A run-to-walk switch then brakes over about a second instead of
    the pose spring's 0.1 s, which a simulated character cannot follow."""
    trajectory_halflife: float = 0.27
    """Halflife of the velocity and facing springs of the desired trajectory."""
    command_interval: tuple[float, float] = (1.5, 5.0)
    """Random joystick: seconds between new commands, uniform in this range."""
    speed_range: tuple[float, float] = (0.8, 3.5)
    """Random joystick: speed (m/s) within this range (our clips walk at ~1, run at ~3.5),
    uniform over the part of it the database reaches (`reachable_commands`)."""
    reachable_commands: bool = True
    """Random joystick: draw speeds only where some clip reaches them with playback-rate warping
    (its speed times `rate_range`): commands between a walk and a run that no clip plays are
    errors no policy can remove (the DeepMimic set reaches 0.8-1.4 and 2.9-3.5 m/s of 0.8-3.5)."""
    rate_range: tuple[float, float] = (0.8, 1.4)
    """Playback-rate (stride) warping: each clip plays at a rate within this range that brings
    its root's speed toward the command's, and searches compare the future trajectory a frame
    would have at that rate; (1, 1) turns it off. A rate scales the stance feet's sliding by the
    same factor, so 1.4 keeps it within 1.5x the clips' own; faster rates also scale every
    acceleration by rate^2 (a run played slowly floats), which a simulated body cannot follow."""
    rate_halflife: float = 0.2
    """Halflife (s) of the filter that moves the playback rate toward its target."""
    turn_warp_rate: float = 0.8
    """Orientation warping: the character's heading turns toward the desired facing by at most
    this many rad/s (0.8: 46 degrees/s) beyond what the clip itself turns, about the stance
    foot so that it does not slide; it also straightens a clip's own drift (the DeepMimic run
    veers right by 6.7 degrees/s). 0 turns it off."""
    turn_warp_gain: float = 2.0
    """The warp's yaw rate is this gain (1/s) times the facing error less the clip's own yaw rate,
    clipped to `turn_warp_rate`."""
    plant_feet: bool = True
    """Keep planted feet planted: each step the character moves back, rigidly, by how far the
    point a planted foot stands on slid (`kinematic.feet`). Inertialization offsets decaying,
    the kept root velocity offset of a transition and the warps otherwise skate the stance foot
    (the README's steering figures)."""
    continuing_bias: float = 2.0
    """Cost taken off the playing frame's in a search (Unreal's continuing pose cost bias): a
    jump must win by more than this. Without it two near-identical clips (our two straight
    walks) trade places more than once a second, each swap a transition."""
    command_tolerance: float = 1e-3
    """An explicit command differing from the last by more than this (rad, m/s) forces a search."""
    batch_search_share: float = 0.5
    """Speed only, never the decisions: in a batch, up to this share of the rows searches at the
    cost of those rows alone (`batching.where_due`); when more are due, every row searches. A
    search is due every `search_every` (a third of the rows at 30 Hz), on a new command and at a
    clip's end. 1: every row searches every step, as a plain `vmap` would."""

    def __post_init__(self):
        check_fields(self, "env.matching", MATCHING_RANGES)
        lo, hi = self.rate_range
        if not 0.25 <= lo <= hi <= 2.0:
            raise ValueError(f"env.matching.rate_range must satisfy 0.25 <= low <= high <= 2, got {list(self.rate_range)}")
        if self.turn_warp_rate < 0 or self.turn_warp_gain < 0 or self.rate_halflife <= 0:
            raise ValueError("env.matching.turn_warp_rate and turn_warp_gain must be >= 0, rate_halflife > 0")
        if not 0 < self.speed_range[0] <= self.speed_range[1]:
            raise ValueError(f"env.matching.speed_range must be 0 < low <= high, got {list(self.speed_range)}")


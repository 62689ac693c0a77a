"""Kinematic controllers: the reference character's pose each control step.

Clip playback (`clips`), a hierarchical state machine (`state_machine`) and motion matching
(`motion_matching`), each a `KinematicController`; `controllers.CONTROLLERS` names them for
`EnvConfig.kinematic`; `joystick` holds the desired-trajectory springs, the random joystick and
scripted input files.
"""

from physanim_jax.kinematic.clips import (
    ClipLibrary,
    KinematicController,
    PlaybackState,
    make_clip_library,
    make_clip_playback,
    playback_done,
    playback_pose,
    playback_reset,
    playback_step,
)
from physanim_jax.kinematic.controllers import CONTROLLERS, make_controller
from physanim_jax.kinematic.joystick import JoystickError, JoystickScript, load_joystick

__all__ = [
    "CONTROLLERS",
    "ClipLibrary",
    "JoystickError",
    "JoystickScript",
    "KinematicController",
    "PlaybackState",
    "load_joystick",
    "make_clip_library",
    "make_clip_playback",
    "make_controller",
    "playback_done",
    "playback_pose",
    "playback_reset",
    "playback_step",
]

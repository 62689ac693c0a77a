"""Kinematic controllers: the reference character's pose each control step (clip playback first)."""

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

__all__ = ["ClipLibrary", "KinematicController", "PlaybackState", "make_clip_library", "make_clip_playback", "playback_done", "playback_pose", "playback_reset", "playback_step"]

"""Kinematic controllers: the reference character's pose each control step (clip playback first)."""

from physanim_jax.kinematic.clips import (
    ClipLibrary,
    PlaybackState,
    make_clip_library,
    playback_done,
    playback_pose,
    playback_reset,
    playback_step,
)

__all__ = ["ClipLibrary", "PlaybackState", "make_clip_library", "playback_done", "playback_pose", "playback_reset", "playback_step"]

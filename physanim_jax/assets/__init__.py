"""Bundled assets (see ATTRIBUTION.md): the default character needs no extra files, and the
DeepMimic humanoid with its locomotion set is there for motion matching and state machines."""

from pathlib import Path

ASSETS = Path(__file__).resolve().parent
DEFAULT_CHARACTER = ASSETS / "cmu_131_01_walk.bvh"
DEEPMIMIC_HUMANOID = ASSETS / "deepmimic" / "humanoid3d.txt"
LOCOMOTION_CLIPS = ("humanoid3d_walk", "humanoid3d_run", "walker_walk_forward", "walker_turn_left0", "walker_turn_right0")
"""The DeepMimic humanoid's locomotion set (the default state machine's clips)."""


def deepmimic_motion(name: str) -> Path:
    """The bundled DeepMimic clip called `name` (e.g. "humanoid3d_walk")."""
    return ASSETS / "deepmimic" / "motions" / f"{name}.txt"

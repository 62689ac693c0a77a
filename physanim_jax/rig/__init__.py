"""Rig import: every source format into one `Rig` / `Motion` representation (metres, Z-up)."""

from physanim_jax.rig.loaders import load
from physanim_jax.rig.skeleton import Motion, Rig, RigImportError, forward_kinematics, motion_fk, resample

__all__ = ["Motion", "Rig", "RigImportError", "forward_kinematics", "load", "motion_fk", "resample"]

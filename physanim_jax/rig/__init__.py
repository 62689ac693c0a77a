"""Rig import: every source format into one `Rig` / `Motion` representation (metres, Z-up)."""

from physanim_jax.rig.skeleton import Motion, Rig, RigImportError, forward_kinematics, motion_fk, resample
from physanim_jax.rig.loaders import load

__all__ = ["Motion", "Rig", "RigImportError", "forward_kinematics", "motion_fk", "resample", "load"]

"""Procedural ragdoll: a MuJoCo model generated from a rig and its animations."""

from physanim_jax.ragdoll.builder import Collider, Ragdoll, build_ragdoll
from physanim_jax.ragdoll.config import RagdollConfig
from physanim_jax.ragdoll.mapping import motion_to_qpos, pose_to_qpos, qpos_to_motion, qpos_to_pose

__all__ = ["Collider", "Ragdoll", "RagdollConfig", "build_ragdoll", "motion_to_qpos", "pose_to_qpos", "qpos_to_motion", "qpos_to_pose"]

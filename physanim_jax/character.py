"""`Character`: what a trained controller is for, stored with every checkpoint and read by
export, play, render and evaluate with no other file: the source rig and its clips, the
ragdoll's MJCF, the observation and action layouts, the control timing, and the state machine
when the kinematic controller is one.

One save / load / validate path: `Character.of(env)` when training starts, `to_dict()` into the
checkpoint's "character" item, `Character.from_dict(d, where)` (every problem a one-line
`CheckpointError` naming `where`) and `ragdoll(config)` to rebuild the exact body it was trained on.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from typing import Any

from physanim_jax.errors import CheckpointError
from physanim_jax.ragdoll.builder import Ragdoll, build_ragdoll
from physanim_jax.ragdoll.config import RagdollConfig
from physanim_jax.rig.serialize import motion_from_dict, motion_to_dict, rig_from_dict, rig_to_dict
from physanim_jax.rig.skeleton import Motion, Rig

CHARACTER_VERSION = 1
"""Bumped when the stored description changes meaning."""

_KEYS = ("version", "rig", "motions", "ragdoll_xml", "observation_size", "action_size", "observation_layout", "action_names", "control_dt", "state_machine")


@dataclasses.dataclass(frozen=True)
class Character:
    """rig: the source rig; motions: its clips the policy was trained on; ragdoll_xml: the
    ragdoll's MJCF as built; observation_layout: the observation vector's named slices (rows of
    name, start, size, body, frame...); action_names: one hinge per action; control_dt: seconds
    per policy step; state_machine: the state machine's YAML data as trained (None for the
    other controllers)."""

    rig: Rig
    motions: tuple[Motion, ...]
    ragdoll_xml: str
    observation_layout: tuple[dict, ...]
    action_names: tuple[str, ...]
    control_dt: float
    state_machine: dict | None = None

    @property
    def observation_size(self) -> int:
        return sum(int(row["size"]) for row in self.observation_layout)

    @property
    def action_size(self) -> int:
        return len(self.action_names)

    @classmethod
    def of(cls, env: Any, motions: Sequence[Motion]) -> Character:
        """The character a DReCon `env` trains on `motions` (its ragdoll's rig is the source rig)."""
        return cls(
            rig=env.ragdoll.rig,
            motions=tuple(motions),
            ragdoll_xml=env.ragdoll.xml,
            observation_layout=tuple(env.observation_layout),
            action_names=tuple(env.ragdoll.hinge_names),
            control_dt=float(env.control_dt),
            state_machine=env.state_machine,
        )

    def to_dict(self) -> dict:
        """The JSON object a checkpoint stores (the sizes are written out for readers without this code)."""
        return {
            "version": CHARACTER_VERSION,
            "rig": rig_to_dict(self.rig),
            "motions": [motion_to_dict(m) for m in self.motions],
            "ragdoll_xml": self.ragdoll_xml,
            "observation_size": self.observation_size,
            "action_size": self.action_size,
            "observation_layout": [dict(row) for row in self.observation_layout],
            "action_names": list(self.action_names),
            "control_dt": self.control_dt,
            "state_machine": self.state_machine,
        }

    @classmethod
    def from_dict(cls, d: Any, where: str | os.PathLike = "checkpoint") -> Character:
        """Parse and check a stored description: its version, every part present, sizes that
        agree with the layouts, a rig and at least one clip that parse."""
        if not isinstance(d, dict):
            raise CheckpointError(where, "its character description is not a JSON object")
        if d.get("version") != CHARACTER_VERSION:
            raise CheckpointError(where, f"character description version {d.get('version')!r}, this version reads {CHARACTER_VERSION}")
        missing = [k for k in _KEYS if k not in d]
        if missing:
            raise CheckpointError(where, f"its character description lacks {missing[0]!r}")
        try:
            layout = tuple(dict(row) for row in d["observation_layout"])
            character = cls(
                rig=rig_from_dict(d["rig"]),
                motions=tuple(motion_from_dict(m) for m in d["motions"]),
                ragdoll_xml=str(d["ragdoll_xml"]),
                observation_layout=layout,
                action_names=tuple(str(n) for n in d["action_names"]),
                control_dt=float(d["control_dt"]),
                state_machine=d["state_machine"],
            )
            sizes_agree = character.observation_size == d["observation_size"] and character.action_size == d["action_size"]
        except Exception as e:  # any malformed field: KeyError, TypeError, ValueError...
            raise CheckpointError(where, f"its stored character is malformed ({type(e).__name__}: {e})") from e
        if character.state_machine is not None and not isinstance(character.state_machine, dict):
            raise CheckpointError(where, "its stored state machine is not a JSON object")
        if not sizes_agree:
            raise CheckpointError(where, "its observation layout or action names do not match its sizes")
        if not character.motions:
            raise CheckpointError(where, "its character description has no clips")
        return character

    def ragdoll(self, config: RagdollConfig, where: str | os.PathLike = "checkpoint") -> Ragdoll:
        """The ragdoll rebuilt from the stored rig and clips. It must match the stored MJCF
        exactly, or the policy would drive a different body."""
        ragdoll = build_ragdoll(self.rig, self.motions, config)
        if ragdoll.xml != self.ragdoll_xml:
            raise CheckpointError(where, "the ragdoll rebuilt from the stored rig differs from the stored one (another physanim-jax version?)")
        return ragdoll

"""Shared fixtures for the ragdoll generator tests: three real characters, each loaded and built once.

- CMU 131_01 walk (BVH, 31 joints with fingers and zero-length helpers),
- DeepMimic humanoid3d with its walk clip (15 joints, revolute knees/elbows, fixed wrists),
- CesiumMan (USDZ, a small 1.2 m skinned character with its own animation).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from shared_data import DATA

import physanim_jax.rig as rig_api
from physanim_jax.ragdoll import Ragdoll, RagdollConfig, build_ragdoll
from physanim_jax.rig.skeleton import Motion, Rig

NAMES = ("cmu", "deepmimic", "cesium")


@dataclasses.dataclass(frozen=True, eq=False)
class Character:
    name: str
    rig: Rig
    motions: list[Motion]
    ragdoll: Ragdoll

    def build(self, motions: list[Motion] | None = None, **config) -> Ragdoll:
        """Another ragdoll of the same rig, from `motions` (default: its own clips), with some
        config fields changed."""
        return build_ragdoll(self.rig, self.motions if motions is None else motions, RagdollConfig(**config))

    def body(self, joint_name: str) -> int:
        """Body index of the body of rig joint `joint_name` in the default ragdoll."""
        b = int(self.ragdoll.joint_body[self.rig.index(joint_name)])
        assert b >= 0, f"{joint_name} is not a body of {self.name}"
        return b


def _character(name: str, rig: Rig, motions: list[Motion]) -> Character:
    return Character(name, rig, motions, build_ragdoll(rig, motions))


@pytest.fixture(scope="session")
def cmu() -> Character:
    return _character("cmu", *rig_api.load(DATA / "bvh" / "cmu_131_01_walk.bvh"))


@pytest.fixture(scope="session")
def deepmimic() -> Character:
    d = DATA / "deepmimic"
    return _character("deepmimic", *rig_api.load(d / "humanoid3d.txt", [d / "motions" / "humanoid3d_walk.txt"]))


@pytest.fixture(scope="session")
def cesium() -> Character:
    return _character("cesium", *rig_api.load(DATA / "usd" / "CesiumMan.usdz"))


@pytest.fixture(scope="session", params=NAMES)
def character(request) -> Character:
    """Each of the three characters in turn."""
    return request.getfixturevalue(request.param)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)

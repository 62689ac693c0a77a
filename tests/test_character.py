"""`Character`: the stored description of what a controller drives, read back from the suite's
tiny real run, and every way a stored one can be wrong (one-line `CheckpointError`s)."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from physanim_jax.character import CHARACTER_VERSION, Character
from physanim_jax.checkpoints import Checkpointer, CheckpointError
from physanim_jax.train.config import TrainConfig, from_dict


@pytest.fixture(scope="module")
def stored(trained_run) -> tuple[dict, TrainConfig]:
    _, config, character = Checkpointer(trained_run / "checkpoints", read_only=True).restore_metadata()
    return character, from_dict(TrainConfig, config)


def test_round_trip_and_rebuilt_ragdoll(stored):
    d, config = stored
    character = Character.from_dict(d)
    again = character.to_dict()
    assert {k: v for k, v in again.items() if k != "motions"} == {k: v for k, v in d.items() if k != "motions"}
    # Clips come back through `Motion` (which renormalises its quaternions): equal to rounding.
    for mine, theirs in zip(again["motions"], d["motions"], strict=True):
        np.testing.assert_allclose(mine["rotations"], theirs["rotations"], atol=1e-12)
        np.testing.assert_array_equal(mine["translations"], theirs["translations"])
    assert character.observation_size == d["observation_size"] and character.action_size == d["action_size"] == 42
    ragdoll = character.ragdoll(config.ragdoll)
    assert ragdoll.xml == d["ragdoll_xml"] and list(ragdoll.hinge_names) == d["action_names"]
    assert character.rig.name == d["rig"]["name"] and len(character.motions) == 1


def _broken(d: dict, how: str) -> dict:
    d = copy.deepcopy(d)
    if how == "version":
        d["version"] = CHARACTER_VERSION + 1
    elif how == "missing":
        del d["action_names"]
    elif how == "sizes":
        d["observation_size"] += 1
    elif how == "no clips":
        d["motions"] = []
    elif how == "rig":
        d["rig"] = []
    return d


@pytest.mark.parametrize(
    "how, message",
    [
        ("version", "character description version"),
        ("missing", "lacks 'action_names'"),
        ("sizes", "do not match its sizes"),
        ("no clips", "has no clips"),
        ("rig", "malformed"),
    ],
)
def test_a_wrong_description_is_one_line_naming_where(stored, how, message):
    with pytest.raises(CheckpointError, match=message) as info:
        Character.from_dict(_broken(stored[0], how), "run/checkpoints/256")
    assert str(info.value).startswith("run/checkpoints/256: ") and "\n" not in str(info.value)


def test_a_ragdoll_rebuilt_differently_is_refused(stored):
    d, config = stored
    character = Character.from_dict(d)
    other = dataclasses.replace(config.ragdoll, density=config.ragdoll.density * 1.5)
    with pytest.raises(CheckpointError, match="differs from the stored one"):
        character.ragdoll(other)

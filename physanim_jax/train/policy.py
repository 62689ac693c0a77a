"""A trained policy read back from a run's checkpoints: what export, play, render and evaluate
start from."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NamedTuple

import jax

from physanim_jax.character import Character
from physanim_jax.checkpoints.store import Checkpointer, CheckpointError
from physanim_jax.ragdoll.builder import Ragdoll
from physanim_jax.train import normalizer
from physanim_jax.train.config import TrainConfig, from_dict
from physanim_jax.train.networks import Networks, make_networks


class LoadedPolicy(NamedTuple):
    """A checkpoint's policy: its config, its character (the source rig and clips as stored) and
    the ragdoll rebuilt from it, the networks and their arrays (NumPy); path: the step folder."""

    step: int
    config: TrainConfig
    character: Character
    networks: Networks
    params: Any
    normalizer: normalizer.NormalizerState
    path: Path
    ragdoll: Ragdoll

    @property
    def motions(self) -> list:
        """The clips the policy was trained on."""
        return list(self.character.motions)

    def make_env(self, motions=None):
        """The DReCon env it was trained in (its ragdoll, config and stored state machine) on
        `motions` (default: its own clips)."""
        from physanim_jax.env.drecon import DReConEnv

        motions = list(motions) if motions else self.motions
        return DReConEnv(self.ragdoll, motions, self.config.env, state_machine=self.character.state_machine)


def run_folders(folder: Path, depth: int = 3) -> list[str]:
    """The run folders (holding `checkpoints/`) under `folder`, at most `depth` levels down, as
    paths relative to it, newest first (what `evaluate runs/smoke` suggests instead)."""
    found, level = [], [folder]
    for _ in range(depth):
        level = [c for d in level for c in sorted(d.iterdir()) if c.is_dir() and not c.name.startswith(".")] if level else []
        found += [c for c in level if (c / "checkpoints").is_dir()]
        level = [c for c in level if not (c / "checkpoints").is_dir()]
    found.sort(key=lambda c: (c / "checkpoints").stat().st_mtime, reverse=True)
    return [str(c.relative_to(folder)) for c in found]


def open_checkpoints(path: str | os.PathLike) -> tuple[Checkpointer, int | None]:
    """A run folder, its `checkpoints/` folder, or one step folder inside it -> (checkpointer, step or None for the latest)."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(path, "does not exist")
    if (path / "checkpoints").is_dir():
        return Checkpointer(path / "checkpoints", read_only=True), None
    if path.name.isdigit() and (path / "state").is_dir():
        return Checkpointer(path.parent, read_only=True), int(path.name)
    if not path.is_dir() or not any(p.name.isdigit() for p in path.iterdir()):
        inside = run_folders(path) if path.is_dir() else []
        hint = f"; the run folders in it: {', '.join(inside[:5])}{', ...' if len(inside) > 5 else ''}" if inside else ""
        raise CheckpointError(path, f"not a run folder, checkpoints folder or checkpoint step{hint}")
    return Checkpointer(path, read_only=True), None


def load_policy(path: str | os.PathLike, step: int | None = None) -> LoadedPolicy:
    """The policy saved at `path` (see `open_checkpoints`), at `step` or the latest."""
    ckpt, at = open_checkpoints(path)
    if at is not None and step is not None and step != at:
        raise ValueError(f"{path} is the checkpoint of step {at}, but step {step} was asked for")
    step, config_dict, stored = ckpt.restore_metadata(step if step is not None else at)
    where = ckpt.directory / str(step)
    try:
        config = from_dict(TrainConfig, config_dict)
    except (ValueError, TypeError) as e:
        raise CheckpointError(where, f"its config is not this version's: {e}") from e
    character = Character.from_dict(stored, where)
    if character.state_machine is None and config.env.kinematic == "state_machine":
        raise CheckpointError(where, "stores no state machine: written by an earlier physanim-jax version; retrain, or read it with that version")
    ragdoll = character.ragdoll(config.ragdoll, where)
    networks = make_networks(character.observation_size, character.action_size, config.ppo)
    like = {
        "params": jax.eval_shape(networks.init, jax.random.key(0)),
        "normalizer": jax.eval_shape(lambda: normalizer.init(character.observation_size)),
    }
    step, arrays = ckpt.restore_subtree(like, step)
    return LoadedPolicy(step, config, character, networks, arrays["params"], arrays["normalizer"], where, ragdoll)

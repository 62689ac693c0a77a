"""Load a trained policy from a checkpoint and export it: `policy.onnx` plus `policy.json`."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, NamedTuple

import jax
import onnx

from physanim_jax.checkpoints import CheckpointError, Checkpointer
from physanim_jax.export.onnx_policy import policy_to_onnx
from physanim_jax.export.sidecar import make_sidecar
from physanim_jax.io import atomic_open, atomic_write_text
from physanim_jax.train import normalizer
from physanim_jax.train.config import TrainConfig, from_dict
from physanim_jax.train.networks import Networks, make_networks


class LoadedPolicy(NamedTuple):
    """A checkpoint's policy: its config and character, the networks and their arrays (NumPy)."""

    step: int
    config: TrainConfig
    character: dict
    networks: Networks
    params: Any
    normalizer: normalizer.NormalizerState
    path: Path


def open_checkpoints(path: str | os.PathLike) -> tuple[Checkpointer, int | None]:
    """A run folder, its `checkpoints/` folder, or one step folder inside it -> (checkpointer, step or None for the latest)."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(path, "does not exist")
    if (path / "checkpoints").is_dir():
        return Checkpointer(path / "checkpoints"), None
    if path.name.isdigit() and (path / "state").is_dir():
        return Checkpointer(path.parent), int(path.name)
    if not path.is_dir() or not any(p.name.isdigit() for p in path.iterdir()):
        raise CheckpointError(path, "not a run folder, checkpoints folder or checkpoint step")
    return Checkpointer(path), None


def load_policy(path: str | os.PathLike, step: int | None = None) -> LoadedPolicy:
    """The policy saved at `path` (see `open_checkpoints`), at `step` or the latest."""
    ckpt, at = open_checkpoints(path)
    step, config_dict, character = ckpt.restore_metadata(step if step is not None else at)
    try:
        config = from_dict(TrainConfig, config_dict)
    except (ValueError, TypeError) as e:
        raise CheckpointError(ckpt.directory / str(step), f"its config is not this version's: {e}") from e
    for key in ("observation_size", "action_size", "observation_layout", "rig", "motions", "ragdoll_xml"):
        if key not in character:
            raise CheckpointError(ckpt.directory / str(step), f"its character description lacks {key!r}")
    networks = make_networks(character["observation_size"], character["action_size"], config.ppo)
    like = {
        "params": jax.eval_shape(networks.init, jax.random.key(0)),
        "normalizer": jax.eval_shape(lambda: normalizer.init(character["observation_size"])),
    }
    step, arrays = ckpt.restore_subtree(like, step)
    return LoadedPolicy(step, config, character, networks, arrays["params"], arrays["normalizer"], ckpt.directory / str(step))


def export_policy(path: str | os.PathLike, out: str | os.PathLike, flavour: str = "mlagents", step: int | None = None) -> tuple[Path, Path]:
    """Write the deterministic policy as ONNX at `out` and its sidecar at `out` with `.json`;
    both atomically (an error leaves neither half-written). Returns their paths."""
    from physanim_jax.train.loop import ragdoll_from_character

    policy = load_policy(path, step)
    out = Path(out)
    if out.suffix != ".onnx":
        raise ValueError(f"{out}: the output should end in .onnx")
    model = policy_to_onnx(policy.params, policy.normalizer, policy.config.ppo, flavour, name=policy.character["rig"]["name"])
    ragdoll = ragdoll_from_character(policy.character, policy.config, where=str(policy.path))
    sidecar = make_sidecar(ragdoll, policy.character, policy.config.env, policy.config.ppo, out.name, flavour, policy.step)
    side = out.with_suffix(".json")
    with atomic_open(out, "wb") as f:
        f.write(model.SerializeToString())
    atomic_write_text(side, json.dumps(sidecar, indent=1) + "\n")
    onnx.checker.check_model(str(out))
    return out, side

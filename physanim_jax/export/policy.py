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
from physanim_jax.io import atomic_path
from physanim_jax.train import normalizer
from physanim_jax.train.config import TrainConfig, from_dict
from physanim_jax.ragdoll.builder import Ragdoll
from physanim_jax.rig.skeleton import Motion
from physanim_jax.train.loop import rebuild_character
from physanim_jax.train.networks import Networks, make_networks


class LoadedPolicy(NamedTuple):
    """A checkpoint's policy: its config and character (as stored, and rebuilt: the ragdoll, whose
    `rig` is the source rig, and the clips), the networks and their arrays (NumPy)."""

    step: int
    config: TrainConfig
    character: dict
    networks: Networks
    params: Any
    normalizer: normalizer.NormalizerState
    path: Path
    ragdoll: Ragdoll
    motions: list[Motion]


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
        raise CheckpointError(path, "not a run folder, checkpoints folder or checkpoint step")
    return Checkpointer(path, read_only=True), None


def check_character(character: dict, where: str | os.PathLike) -> None:
    """CheckpointError unless the stored character has every part and consistent sizes."""
    for key in ("observation_size", "action_size", "observation_layout", "action_names", "rig", "motions", "ragdoll_xml"):
        if key not in character:
            raise CheckpointError(where, f"its character description lacks {key!r}")
    layout = character["observation_layout"]
    covered = sum(int(r.get("size", 0)) for r in layout) if isinstance(layout, list) else -1
    if covered != character["observation_size"] or len(character["action_names"]) != character["action_size"]:
        raise CheckpointError(where, "its observation layout or action names do not match its sizes")


def load_policy(path: str | os.PathLike, step: int | None = None) -> LoadedPolicy:
    """The policy saved at `path` (see `open_checkpoints`), at `step` or the latest."""
    ckpt, at = open_checkpoints(path)
    if at is not None and step is not None and step != at:
        raise ValueError(f"{path} is the checkpoint of step {at}, but step {step} was asked for")
    step, config_dict, character = ckpt.restore_metadata(step if step is not None else at)
    try:
        config = from_dict(TrainConfig, config_dict)
    except (ValueError, TypeError) as e:
        raise CheckpointError(ckpt.directory / str(step), f"its config is not this version's: {e}") from e
    where = ckpt.directory / str(step)
    check_character(character, where)
    ragdoll, motions = rebuild_character(character, config, where)
    networks = make_networks(character["observation_size"], character["action_size"], config.ppo)
    like = {
        "params": jax.eval_shape(networks.init, jax.random.key(0)),
        "normalizer": jax.eval_shape(lambda: normalizer.init(character["observation_size"])),
    }
    step, arrays = ckpt.restore_subtree(like, step)
    return LoadedPolicy(step, config, character, networks, arrays["params"], arrays["normalizer"], where, ragdoll, motions)


def export_policy(
    path: str | os.PathLike, out: str | os.PathLike, flavour: str = "mlagents", step: int | None = None
) -> tuple[Path, Path]:
    """Write the deterministic policy as ONNX at `out` and its sidecar at `out` with `.json`;
    both atomically (an error leaves neither half-written). Returns their paths."""
    policy = load_policy(path, step)
    out = Path(out)
    if out.suffix != ".onnx":
        raise ValueError(f"{out}: the output should end in .onnx")
    model = policy_to_onnx(policy.params, policy.normalizer, policy.config.ppo, flavour, name=policy.ragdoll.rig.name)
    sidecar = make_sidecar(policy.ragdoll, policy.character, policy.config.env, policy.config.ppo, out.name, flavour, policy.step)
    side = out.with_suffix(".json")
    for target in (out, side):
        if target.is_dir():
            raise IsADirectoryError(f"{target}: is a folder")
    # Both written to temporary files first; the pair is renamed into place only when both
    # exist, so a failure never leaves a new model beside an old (or missing) sidecar.
    with atomic_path(out) as model_tmp, atomic_path(side) as side_tmp:
        Path(model_tmp).write_bytes(model.SerializeToString())
        Path(side_tmp).write_text(json.dumps(sidecar, indent=1) + "\n", encoding="utf-8")
        onnx.checker.check_model(model_tmp)
    return out, side

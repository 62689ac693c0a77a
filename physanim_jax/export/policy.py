"""Export a checkpoint's policy: `policy.onnx` plus its sidecar `policy.json`."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import onnx

from physanim_jax.export.onnx_policy import policy_to_onnx
from physanim_jax.export.sidecar import make_sidecar, onnx_metadata
from physanim_jax.export.vectors import check_steps, make_vectors
from physanim_jax.io import atomic_path
from physanim_jax.train.policy import load_policy


def export_policy(
    path: str | os.PathLike,
    out: str | os.PathLike,
    flavour: str = "mlagents",
    step: int | None = None,
    vectors: str | os.PathLike | None = None,
    vector_steps: int = 60,
) -> tuple[Path, Path]:
    """Write the deterministic policy as ONNX at `out` and its sidecar at `out` with `.json`;
    both atomically (an error leaves neither half-written). Returns their paths. `vectors`: also
    write test vectors there (`vectors.make_vectors`: `vector_steps` control steps from the first
    clip's first frame)."""
    if vectors is not None:
        check_steps(vector_steps)  # before anything is written
    policy = load_policy(path, step)
    out = Path(out)
    if out.suffix != ".onnx":
        raise ValueError(f"{out}: the output should end in .onnx")
    model = policy_to_onnx(
        policy.params, policy.normalizer, policy.config.ppo, flavour, name=policy.ragdoll.rig.name, metadata=onnx_metadata(policy.character)
    )
    data = model.SerializeToString()
    env = policy.make_env()
    sidecar = make_sidecar(env, policy.character, policy.config.ppo, out.name, hashlib.sha256(data).hexdigest(), flavour, policy.step)
    side = out.with_suffix(".json")
    for target in (out, side):
        if target.is_dir():
            raise IsADirectoryError(f"{target}: is a folder")
    # Both written to temporary files first; the pair is renamed into place only when both
    # exist, so a failure never leaves a new model beside an old (or missing) sidecar.
    with atomic_path(out) as model_tmp, atomic_path(side) as side_tmp:
        Path(model_tmp).write_bytes(data)
        Path(side_tmp).write_text(json.dumps(sidecar, indent=1) + "\n", encoding="utf-8")
        onnx.checker.check_model(model_tmp)
    if vectors is not None:
        table = make_vectors(policy, env, steps=vector_steps, model_sha256=hashlib.sha256(data).hexdigest())
        with atomic_path(vectors) as tmp:
            Path(tmp).write_text(json.dumps(table) + "\n", encoding="utf-8")
    return out, side

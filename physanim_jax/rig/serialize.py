"""`Rig` and `Motion` to and from JSON-able dicts, exactly (floats round-trip through repr).

A checkpoint stores its character this way, so `export` and `play` rebuild the ragdoll and the
reference clips without the original files.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from physanim_jax.rig.skeleton import Motion, Rig


def _plain(v: Any) -> Any:
    """JSON-able form of `source_info` values: arrays and tuples as lists, non-string dict keys tagged."""
    if isinstance(v, np.ndarray):
        return {"__array__": v.tolist(), "dtype": str(v.dtype)}
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        if all(isinstance(k, str) for k in v):
            return {k: _plain(x) for k, x in v.items()}
        return {"__items__": [[_plain(k), _plain(x)] for k, x in v.items()]}
    return v


def _unplain(v: Any) -> Any:
    if isinstance(v, list):
        return [_unplain(x) for x in v]
    if isinstance(v, dict):
        if "__array__" in v:
            return np.asarray(v["__array__"], dtype=v["dtype"])
        if "__items__" in v:
            return {_unplain(k): _unplain(x) for k, x in v["__items__"]}
        return {k: _unplain(x) for k, x in v.items()}
    return v


def rig_to_dict(rig: Rig) -> dict:
    return {
        "name": rig.name,
        "joint_names": list(rig.joint_names),
        "parents": np.asarray(rig.parents).tolist(),
        "offsets": np.asarray(rig.offsets).tolist(),
        "rest_rotations": np.asarray(rig.rest_rotations).tolist(),
        "end_sites": [[int(j), np.asarray(t).tolist()] for j, t in rig.end_sites.items()],
        "source": rig.source,
        "source_format": rig.source_format,
        "source_info": _plain(dict(rig.source_info)),
    }


def rig_from_dict(d: dict) -> Rig:
    return Rig(
        name=d["name"],
        joint_names=tuple(d["joint_names"]),
        parents=np.asarray(d["parents"], np.int64),
        offsets=np.asarray(d["offsets"], np.float64),
        rest_rotations=np.asarray(d["rest_rotations"], np.float64),
        end_sites={int(j): np.asarray(t, np.float64) for j, t in d["end_sites"]},
        source=d["source"],
        source_format=d["source_format"],
        source_info=_unplain(d["source_info"]),
    )


def motion_to_dict(motion: Motion) -> dict:
    return {
        "name": motion.name,
        "fps": float(motion.fps),
        "translations": np.asarray(motion.translations).tolist(),
        "rotations": np.asarray(motion.rotations).tolist(),
        "cyclic": bool(motion.cyclic),
        "source": motion.source,
    }


def motion_from_dict(d: dict) -> Motion:
    return Motion(
        name=d["name"],
        fps=d["fps"],
        translations=np.asarray(d["translations"], np.float64),
        rotations=np.asarray(d["rotations"], np.float64),
        cyclic=d["cyclic"],
        source=d["source"],
    )

"""Write a `PlayResult`: the simulated animation on the original rig, beside the reference.

- `.usda` / `.usdc` / `.usd`: one stage, two skeletons side by side ("simulated" first, then
  "reference"), the per-frame tracking error as the time-sampled attribute
  `physanim:tracking_error` on the simulated SkelRoot.
- `.bvh`: BVH holds one skeleton, so the simulated clip goes to OUT, the reference to
  OUT_reference.bvh, and the tracking error to OUT_tracking_error.csv.
Every file is written atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

from physanim_jax.io import atomic_write_text
from physanim_jax.retarget.play import PlayResult

USD_SUFFIXES = (".usda", ".usdc", ".usd")


def check_output(out: str | os.PathLike) -> Path:
    """`out` if its format is known and its folder exists and is writable; else ValueError/OSError
    (checked before anything is simulated, so a bad path costs nothing)."""
    out = Path(out)
    if out.suffix.lower() not in USD_SUFFIXES + (".bvh",):
        raise ValueError(f"{out}: the output must end in .bvh, {', '.join(USD_SUFFIXES)}")
    folder = out.absolute().parent
    if not folder.is_dir():
        raise FileNotFoundError(f"{out}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise PermissionError(f"{out}: folder {folder} is not writable")
    return out


def write_result(result: PlayResult, out: str | os.PathLike) -> list[Path]:
    """Write `result` at `out` (format by extension, see the module doc); the paths written."""
    out = check_output(out)
    if out.suffix.lower() in USD_SUFFIXES:
        from physanim_jax.rig.usd import save_usd

        save_usd(
            result.rig,
            {"simulated": result.simulated, "reference": result.reference},
            out,
            extra={"simulated": {"tracking_error": result.tracking_error}},
        )
        return [out]
    from physanim_jax.rig.bvh import save_bvh

    ref = out.with_name(f"{out.stem}_reference.bvh")
    csv = out.with_name(f"{out.stem}_tracking_error.csv")
    save_bvh(result.rig, result.simulated, out)
    save_bvh(result.rig, result.reference, ref)
    dt = 1.0 / result.simulated.fps
    atomic_write_text(
        csv,
        "frame,time_s,tracking_error_m\n" + "".join(f"{i},{i * dt:.6f},{e:.6f}\n" for i, e in enumerate(result.tracking_error)),
    )
    return [out, ref, csv]

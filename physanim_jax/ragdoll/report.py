"""The generator's report: the paper's table (bodies, DoF), per-joint DoF and limits, mass, N_obs."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from physanim_jax.ragdoll import dof
from physanim_jax.ragdoll.builder import Ragdoll
from physanim_jax.rig.skeleton import Motion

# DReCon's extra observations: kinematic and simulated COM velocity and their difference (9),
# desired horizontal velocity (2), two controller flags (2), horizontal velocity difference (2).
N_STATS = 15

# Table 1 of the paper we implement (Llobera, Booth, Charbonnier, MIG'21).
PAPER_TABLE = (
    ("Peng et al. 2018 (DeepMimic)", 13, 34),
    ("Bergamin et al. 2019 (DReCon)", 23, 54),
    ("Llobera et al. 2021", 22, 49),
)


def observation_size(ragdoll: Ragdoll) -> int:
    """N_obs = N_dof + N_observed_bodies * 6 * 2 + N_stats."""
    return ragdoll.num_dof + len(ragdoll.observed_bodies) * 6 * 2 + N_STATS


def format_report(ragdoll: Ragdoll, motions: Sequence[Motion], observation: tuple[str, int] | None = None) -> str:
    """A plain-text report of a generated ragdoll; `observation`: (name, size) of the env's
    observation for this ragdoll, reported beside DReCon's N_obs."""
    rig = ragdoll.rig
    frames = sum(m.num_frames for m in motions)
    lines = [
        f"Ragdoll of {rig.name!r} ({rig.source_format}, {rig.num_joints} rig joints; {len(motions)} clip(s), {frames} frames)",
        "",
        f"| {'Model':32s} | Rigid Bodies | Degrees of Freedom |",
        f"|{'-' * 34}|--------------|--------------------|",
    ]
    for name, bodies, dofs in PAPER_TABLE + (("This ragdoll", ragdoll.num_bodies, ragdoll.num_dof),):
        lines.append(f"| {name:32s} | {bodies:12d} | {dofs:18d} |")
    lines += ["", f"{'body':28s} {'part':6s} {'mass kg':>8s} {'collider':8s}  degrees of freedom (limits in degrees)"]
    for b, name in enumerate(ragdoll.body_names):
        axes = [
            f"{dof.AXIS_NAMES[a]} [{np.rad2deg(ragdoll.rom.lower[b, a]):.0f}, {np.rad2deg(ragdoll.rom.upper[b, a]):.0f}]"
            for a in range(3)
            if ragdoll.rom.kept[b, a]
        ]
        desc = "free joint (root)" if b == 0 else (", ".join(axes) or "none (welded to parent)")
        lines.append(f"{name:28s} {ragdoll.topology.part[b]:6s} {ragdoll.body_masses[b]:8.2f} {ragdoll.colliders[b].kind:8s}  {desc}")
    observed = [ragdoll.body_names[b] for b in ragdoll.observed_bodies]
    lines += [
        "",
        f"Rigid bodies: {ragdoll.num_bodies}; degrees of freedom: {ragdoll.num_dof} actuated (+6 of the root's free joint)",
        f"Total mass: {ragdoll.total_mass:.1f} kg; standing height {ragdoll.topology.height:.2f} m",
        f"Observed bodies ({len(observed)}): {', '.join(observed)}",
        f"N_obs = N_dof + N_observed_bodies * 6 * 2 + N_stats = {ragdoll.num_dof} + {len(observed)} * 12 + {N_STATS} = {observation_size(ragdoll)}",
    ]
    if observation is not None:
        lines.append(f"N_obs of the {observation[0]!r} observation (the environment's default): {observation[1]}")
    return "\n".join(lines)

"""The generator's report: the paper's table (bodies, DoF), per-joint DoF and limits, mass, N_obs."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from physanim_jax.env.config import EnvConfig
from physanim_jax.env.features import observed_body_names
from physanim_jax.env.observations import OBSERVATIONS
from physanim_jax.ragdoll import dof
from physanim_jax.ragdoll.builder import Ragdoll
from physanim_jax.rig.skeleton import Motion
from physanim_jax.rig.symmetry import Symmetry

# Table 1 of the paper we implement (Llobera, Booth, Charbonnier, MIG'21).
PAPER_TABLE = (
    ("Peng et al. 2018 (DeepMimic)", 13, 34),
    ("Bergamin et al. 2019 (DReCon)", 23, 54),
    ("Llobera et al. 2021", 22, 49),
)


def observation_size(ragdoll: Ragdoll, observation: str = "drecon", observed_bodies: Sequence[str] = ()) -> int:
    """N_obs of `observation` (`env.observations.OBSERVATIONS`) for this ragdoll observing
    `observed_bodies` (`EnvConfig.observed_bodies`; empty: the ragdoll's own), from the spec alone."""
    return OBSERVATIONS[observation].size(ragdoll.num_dof, len(observed_body_names(ragdoll, observed_bodies)))


def _size_formula(observation: str, num_dof: int, num_observed: int) -> str:
    """"a * N_dof + N_observed * b + c" with the numbers in, "a * " left out when a is 1 (the
    spec's size is linear in both counts)."""
    size = OBSERVATIONS[observation].size
    fixed = size(0, 0)
    per_hinge, per_body = size(1, 0) - fixed, size(0, 1) - fixed
    hinges = f"{num_dof}" if per_hinge == 1 else f"{per_hinge} * {num_dof}"
    return f"{hinges} + {num_observed} * {per_body} + {fixed}"


def format_report(
    ragdoll: Ragdoll,
    motions: Sequence[Motion],
    observation: str | None = None,
    observed_bodies: Sequence[str] = (),
    symmetry: Symmetry | str | None = None,
) -> str:
    """A plain-text report of a generated ragdoll, with DReCon's N_obs; `observation`: the name
    of the env's observation, whose N_obs is reported beside it; `observed_bodies`:
    `EnvConfig.observed_bodies`; `symmetry`: the rig's left/right pairs, or why it has none (a
    line of its own), None: no such line."""
    rig = ragdoll.rig
    frames = sum(m.num_frames for m in motions)
    lines = [
        f"Ragdoll of {rig.name!r} ({rig.source_format}, {rig.num_joints} rig joints; {len(motions)} clip(s), {frames} frames)",
        *([] if symmetry is None else [f"Symmetry: {symmetry if isinstance(symmetry, str) else symmetry.describe()}"]),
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
    observed = observed_body_names(ragdoll, observed_bodies)
    drecon = observation_size(ragdoll, "drecon", observed)
    lines += [
        "",
        f"Rigid bodies: {ragdoll.num_bodies}; degrees of freedom: {ragdoll.num_dof} actuated (+6 of the root's free joint)",
        f"Total mass: {ragdoll.total_mass:.1f} kg; standing height {ragdoll.topology.height:.2f} m",
        f"Observed bodies ({len(observed)}): {', '.join(observed)}",
        # The paper's formula, its numbers from the "drecon" spec (N_stats: the COM velocities and
        # their difference, desired velocity, controller flags, horizontal velocity difference).
        f"N_obs = N_dof + N_observed_bodies * 6 * 2 + N_stats = {_size_formula('drecon', ragdoll.num_dof, len(observed))} = {drecon}",
    ]
    if observation is not None:
        default = " (the environment's default)" if observation == EnvConfig.observation else ""
        size = observation_size(ragdoll, observation, observed)
        formula = _size_formula(observation, ragdoll.num_dof, len(observed))
        lines.append(f"N_obs of the {observation!r} observation{default}: {size} = {formula}")
    return "\n".join(lines)

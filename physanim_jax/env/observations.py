"""Observations as data: each a sequence of named terms, from which one set of generic functions
builds the vector, its layout (the named slices the export writes beside the policy) and its size.

"drecon" (DReCon's), N_obs = N_dof + 15 + 12 * N_observed, in this order:
  kinematic COM velocity (3), simulated COM velocity (3), their difference (3), desired
  horizontal velocity (2), two controller flags (2), horizontal velocity difference (2);
  per observed body: simulated position (3) and velocity (3), reference minus simulated
  position (3) and velocity (3); the previous smoothed actions (N_dof).
Each character's quantities are in its own character frame (origin at its centre of mass,
axes rotated by its heading only).

"drecon_pose" appends the simulated ragdoll's own pose, which DReCon's six bodies leave the
policy to infer: the world up axis in the root's frame (3), the root height (1), the root's
angular velocity (3, character frame), hinge angles and velocities (N_dof each), reference
minus simulated hinge angles (N_dof), and where the reference is: its centre of mass in the
simulated character's frame (3) and the heading difference as (sin, cos) (2); so
N_obs = 4 N_dof + 27 + 12 N_observed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp

from physanim_jax.env.features import BodyTables, Features, to_character_frame
from physanim_jax.kinematic.clips import NUM_FLAGS


class Inputs(NamedTuple):
    """What a term reads: the body tables, both characters' features, the kinematic
    controller's desired horizontal velocity [2] (world) and flags [2], and the previous
    smoothed action [N_act]."""

    tables: BodyTables
    sim: Features
    ref: Features
    desired_velocity: jax.Array
    flags: jax.Array
    prev_action: jax.Array


PER_HINGE = "per_hinge"
"""A term's size when it holds one value per hinge (N_dof)."""

FRAMES = {
    "character": "the row's character's own character frame (origin at its centre of mass, axes rotated by its heading"
    " only): the simulated character's quantities in the simulated frame, the reference's in the reference frame;"
    " a difference subtracts the two, each in its own frame",
    "simulated_character": "the simulated character's character frame, whichever character the quantity belongs to",
    "root": "the simulated root body's frame (its world rotation R_root, no translation)",
    "world": "the world frame (+Z up, metres)",
    "joint": "per hinge, in action.layout order: the joint's own coordinate (radians, rad/s about axis_in_body_frame)",
    "action": "per hinge, in action.layout order: the smoothed action's units ([-1, 1])",
    "sin_cos": "an angle d as (sin d, cos d)",
}
"""What each observation row's `frame` means (`Term.frame`); the sidecar states it."""


class Term(NamedTuple):
    """One named slice: `fn(inputs) -> [size]` (inside `PerBody`: `[N_observed, size]`).

    size: an int, or PER_HINGE; source: "simulated", "reference_minus_simulated", or None for
    the terms whose layout rows have never carried one (the sidecar's rows stay as they were);
    frame: the frame its vectors are in; definition: what it is, in terms of the sidecar's
    observation.quantities (its observation.definitions, for an engine to re-implement)."""

    name: str
    size: int | str
    source: str | None
    frame: str
    fn: Callable[[Inputs], jax.Array]
    definition: str


class PerBody(NamedTuple):
    """Terms of every observed body, body by body: the vector holds the first body's terms in
    order, then the second's, and so on; each row is named "<body>/<term>"."""

    terms: tuple[Term, ...]


def _term_size(term: Term, num_dof: int) -> int:
    return num_dof if term.size == PER_HINGE else int(term.size)


def _row(name: str, start: int, size: int, body: str | None, term: Term, per_body: bool) -> dict:
    """A layout row, its keys in the order the sidecar has always written them."""
    row = {"name": name, "start": start, "size": size, "body": body}
    if per_body:
        row["quantity"] = term.name
    if term.source is not None:
        row["source"] = term.source
    row["frame"] = term.frame
    return row


@dataclasses.dataclass(frozen=True)
class Observation:
    """An observation spec: its terms, in vector order. `observe` builds the vector, `layout`
    its rows (name, start, size, body, frame, and quantity / source where they apply), `size`
    its length; all three read only `terms`."""

    terms: tuple[Term | PerBody, ...]

    def size(self, num_dof: int, num_observed: int) -> int:
        """N_obs for a ragdoll of `num_dof` hinges observing `num_observed` bodies (no env needed)."""
        total = 0
        for t in self.terms:
            if isinstance(t, PerBody):
                total += num_observed * sum(_term_size(q, num_dof) for q in t.terms)
            else:
                total += _term_size(t, num_dof)
        return total

    def layout(self, body_names: Sequence[str], num_actions: int) -> list[dict]:
        """The vector as a list of named slices, for the observed bodies `body_names` and
        N_dof = `num_actions` (one action per hinge)."""
        rows, start = [], 0
        for t in self.terms:
            named = [(body, q) for body in body_names for q in t.terms] if isinstance(t, PerBody) else [(None, t)]
            for body, term in named:
                size = _term_size(term, num_actions)
                rows.append(_row(term.name if body is None else f"{body}/{term.name}", start, size, body, term, body is not None))
                start += size
        return rows

    def observe(self, tables: BodyTables, sim: Features, ref: Features, desired_velocity: jax.Array, flags: jax.Array, prev_action: jax.Array) -> jax.Array:
        """The observation [N_obs] (see the module doc). `desired_velocity` is horizontal, world.

        Each term's value is checked against its declared size while tracing, so the vector
        and `layout` cannot drift apart."""
        x = Inputs(tables, sim, ref, desired_velocity, flags, prev_action)
        num_dof, num_observed = tables.qpos_adr.shape[0], tables.observed.shape[0]
        parts = []
        for t in self.terms:
            if isinstance(t, PerBody):
                values = [_checked(q, q.fn(x), (num_observed, _term_size(q, num_dof))) for q in t.terms]
                parts.append(jnp.concatenate(values, axis=-1).reshape(-1))
            else:
                parts.append(_checked(t, t.fn(x), (_term_size(t, num_dof),)))
        return jnp.concatenate(parts)

    def term(self, name: str) -> Term:
        """The term called `name` (a `PerBody` term by its own name, e.g. "position")."""
        for t in self.terms:
            for term in t.terms if isinstance(t, PerBody) else (t,):
                if term.name == name:
                    return term
        raise KeyError(f"no observation term {name!r}")


def _checked(term: Term, value: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    if value.shape != shape:
        raise ValueError(f"observation term {term.name!r} computed shape {value.shape}, its spec says {shape}")
    return value


# ----- The terms -----


def _velocity(f: Features, v: jax.Array) -> jax.Array:
    return to_character_frame(f, v, positions=False)


def _com_velocity(f: Features) -> jax.Array:
    return _velocity(f, f.com_vel)


def _desired(x: Inputs) -> jax.Array:
    """The desired horizontal velocity in the reference's character frame [2]."""
    return _velocity(x.ref, jnp.concatenate([x.desired_velocity, jnp.zeros(1)]))[:2]


def _body_positions(f: Features, x: Inputs) -> jax.Array:
    return to_character_frame(f, f.body_pos[x.tables.observed], positions=True)


def _body_velocities(f: Features, x: Inputs) -> jax.Array:
    return _velocity(f, f.body_vel[x.tables.observed])


def _difference(quantity: Callable[[Features, Inputs], jax.Array]) -> Callable[[Inputs], jax.Array]:
    """Reference minus simulated, each in its own character frame."""
    return lambda x: quantity(x.ref, x) - quantity(x.sim, x)


def _heading_difference(x: Inputs) -> jax.Array:
    d = x.ref.heading - x.sim.heading
    return jnp.stack([jnp.sin(d), jnp.cos(d)])


SIM, REF_MINUS_SIM = "simulated", "reference_minus_simulated"

DRECON_TERMS = (
    # DReCon's shared quantities carry no source in their rows (they never have).
    Term("kinematic_com_velocity", 3, None, "character", lambda x: _com_velocity(x.ref), "reference com_velocity in the reference character frame"),
    Term("simulated_com_velocity", 3, None, "character", lambda x: _com_velocity(x.sim), "simulated com_velocity in the simulated character frame"),
    Term("com_velocity_difference", 3, None, "character", lambda x: _com_velocity(x.ref) - _com_velocity(x.sim), "kinematic_com_velocity - simulated_com_velocity"),
    Term("desired_horizontal_velocity", 2, None, "character", _desired, "(Y(ref heading)^T [desired_velocity, 0])[0:2]"),
    Term("controller_flags", NUM_FLAGS, None, "character", lambda x: x.flags, "controller_flags"),
    Term("horizontal_velocity_difference", 2, None, "character", lambda x: _desired(x) - _com_velocity(x.sim)[:2], "desired_horizontal_velocity - simulated_com_velocity[0:2]"),
    PerBody((
        Term("position", 3, SIM, "character", lambda x: _body_positions(x.sim, x), "the body's body_position in the simulated character frame"),
        Term("velocity", 3, SIM, "character", lambda x: _body_velocities(x.sim, x), "the body's body_velocity in the simulated character frame"),
        Term("position_difference", 3, REF_MINUS_SIM, "character", _difference(_body_positions), "reference body_position in the reference frame - simulated body_position in the simulated frame"),
        Term("velocity_difference", 3, REF_MINUS_SIM, "character", _difference(_body_velocities), "reference body_velocity in the reference frame - simulated body_velocity in the simulated frame"),
    )),
    Term("previous_smoothed_actions", PER_HINGE, None, "action", lambda x: x.prev_action, "y, the smoothed action just applied (at the start: action.initial_action)"),
)  # fmt: skip

POSE_TERMS = (
    Term("simulated_root_up", 3, SIM, "root", lambda x: x.sim.local_rot[0][2], "R_root^T [0, 0, 1] (world up in the simulated root's frame)"),  # world z in the root's frame: R^T e_z
    Term("simulated_root_height", 1, SIM, "world", lambda x: x.sim.body_pos[0, 2:3], "simulated root body_position z"),
    Term("simulated_root_angular_velocity", 3, SIM, "character", lambda x: _velocity(x.sim, x.sim.root_ang_vel), "simulated root_angular_velocity, rotated by Y(sim heading)^T"),
    Term("simulated_hinge_angles", PER_HINGE, SIM, "joint", lambda x: x.sim.hinge_pos, "simulated hinge_angles"),
    Term("simulated_hinge_velocities", PER_HINGE, SIM, "joint", lambda x: x.sim.hinge_vel, "simulated hinge_velocities"),
    Term("hinge_angle_difference", PER_HINGE, REF_MINUS_SIM, "joint", lambda x: x.ref.hinge_pos - x.sim.hinge_pos, "reference hinge_angles - simulated hinge_angles"),
    # DReCon's differences compare each character in its own frame, which hides how far the
    # reference has walked away; these two say it, so the policy can close the gap.
    Term("reference_com_offset", 3, REF_MINUS_SIM, "simulated_character", lambda x: to_character_frame(x.sim, x.ref.com, positions=True), "Y(sim heading)^T (reference com - simulated com)"),
    Term("heading_difference", 2, REF_MINUS_SIM, "sin_cos", _heading_difference, "[sin d, cos d], d = reference heading - simulated heading"),
)  # fmt: skip

OBSERVATIONS = {"drecon": Observation(DRECON_TERMS), "drecon_pose": Observation(DRECON_TERMS + POSE_TERMS)}


def definitions() -> dict[str, str]:
    """Every term's definition by name (a per-body term by its quantity's name), in the order
    the observations list them: the sidecar's observation.definitions."""
    out = {}
    for observation in OBSERVATIONS.values():
        for t in observation.terms:
            out |= {q.name: q.definition for q in (t.terms if isinstance(t, PerBody) else (t,))}
    return out

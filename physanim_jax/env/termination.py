"""Episode ends, each a named flag; chosen by `EnvConfig.termination`.

Terminations (failures: the value function bootstraps nothing after them) are kept apart from
truncations (the clip ended or the time limit hit: a learner bootstraps through them).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def drecon_termination(head_distance: jax.Array, finite: jax.Array, clip_ended: jax.Array, step: jax.Array, max_head_distance: jax.Array | float, episode_steps: int) -> tuple[dict, dict]:
    """(terminations, truncations), each a dict of named boolean flags; `finite` is False when
    the simulation diverged (see `Physics.diverged`); `max_head_distance` may change with the
    state (wider after a push: `EnvConfig.pushed_head_distance`)."""
    terminated = {"head_distance": head_distance > max_head_distance, "diverged": ~finite}
    truncated = {"clip_end": clip_ended, "time_limit": step >= episode_steps}
    return terminated, truncated


def any_flag(flags: dict) -> jax.Array:
    """Whether any flag of a dict is set."""
    return jnp.any(jnp.stack(list(flags.values())))


TERMINATIONS = {"drecon": drecon_termination}

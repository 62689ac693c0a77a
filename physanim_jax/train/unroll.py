"""The one rollout scan: a policy acting in an env for a number of control steps (Brax's
`generate_unroll`), read by PPO's rollout, the evaluations, `play` and the test vectors.

Each caller says what differs: how an action is chosen (`policy`), how a step is taken
(`step`: batched or not, pushes, joystick inputs), and what is kept of each step (`record`,
which may also carry running totals such as returns or whether an episode is still alive).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax


class Step(NamedTuple):
    """One control step as `unroll` hands it to `record`: the state the action was taken in,
    the action, what the policy said beside it (`extras`: e.g. its distribution), the state the
    step led to."""

    state: Any
    action: jax.Array
    extras: Any
    next: Any


def keep(totals: Any, step: Step) -> tuple[Any, Step]:
    """The default `record`: every step as it is, no totals."""
    return totals, step


def unroll(
    step: Callable[[Any, jax.Array, Any], Any],
    policy: Callable[[jax.Array, Any], tuple[jax.Array, Any]],
    state: Any,
    xs: tuple[Any, Any] = (None, None),
    length: int | None = None,
    record: Callable[[Any, Step], tuple[Any, Any]] = keep,
    totals: Any = None,
) -> tuple[Any, Any, Any]:
    """`length` control steps from `state` under `jax.lax.scan` (pure, jittable).

    Each step: `action, extras = policy(state.obs, policy_x)`; `next = step(state, action,
    step_x)`; `totals, out = record(totals, Step(state, action, extras, next))`, where
    `(policy_x, step_x)` is that step's slice of `xs` (per-step keys, pushes, joystick inputs;
    None where there are none). Returns (the last state, the totals, every `out` stacked)."""

    def one(carry, x):
        state, totals = carry
        action, extras = policy(state.obs, x[0])
        nxt = step(state, action, x[1])
        totals, out = record(totals, Step(state, action, extras, nxt))
        return (nxt, totals), out

    (state, totals), outs = jax.lax.scan(one, (state, totals), xs, length)
    return state, totals, outs

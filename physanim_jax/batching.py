"""Work that only some rows of a batch need, done for those rows alone.

Under `vmap` a `lax.cond` whose predicate differs across the batch becomes a select: both
branches run for every row. An env that resets when its episode ends, or a motion-matching
search due every few steps, would pay for the reset or the search on every row and every
step. `where_due` keeps the per-row code unbatched (a `cond`) and gives it a batch rule that
gathers the due rows, runs the work on those, and scatters the results back; when more rows
are due than the gathered batch holds, every row runs, so the result never depends on how many
were due.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap


def _like(value: Any, shapes: Any) -> Any:
    """`value` cast to the dtypes of `shapes` (a cond's branches must agree exactly, weak types too)."""

    def cast(v, s):
        if jax.dtypes.issubdtype(s.dtype, jax.dtypes.prng_key):
            return v
        return jnp.asarray(v, s.dtype)

    return jax.tree.map(cast, value, shapes)


def _broadcast(tree: Any, batched: Any, size: int) -> Any:
    return jax.tree.map(lambda a, b: a if b else jnp.broadcast_to(a, (size, *jnp.shape(a))), tree, batched)


def _select(due: jax.Array, new: Any, old: Any) -> Any:
    return jax.tree.map(lambda n, o: jnp.where(jnp.reshape(due, due.shape + (1,) * (n.ndim - 1)), n, o), new, old)


def where_due(due: jax.Array, fn: Callable[..., Any], args: tuple, otherwise: Any, share: float) -> Any:
    """`fn(*args)` where `due` (a bool scalar per row), else `otherwise` (a pytree shaped like
    fn's result). Unbatched: a `lax.cond`. Under `vmap`: fn runs on the first
    `ceil(share * batch)` due rows, gathered, and on every row (then a select) when more are due.
    The values are those of computing every row and selecting, row by row; `fn` must close over
    constants only (its inputs go through `args`)."""
    shapes = jax.eval_shape(fn, *args)
    otherwise = _like(otherwise, shapes)

    @custom_vmap
    def run(due, args, otherwise):
        return jax.lax.cond(due, lambda: _like(fn(*args), shapes), lambda: otherwise)

    @run.def_vmap
    def rule(size, in_batched, due, args, otherwise):
        due_batched, args_batched, otherwise_batched = in_batched
        args = _broadcast(args, args_batched, size)
        otherwise = _broadcast(otherwise, otherwise_batched, size)
        every = jax.vmap(fn)

        def dense():
            return _select(due, _like(every(*args), otherwise), otherwise)

        if not due_batched:  # one decision for the whole batch
            out = jax.lax.cond(due, lambda: _like(every(*args), otherwise), lambda: otherwise)
            return out, jax.tree.map(lambda _: True, out)
        capacity = max(1, math.ceil(share * size))

        def sparse():
            # The due rows in order, padded with an out-of-range row whose result is dropped.
            rows = jnp.nonzero(due, size=capacity, fill_value=size)[0]
            picked = jax.tree.map(lambda a: a[jnp.minimum(rows, size - 1)], args)
            out = _like(every(*picked), otherwise)
            return jax.tree.map(lambda o, a: a.at[rows].set(o, mode="drop"), out, otherwise)

        out = dense() if capacity >= size else jax.lax.cond(jnp.sum(due) <= capacity, sparse, dense)
        return out, jax.tree.map(lambda _: True, out)

    return run(due, args, otherwise)

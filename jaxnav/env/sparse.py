"""An expensive per-row function computed only for the rows of a batch that need it.

A vmapped function costs as much for the rows whose result is thrown away as for the others. Where few
rows of a large batch need it (the environments whose episode just ended; the agent-obstacle pairs
close enough to touch) `update_where` gathers those rows, `size` at a time, and scatters the results
back: each row gets exactly what the function gives it, and a step where many rows need it takes more
rounds rather than a wrong answer.
"""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp


def first_rows(mask: jax.Array, size: int) -> jax.Array:
    """int32[size]: the first `size` indices where `mask` is set, in order, then n (= `jnp.nonzero(mask,
    size=size, fill_value=n)[0]`): the k-th set row is where the running count of set rows first
    reaches k. The count is a `lax.associative_scan` and the search a binary one, faster than `nonzero`
    on XLA:CPU (docs/speed.md#design-choices-measured)."""
    count = jax.lax.associative_scan(jnp.add, mask.astype(jnp.int32))
    return jnp.searchsorted(count, jnp.arange(1, size + 1, dtype=jnp.int32), side="left").astype(jnp.int32)


def update_where(mask: jax.Array, fn: Callable, out, size: int):
    """`out` (a pytree of leaves [n, ...]) with each row i where `mask[i]` replaced by `fn`'s result
    for it. `fn(rows)` maps row indices int32[size] to leaves [size, ...] like `out`'s; it is called on
    at most `size` rows at a time (the unused slots of a round repeat row n - 1 and are dropped)."""
    n = mask.shape[0]

    def some(carry):
        out, left = carry
        idx = first_rows(left, size)  # n marks an empty slot
        new = fn(jnp.minimum(idx, n - 1))
        out = jax.tree_util.tree_map(lambda o, f: o.at[idx].set(f, mode="drop"), out, new)
        return out, left.at[idx].set(False, mode="drop")

    return jax.lax.while_loop(lambda c: jnp.any(c[1]), some, (out, mask))[0]

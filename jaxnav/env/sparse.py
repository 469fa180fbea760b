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
    size=size, fill_value=n)[0]`).

    The mask is packed 32 rows to a word; a running count of the words' set bits (a
    `lax.associative_scan`, 32 times shorter than one over the rows) and a binary search find the word
    holding the k-th set row, and `nth_bit` the row within it: about twice as fast on XLA:CPU as the
    same search over the rows' own running count, itself faster than `nonzero` (docs/speed.md)."""
    n = mask.shape[0]
    bits = jnp.pad(mask, (0, -n % 32)).reshape(-1, 32).astype(jnp.uint32)
    words = jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=1, dtype=jnp.uint32)  # distinct bits: an OR
    count = jax.lax.associative_scan(jnp.add, jax.lax.population_count(words).astype(jnp.int32))
    k = jnp.arange(1, size + 1, dtype=jnp.int32)
    w = jnp.searchsorted(count, k, side="left").astype(jnp.int32)  # len(words): fewer than k rows are set
    wc = jnp.minimum(w, words.shape[0] - 1)
    rank = k - jnp.where(wc > 0, count[jnp.maximum(wc - 1, 0)], 0)
    return jnp.where(w < words.shape[0], wc * 32 + nth_bit(words[wc], rank), n).astype(jnp.int32)


def nth_bit(word: jax.Array, rank: jax.Array) -> jax.Array:
    """The position of the `rank`-th (from 1) set bit of each uint32 `word`, by halving: where the lower
    half holds fewer than `rank` set bits, the bit is in the upper half."""
    pos = jnp.zeros_like(rank)
    for width in (16, 8, 4, 2, 1):
        low = jax.lax.population_count(word & jnp.uint32((1 << width) - 1)).astype(jnp.int32)
        high = rank > low
        rank = jnp.where(high, rank - low, rank)
        word = jnp.where(high, word >> width, word)
        pos = pos + jnp.where(high, width, 0)
    return pos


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

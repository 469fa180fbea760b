"""Geodesic (shortest-path) distance fields in JAX, for guidance that does not get trapped.

`distance_field(blocked, goal)` is the length of the shortest 8-connected path from every cell centre to
the goal cell's centre, never cutting a corner (the collision rule), by wavefront relaxation in a
`lax.while_loop`; it is jit- and vmap-able (vmap over goals builds a table of fields at once).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

SQRT2 = 2.0**0.5
MOVES = ((-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
         (-1, -1, SQRT2), (-1, 1, SQRT2), (1, -1, SQRT2), (1, 1, SQRT2))


def _shift(x: jax.Array, di: int, dj: int, fill) -> jax.Array:
    """out[i, j] = x[i + di, j + dj], `fill` outside."""
    h, w = x.shape
    p = jnp.pad(x, 1, constant_values=fill)
    return jax.lax.dynamic_slice(p, (1 + di, 1 + dj), (h, w))


def move_masks(blocked: jax.Array) -> jax.Array:
    """bool[8, H, W]: whether the move MOVES[k] from cell (i, j) is allowed (both cells free, and for a
    diagonal both orthogonal neighbours free too)."""
    free = ~blocked
    masks = []
    for di, dj, _ in MOVES:
        ok = free & _shift(free, di, dj, False)
        if di and dj:
            ok &= _shift(free, di, 0, False) & _shift(free, 0, dj, False)
        masks.append(ok)
    return jnp.stack(masks)


def distance_field(blocked: jax.Array, goal: jax.Array) -> jax.Array:
    """float32[H, W] shortest-path distance to the cell `goal` (int32[2]); inf where blocked or unreachable."""
    h, w = blocked.shape
    masks = move_masks(blocked)
    cost = jnp.array([c for _, _, c in MOVES], jnp.float32)
    start = jnp.full((h, w), jnp.inf, jnp.float32).at[goal[0], goal[1]].set(0.0)
    start = jnp.where(blocked, jnp.inf, start)

    def relax(d: jax.Array) -> jax.Array:
        cand = jnp.stack([_shift(d, di, dj, jnp.inf) for di, dj, _ in MOVES]) + cost[:, None, None]
        return jnp.minimum(d, jnp.min(jnp.where(masks, cand, jnp.inf), axis=0))

    def body(c):
        d, _ = c
        new = relax(d)
        return new, jnp.any(new < d)

    d, _ = jax.lax.while_loop(lambda c: c[1], body, (start, jnp.bool_(True)))
    return d

"""A 2-D lidar as small pure JAX functions: exact ray casting through the grid and against moving discs.

Beam b of B leaves the robot's centre at angle heading + 2 pi b / B (headings as in `jaxnav.env.drive`;
a holonomic robot's heading is 0). Against the walls a beam is the segment from the centre to its full
range. The cells it enters are those beyond its crossings of the grid lines; within range R it crosses
at most ceil(R) + 1 lines of each axis, at times known in closed form, so `wall_hits` computes every
crossing at once and takes the first into a blocked cell: the DDA traversal's answer (`trace`, the
`physics.sweep` loop the point agent's motion uses) without its data-dependent loop, several times
faster batched (docs/speed.md). Against a disc a beam meets the first root of a quadratic. A reading is
the nearest of those distances over the range, so 1 means nothing in reach.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jaxnav.env import physics


def directions(heading: jax.Array, beams: int) -> jax.Array:
    """float32[B, 2]: the beams' unit vectors (row, col), the first along the heading."""
    a = heading + jnp.arange(beams, dtype=jnp.float32) * (2 * jnp.pi / beams)
    return jnp.stack([jnp.sin(a), jnp.cos(a)], axis=1)


def trace(occ: jax.Array, p: jax.Array, dirs: jax.Array, max_range) -> jax.Array:
    """`wall_hits` by the DDA loop (`physics.sweep`), one cell per iteration: the reference."""
    t = jax.vmap(lambda u: physics.sweep(occ, p, u * max_range)[0])(dirs)
    return t * max_range


def crossings_hit(occ: jax.Array, p: jax.Array, u: jax.Array, max_range: float) -> jax.Array:
    """The first distance along unit direction u at which the ray from p enters a blocked cell (max_range
    if none): every crossing of a row line and of a column line within range, each with the cell beyond."""
    n = int(math.ceil(max_range)) + 1  # grid lines of one axis a segment of this length can cross
    k = jnp.arange(n, dtype=jnp.float32)
    best = jnp.float32(max_range)
    for a in (0, 1):
        b = 1 - a
        fwd = u[a] > 0
        line = jnp.where(fwd, jnp.floor(p[a]) + 1 + k, jnp.floor(p[a]) - k)  # the lines met, in order
        safe = jnp.where(u[a] == 0, 1.0, u[a])
        t = jnp.where(u[a] == 0, jnp.inf, (line - p[a]) / safe)  # distance to each line
        across = jnp.floor(p[b] + t * u[b])
        cell_a = jnp.where(fwd, line, line - 1)
        cell = jnp.stack([cell_a, across] if a == 0 else [across, cell_a], axis=-1).astype(jnp.int32)
        blocked = jax.vmap(physics.is_blocked, (None, 0))(occ, cell)
        best = jnp.minimum(best, jnp.min(jnp.where(blocked & (t <= max_range), t, jnp.inf)))
    return best


def wall_hits(occ: jax.Array, p: jax.Array, dirs: jax.Array, max_range: float) -> jax.Array:
    """float32[B]: distance from p along each beam to the first blocked cell, at most `max_range`."""
    return jax.vmap(crossings_hit, (None, None, 0, None))(occ, p, dirs, max_range)


def disc_hits(p: jax.Array, dirs: jax.Array, centres: jax.Array, radius) -> jax.Array:
    """float32[B]: distance from p along each beam to the nearest disc (inf where none; 0 from inside one)."""
    d = p - centres  # [K, 2]
    b = dirs @ d.T  # [B, K], u . (p - c)
    q = jnp.sum(d * d, axis=1) - radius * radius  # [K]
    disc = b * b - q
    t = -b - jnp.sqrt(jnp.maximum(disc, 0.0))
    t = jnp.where(q <= 0, 0.0, jnp.where((disc >= 0) & (t >= 0), t, jnp.inf))
    return jnp.min(t, axis=1, initial=jnp.inf)


def scan(occ: jax.Array, p: jax.Array, heading: jax.Array, beams: int, max_range: float, frames: tuple = (),
         radius=1.0) -> jax.Array:
    """The readings in (0, 1], distance / range: float32[B] against the walls; with `frames` (disc centres
    [K, 2] each, e.g. now and one step earlier) float32[B, len(frames)], the walls cast once for all."""
    dirs = directions(heading, beams)
    walls = wall_hits(occ, p, dirs, max_range)
    if not frames:
        return walls / max_range
    return jnp.stack([jnp.minimum(walls, disc_hits(p, dirs, c, radius)) for c in frames], axis=-1) / max_range

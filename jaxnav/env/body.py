"""A disc-shaped body against the grid, exact over the step: small pure JAX functions.

The body of radius r touches a blocked cell when its centre comes within r of the cell's square. The
centre is therefore tested against every blocked square near it *inflated* by r, a rounded square: two
rectangles (the square grown by r along one axis each) and four quarter discs at its corners. A centre
moving at constant velocity enters such a shape at the earliest of its entry times into the six
pieces: a slab test for each rectangle, a quadratic for each disc. The minimum over the squares within
reach of the step is the exact time of first contact (`contact`); `move` stops the body there and lets
it slide along the wall (the velocity's component into the wall removed), as the point agent does.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jaxnav.env import physics

PUSH = 1e-3  # a body stopped at a wall is placed this far clear of it along the contact normal (undoes rounding)
FREE_MARGIN = 1e-2  # cells of slack in `far_from_walls`' bound, far above float32 rounding


def reach(radius: float, speed: float = 1.0) -> int:
    """Cells around the centre's cell whose squares a step of length up to `speed * sqrt 2` can bring within
    `radius` of the centre: a square m cells away on an axis is at least m - 1 away from any point of the
    cell, so m - 1 < radius + length is needed."""
    return int(math.ceil(radius + speed * math.sqrt(2.0)))


def window(occ: jax.Array, p: jax.Array, k: int) -> tuple[jax.Array, jax.Array]:
    """The (2k + 1)^2 cells around p's cell: their first corners float32[n, 2] and blockedness bool[n]."""
    base = jnp.floor(p).astype(jnp.int32)
    off = jnp.arange(-k, k + 1, dtype=jnp.int32)
    cells = base + jnp.stack(jnp.meshgrid(off, off, indexing="ij"), -1).reshape(-1, 2)
    return cells.astype(jnp.float32), jax.vmap(physics.is_blocked, (None, 0))(occ, cells)


def box_entry(p: jax.Array, v: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Earliest t >= 0 at which p + t v lies in the box [lo, hi] (inf if never; 0 if it starts inside)."""
    safe = jnp.where(v == 0, 1.0, v)
    t0, t1 = (lo - p) / safe, (hi - p) / safe
    near = jnp.where(v == 0, jnp.where((p >= lo) & (p <= hi), -jnp.inf, jnp.inf), jnp.minimum(t0, t1))
    far = jnp.where(v == 0, jnp.where((p >= lo) & (p <= hi), jnp.inf, -jnp.inf), jnp.maximum(t0, t1))
    t_in, t_out = jnp.max(near), jnp.min(far)
    return jnp.where((t_in <= t_out) & (t_out >= 0), jnp.maximum(t_in, 0.0), jnp.inf)


def disc_entry(p: jax.Array, v: jax.Array, c: jax.Array, r: jax.Array) -> jax.Array:
    """Earliest t >= 0 at which p + t v lies within r of c (inf if never; 0 if it starts inside)."""
    d = p - c
    a = jnp.sum(v * v)
    b = jnp.sum(d * v)
    q = jnp.sum(d * d) - r * r
    disc = b * b - a * q
    t = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.maximum(a, 1e-30)
    enters = (a > 0) & (disc >= 0) & (b < 0)  # outside, it comes closer and the line meets the disc
    return jnp.where(q <= 0, 0.0, jnp.where(enters, t, jnp.inf))


def square_entry(p: jax.Array, v: jax.Array, corner: jax.Array, r: jax.Array) -> jax.Array:
    """Earliest t >= 0 at which p + t v comes within r of the unit square whose first corner is `corner`:
    the entry into its rounded square (inf if never). A centre already that close counts only while it
    moves closer (the distance to a convex set is convex along a line, so moving away it never returns)."""
    lo, hi = corner, corner + 1.0
    grow_r = jnp.array([r, 0.0])
    grow_c = jnp.array([0.0, r])
    ends = lo + jnp.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]])  # the square's corners
    t = jnp.minimum(box_entry(p, v, lo - grow_r, hi + grow_r), box_entry(p, v, lo - grow_c, hi + grow_c))
    t = jnp.minimum(t, jnp.min(jax.vmap(disc_entry, (None, None, 0, None))(p, v, ends, r)))
    gap = p - jnp.clip(p, lo, hi)  # from the square's nearest point to the centre
    inside = jnp.sum(gap * gap) <= r * r
    return jnp.where(inside, jnp.where(jnp.sum(gap * v) < 0, 0.0, jnp.inf), t)


def contact(occ: jax.Array, p: jax.Array, v: jax.Array, radius: float, k: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The first contact of the body moving from p by v over the step with the blocked cells within `k`
    cells of p's: (time in [0, 1], outward unit normal of the touched square there, whether it touches)."""
    corners, blocked = window(occ, p, k)
    r = jnp.float32(radius)
    t = jax.vmap(square_entry, (None, None, 0, None))(p, v, corners, r)
    t = jnp.where(blocked, t, jnp.inf)
    i = jnp.argmin(t)
    hit = t[i] <= 1.0
    tc = jnp.where(hit, t[i], 1.0)
    q = p + tc * v
    gap = q - jnp.clip(q, corners[i], corners[i] + 1.0)
    n = gap / jnp.maximum(jnp.linalg.norm(gap), 1e-12)
    return tc, jnp.where(hit, n, 0.0), hit


def stop(p: jax.Array, v: jax.Array, t: jax.Array, n: jax.Array, hit: jax.Array) -> jax.Array:
    """Where a body moving from p by v stops at time t: on contact, pushed `PUSH` clear along the normal."""
    return p + t * v + jnp.where(hit, PUSH, 0.0) * n


def timed_move(occ: jax.Array, p: jax.Array, v: jax.Array, radius: float):
    """The body's move by v, sliding along walls: (new centre, bend, contact, times float32[4], points
    float32[4, 2]), the motion piecewise linear in time as `physics.timed_move` gives the point's."""
    k = reach(radius)
    t1, n1, hit1 = contact(occ, p, v, radius, k)
    p1 = stop(p, v, t1, n1, hit1)
    rest = (1.0 - t1) * v
    rest = jnp.where(hit1, rest - jnp.minimum(jnp.dot(rest, n1), 0.0) * n1, 0.0)  # slide: drop the part into the wall
    t2, n2, hit2 = contact(occ, p1, rest, radius, k)
    p2 = stop(p1, rest, t2, n2, hit2)
    times = jnp.stack([0.0, t1, t1 + (1.0 - t1) * t2, 1.0])
    return p2, p1, hit1 | hit2, times, jnp.stack([p, p1, p2, p2])


def far_from_walls(wall_dist: jax.Array, p: jax.Array, v: jax.Array, radius: float) -> jax.Array:
    """Whether the whole move p -> p + v keeps more than `radius` from every wall, by the wall distance at
    p's cell centre: distance to a set is 1-Lipschitz, and every point of the move lies within sqrt(1/2)
    + |v| of that centre. Where it holds, `timed_move` touches nothing (`free_move`)."""
    cell = jnp.clip(jnp.floor(p).astype(jnp.int32), 0, jnp.array(wall_dist.shape) - 1)
    reach_ = math.sqrt(0.5) + jnp.sqrt(jnp.sum(v * v))
    return wall_dist[cell[0], cell[1]] - reach_ > radius + FREE_MARGIN


def free_move(p: jax.Array, v: jax.Array):
    """`timed_move`'s outputs for a move that touches nothing, the same floats: (p + v, p + v, False,
    times [0, 1, 1, 1], points [p, p + v, p + v, p + v])."""
    q = p + v
    return q, q, jnp.zeros((), bool), jnp.array([0.0, 1.0, 1.0, 1.0], jnp.float32), jnp.stack([p, q, q, q])


def advance(occ: jax.Array, p: jax.Array, v: jax.Array, radius: float) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Move from p by v until the first contact, without sliding: (time reached in [0, 1], where, whether it
    touched). A point (radius 0) follows `physics.sweep`, the point agent's rule."""
    if not radius:
        t, cell, hit = physics.sweep(occ, p, v)
        return t, physics.settle(p + t * v, cell), jnp.any(hit)
    t, n, hit = contact(occ, p, v, radius, reach(radius))
    return t, stop(p, v, t, n, hit), hit

"""The environment's physics as small pure JAX functions: patches, swept collision, fields, reward.

Positions are `(row, col)` float32 pairs; cell (i, j) is the square [i, i+1) x [j, j+1). The occupancy
grid passed around here is padded by `PAD` blocked cells on every side (see `pad_occupancy`), so that the
neighbours and patch windows of any position inside the map can be read without bounds checks.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.ndimage import map_coordinates

PAD = 8  # blocked cells added on every side of the occupancy grid (>= patch_size // 2 + 2)
EDGE_EPS = 1e-3  # how far inside its cell an agent stopped at a wall is placed


def pad_occupancy(blocked: np.ndarray) -> np.ndarray:
    """float32 occupancy (1 = blocked) with `PAD` blocked cells around it."""
    return np.pad(np.asarray(blocked, np.float32), PAD, constant_values=1.0)


def is_blocked(occ: jax.Array, cell: jax.Array) -> jax.Array:
    """Whether integer cell `(i, j)` (map coordinates) is untraversable; cells past the pad count as blocked."""
    i, j = cell[0] + PAD, cell[1] + PAD
    inside = (i >= 0) & (i < occ.shape[0]) & (j >= 0) & (j < occ.shape[1])
    return jnp.where(inside, occ[jnp.clip(i, 0, occ.shape[0] - 1), jnp.clip(j, 0, occ.shape[1] - 1)] > 0.5, True)


def patch_offsets(size: int) -> jax.Array:
    """Offsets of the patch's sample points from the agent, in cells: -(size//2) .. size//2."""
    return jnp.arange(size, dtype=jnp.float32) - (size // 2)


def patch_map_coordinates(occ: jax.Array, pos: jax.Array, size: int) -> jax.Array:
    """Reference patch sampler: bilinear occupancy at `pos + offset` with `map_coordinates` (order 1).

    Cell (i, j)'s value sits at its centre (i + 0.5, j + 0.5); points outside the map read as blocked.
    """
    off = patch_offsets(size)
    rows = pos[0] - 0.5 + PAD + off
    cols = pos[1] - 0.5 + PAD + off
    rr, cc = jnp.meshgrid(rows, cols, indexing="ij")
    return map_coordinates(occ, [rr, cc], order=1, mode="constant", cval=1.0)


def patch_slice(occ: jax.Array, pos: jax.Array, size: int) -> jax.Array:
    """Fast patch sampler, equal to `patch_map_coordinates`: one (size+1)^2 window, four bilinear weights."""
    base = jnp.floor(pos - 0.5)
    frac = (pos - 0.5) - base
    corner = base.astype(jnp.int32) - size // 2 + PAD
    win = jax.lax.dynamic_slice(occ, (corner[0], corner[1]), (size + 1, size + 1))
    fy, fx = frac[0], frac[1]
    top = (1 - fx) * win[:-1, :-1] + fx * win[:-1, 1:]
    bottom = (1 - fx) * win[1:, :-1] + fx * win[1:, 1:]
    return (1 - fy) * top + fy * bottom


def patch_points(pos: jax.Array, heading: jax.Array, size: int, spacing: float) -> jax.Array:
    """float32[size, size, 2]: the patch's sample points, `spacing` cells apart, turned by `heading`
    (patch row offsets along `direction(heading + pi / 2)`, column offsets along the heading; at heading 0
    and spacing 1, the points `patch_map_coordinates` samples)."""
    off = patch_offsets(size) * spacing
    c, s = jnp.cos(heading), jnp.sin(heading)
    across, along = jnp.stack([c, -s]), jnp.stack([s, c])
    return pos + off[:, None, None] * across + off[None, :, None] * along


def sample_occupancy(occ: jax.Array, points: jax.Array) -> jax.Array:
    """Bilinear occupancy at any points [..., 2] (map coordinates; outside the padded grid: blocked)."""
    return map_coordinates(occ, [points[..., 0] - 0.5 + PAD, points[..., 1] - 0.5 + PAD], order=1, mode="constant",
                           cval=1.0)


def sample_field(field: jax.Array, pos: jax.Array) -> jax.Array:
    """Bilinear value at `pos` of a field stored at cell centres (clamped at the map edge)."""
    return map_coordinates(field, [pos[0:1] - 0.5, pos[1:2] - 0.5], order=1, mode="nearest")[0]


def crossings(p: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Where the segment p -> p + v meets the grid: (its first cell, the step between cells per axis
    (int32[2], -1 / 0 / 1), the time of its first boundary crossing per axis, the time between
    crossings per axis; inf on an axis it does not move along)."""
    cell = jnp.floor(p).astype(jnp.int32)
    step = jnp.sign(v).astype(jnp.int32)
    speed = jnp.abs(v)
    safe = jnp.where(speed > 0, speed, 1.0)
    dist = jnp.where(v > 0, cell + 1 - p, p - cell)
    tmax = jnp.where(speed > 0, dist / safe, jnp.inf)
    tdelta = jnp.where(speed > 0, 1.0 / safe, jnp.inf)
    return cell, step, tmax, tdelta


def sweep(occ: jax.Array, p: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Follow the segment p -> p + v cell by cell until it would enter a blocked cell.

    Returns the stopping time t in [0, 1], the cell reached and which axes were blocked (bool[2]).
    A crossing exactly through a cell corner counts as entering all three cells beyond it, so the
    segment can never squeeze between two blocked cells that touch at a corner.
    """
    cell, step, tmax, tdelta = crossings(p, v)

    def cond(c):
        _, tm, hit, n = c
        return (~jnp.any(hit)) & (jnp.min(tm) <= 1.0) & (n < 64)

    def body(c):
        cl, tm, _, n = c
        cross = tm <= jnp.min(tm)  # bool[2]; both when the segment passes exactly through a corner
        a_y = is_blocked(occ, cl + jnp.array([1, 0]) * step)
        a_x = is_blocked(occ, cl + jnp.array([0, 1]) * step)
        diag = is_blocked(occ, cl + step)
        corner = cross[0] & cross[1]
        hit_y = jnp.where(corner, a_y | (diag & ~a_x), cross[0] & a_y)
        hit_x = jnp.where(corner, a_x | (diag & ~a_y), cross[1] & a_x)
        hit = jnp.stack([hit_y, hit_x])
        moved = cross & ~jnp.any(hit)
        return cl + moved * step, jnp.where(moved, tm + tdelta, tm), hit, n + 1

    init = (cell, tmax, jnp.zeros(2, bool), jnp.int32(0))
    cell, tm_end, hit, _ = jax.lax.while_loop(cond, body, init)
    t = jnp.where(jnp.any(hit), jnp.clip(jnp.min(tm_end), 0.0, 1.0), 1.0)
    return t, cell, hit


def settle(p: jax.Array, cell: jax.Array) -> jax.Array:
    """Place a point inside its cell, `EDGE_EPS` clear of the far edges (undoes float rounding)."""
    lo = cell.astype(jnp.float32)
    return jnp.clip(p, lo, lo + 1.0 - EDGE_EPS)


def timed_move(occ: jax.Array, p: jax.Array, v: jax.Array):
    """`move`, also returning when the bend and the end are reached: (new position, bend, contact,
    times float32[4], points float32[4, 2]).

    The agent moves at constant velocity: along `v` until the bend at time t1, then sliding along the
    wall until it stops (or the step ends) at time t2; it stands still from t2 to 1. `times` = (0, t1, t2,
    1) and `points` = (p, bend, new, new) describe that motion piecewise linearly in time (knot k is
    reached at times[k]), which is what an exact collision test against another moving body needs.
    """
    t1, cell1, hit1 = sweep(occ, p, v)
    p1 = settle(p + t1 * v, cell1)
    rest = (1.0 - t1) * v * (~hit1)
    t2, cell2, hit2 = sweep(occ, p1, rest)
    p2 = settle(p1 + t2 * rest, cell2)
    times = jnp.stack([0.0, t1, t1 + (1.0 - t1) * t2, 1.0])
    return p2, p1, jnp.any(hit1) | jnp.any(hit2), times, jnp.stack([p, p1, p2, p2])


def move(occ: jax.Array, p: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Move from `p` by `v`, sliding along walls: returns (new position, the bend point, contact flag).

    The straight move stops where it would enter a blocked cell; the rest of the move continues along
    the axis that was not blocked (a slide along the wall), and stops at the next blocked cell.
    """
    return timed_move(occ, p, v)[:3]


def segment_distance(a: jax.Array, b: jax.Array, q: jax.Array) -> jax.Array:
    """Distance from point `q` to the segment a-b."""
    ab = b - a
    t = jnp.clip(jnp.dot(q - a, ab) / jnp.maximum(jnp.dot(ab, ab), 1e-12), 0.0, 1.0)
    return jnp.linalg.norm(a + t * ab - q)


def margin_penalty(d_wall: jax.Array, c2: jax.Array, c3: jax.Array, cutoff: jax.Array) -> jax.Array:
    """The paper's equation 2: -C2 (d_wall + 0.5)^-C3 within `cutoff` cells of a wall, else 0."""
    return jnp.where(d_wall <= cutoff, -c2 * (d_wall + 0.5) ** (-c3), 0.0)


def reward(d_goal, d_wall, reached, c1, c2, c3, cutoff, r_goal, use_margin) -> jax.Array:
    """The paper's equation 3: r_margin + r_dist (-C1 d_goal) + r_goal on the step the goal is reached."""
    return use_margin * margin_penalty(d_wall, c2, c3, cutoff) - c1 * d_goal + jnp.where(reached, r_goal, 0.0)


def goal_vector(pos: jax.Array, goal: jax.Array, scale: jax.Array) -> jax.Array:
    """Normalised displacement to the goal: (goal - pos) / (|goal - pos| + scale).

    The direction is exact and the length, |d| / (|d| + scale), grows monotonically from 0 at the goal
    towards 1 far away: bounded in the unit disc whatever the map size, yet the distance stays
    observable. That matters because the reward (-C1 d_goal per step) depends on the distance: with a
    plain unit vector the critic could not tell a goal 6 cells away from one 60 cells away.
    """
    d = goal - pos
    return d / (jnp.linalg.norm(d) + scale)

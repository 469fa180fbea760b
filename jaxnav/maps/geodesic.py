"""Geodesic (shortest-path) distance fields in JAX, for guidance that does not get trapped.

`distance_field(blocked, goal)` is the length of the shortest 8-connected path from every cell centre to
the goal cell's centre, never cutting a corner (the collision rule), by wavefront relaxation in a
`lax.while_loop`; it is jit- and vmap-able (vmap over goals builds a table of fields at once).

`eikonal_field(blocked, goal)` solves the eikonal equation |grad D| = 1 on the free cells instead (the
first-order upwind scheme on 4 neighbours, iterated to its fixed point): an approximation of the
any-angle shortest-path distance. Guidance uses it: the 8-connected distance only knows eight headings,
so its gradient pulls 22.5 degrees off the true direction and flips between neighbouring headings
(a zig-zag along every corridor), while the eikonal distance's gradient points along straight lines.
Information only flows between 4-neighbours, which is the collision rule's connectivity.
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


def distance_field(blocked: jax.Array, goal: jax.Array, until: jax.Array | None = None) -> jax.Array:
    """float32[H, W] shortest-path distance to the cell `goal` (int32[2]); inf where blocked or unreachable.

    With `until` (a cell, int32[2]) the wavefront stops as soon as that cell's distance is final (see
    `relax`)."""
    h, w = blocked.shape
    start = jnp.full((h, w), jnp.inf, jnp.float32).at[goal[0], goal[1]].set(0.0)
    return relax(blocked, start, until)


def relax(blocked: jax.Array, start: jax.Array, until: jax.Array | None = None) -> jax.Array:
    """The 8-connected wavefront (never cutting a corner) from `start` (float32[H, W]: 0 at a goal, a
    cost-to-go at other exits, inf elsewhere) to its fixed point: each cell's cheapest path to an exit.

    With `until` (a cell) it stops as soon as that cell's value is final: after k relaxations every cell
    holds its cheapest path of at most k moves, and each move costs at least 1, so a value <= k (above
    the exits' smallest value) cannot be beaten. The cells on a cheapest path from `until` are final then
    too; others may still be too high (never too low)."""
    h, w = blocked.shape
    masks = move_masks(blocked)
    cost = jnp.array([c for _, _, c in MOVES], jnp.float32)
    start = jnp.where(blocked, jnp.inf, start)
    floor = jnp.min(start)

    def sweep(d: jax.Array) -> jax.Array:
        p = jnp.pad(d, 1, constant_values=jnp.inf)
        best = d
        for k, (di, dj, _) in enumerate(MOVES):
            nb = jax.lax.slice(p, (1 + di, 1 + dj), (1 + di + h, 1 + dj + w))
            best = jnp.minimum(best, jnp.where(masks[k], nb + cost[k], jnp.inf))
        return best

    def body(c):
        d, _, k = c
        new = sweep(sweep(d))  # two sweeps per convergence check
        going = jnp.any(new < d)
        if until is not None:
            going &= ~(new[until[0], until[1]] <= floor + k + 2)
        return new, going, k + 2

    d, _, _ = jax.lax.while_loop(lambda c: c[1], body, (start, jnp.bool_(True), jnp.float32(0)))
    return d


def eikonal_field(blocked: jax.Array, goal: jax.Array) -> jax.Array:
    """float32[H, W] approximate any-angle shortest-path distance to the centre of cell `goal` (int32[2]);
    inf where blocked or unreachable."""
    h, w = blocked.shape
    free = ~blocked
    start = jnp.full((h, w), jnp.inf, jnp.float32).at[goal[0], goal[1]].set(0.0)
    start = jnp.where(blocked, jnp.inf, start)

    def update(d: jax.Array) -> jax.Array:
        p = jnp.pad(d, 1, constant_values=jnp.inf)
        a = jnp.minimum(p[:-2, 1:-1], p[2:, 1:-1])  # best vertical neighbour
        b = jnp.minimum(p[1:-1, :-2], p[1:-1, 2:])  # best horizontal neighbour
        lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
        gap = jnp.where(jnp.isfinite(hi), hi - lo, jnp.inf)  # one finite neighbour (or none): a straight step
        two = (lo + hi + jnp.sqrt(jnp.maximum(2.0 - gap * gap, 0.0))) / 2  # both neighbours upwind
        new = jnp.where(gap >= 1.0, lo + 1.0, two)
        return jnp.where(free, jnp.minimum(d, new), jnp.inf)

    def body(c):
        d, _ = c
        new = update(update(d))
        return new, jnp.any(new < d - 1e-5)

    d, _ = jax.lax.while_loop(lambda c: c[1], body, (start, jnp.bool_(True)))
    return d


FIELD_PAD = 2  # BIG cells around every stored field, so a 4x4 window around any map position is in bounds
BIG = 1e6  # stored on blocked and unreachable cells
TABLE_BATCH = 64  # goals relaxed at once when building a table


@jax.jit
def _fields(blocked: jax.Array, goals: jax.Array) -> jax.Array:
    d = jax.vmap(eikonal_field, (None, 0))(blocked, goals)
    d = jnp.where(jnp.isfinite(d), d, BIG)
    return jnp.pad(d, ((0, 0), (FIELD_PAD, FIELD_PAD), (FIELD_PAD, FIELD_PAD)), constant_values=BIG)


def field_table(blocked, goals) -> jax.Array:
    """float32[K, H + 4, W + 4]: the eikonal distance field to each goal cell (int[K, 2]), `BIG` off the free space
    reachable from the goal, padded by `FIELD_PAD`. Built `TABLE_BATCH` goals at a time."""
    blocked = jnp.asarray(blocked, bool)
    goals = jnp.asarray(goals, jnp.int32).reshape(-1, 2)
    n = goals.shape[0]
    padded = jnp.concatenate([goals, jnp.repeat(goals[:1], (-n) % TABLE_BATCH, axis=0)])
    parts = [_fields(blocked, padded[a:a + TABLE_BATCH]) for a in range(0, padded.shape[0], TABLE_BATCH)]
    return jnp.concatenate(parts)[:n]


def _difference(lo, mid, hi, f_lo, f_hi):
    """Central difference where both neighbours are free (reachable), one-sided where one is, else 0.
    Values across a wall never enter, so the gradient cannot point through a thin wall."""
    return jnp.where(f_lo & f_hi, (hi - lo) / 2, jnp.where(f_hi, hi - mid, jnp.where(f_lo, mid - lo, 0.0)))


def _upwind(lo, mid, hi, f_lo, f_hi):
    """The one-sided difference towards the lower reachable neighbour, 0 where neither is lower: the
    eikonal scheme's own upwind gradient, which never points at a blocked neighbour."""
    lo, hi = jnp.where(f_lo, lo, jnp.inf), jnp.where(f_hi, hi, jnp.inf)
    return jnp.where(hi < lo, jnp.minimum(hi - mid, 0.0), jnp.where(f_lo, jnp.maximum(mid - lo, 0.0), 0.0))


DESCENTS = ("central", "upwind")  # how `sample` differences the field


def sample(fields: jax.Array, slot: jax.Array, pos: jax.Array, descent: str = "central") -> tuple[jax.Array, jax.Array]:
    """Geodesic distance and its gradient (float32[2]) at map position `pos` in field `slot` of a table.

    Bilinear over the four cell centres around `pos`, weighted over the reachable ones only; each centre's
    gradient is a finite difference over its reachable neighbours: central (`_difference`), or upwind
    (`_upwind`). Beside a wall the central one can cancel along the wall and point into it, a rest point
    where an agent that follows it pushes against the wall until it times out.
    """
    diff = _upwind if descent == "upwind" else _difference
    base = jnp.floor(pos - 0.5)
    fy, fx = (pos - 0.5) - base
    b = base.astype(jnp.int32) - 1 + FIELD_PAD
    win = jax.lax.dynamic_slice(fields, (slot, b[0], b[1]), (1, 4, 4))[0]
    free = win < BIG / 2
    mid, f_mid = win[1:3, 1:3], free[1:3, 1:3]
    g_row = diff(win[0:2, 1:3], mid, win[2:4, 1:3], free[0:2, 1:3], free[2:4, 1:3])
    g_col = diff(win[1:3, 0:2], mid, win[1:3, 2:4], free[1:3, 0:2], free[1:3, 2:4])
    w = jnp.array([[1 - fy, 1 - fy], [fy, fy]]) * jnp.array([[1 - fx, fx], [1 - fx, fx]]) * f_mid
    w = w / jnp.maximum(jnp.sum(w), 1e-6)
    dist = jnp.sum(w * jnp.where(f_mid, mid, 0.0))
    return dist, jnp.stack([jnp.sum(w * g_row), jnp.sum(w * g_col)])


NEAR = 1.5  # within this geodesic distance of the goal cell the straight line is used


def guidance_vector(dist: jax.Array, grad: jax.Array, pos: jax.Array, goal: jax.Array, scale) -> jax.Array:
    """The observed goal vector under geodesic guidance: the direction of steepest descent of the distance
    field, with length dist / (dist + scale) (the euclidean goal vector's form); near the goal, or where
    the gradient vanishes, the straight-line vector."""
    d = goal - pos
    straight = d / (jnp.linalg.norm(d) + scale)
    norm = jnp.linalg.norm(grad)
    along = -grad / jnp.maximum(norm, 1e-6) * dist / (dist + scale)
    return jnp.where((dist < NEAR) | (norm < 1e-3), straight, along)

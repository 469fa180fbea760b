"""Moving obstacles as small pure JAX functions: discs that bounce around the static map, their exact
collision with the agent over a step, their footprint in the patch and their clearance.

An obstacle is a disc of radius r whose centre moves at constant velocity. Centres move on the map's
*eroded* grid (`centre_grid`): the cells every point of which lies at least r from the static walls, so a
disc never overlaps a wall or the border. A centre that would leave the eroded grid bounces: the blocked
velocity component is reflected and the rest of the step continues in the new direction. Within a step
every motion (agent and obstacles) is piecewise linear in time, so the closest approach of the agent to
a disc over the step is exact (`collides`): no tunnelling however fast both move.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav import physics

TRIES = 16  # candidate cells drawn per obstacle at reset; the first clear of start and goal is used


@struct.dataclass
class Obstacles:
    """The moving obstacles of one environment (K of them; K = 0 is the static environment)."""

    pos: jax.Array  # float32[K, 2], centres now
    vel: jax.Array  # float32[K, 2], cells per step
    prev: jax.Array  # float32[K, 2], centres one step earlier (the second patch channel shows them)


def none() -> Obstacles:
    """No obstacles (the leaves of a static environment's state)."""
    z = jnp.zeros((0, 2), jnp.float32)
    return Obstacles(pos=z, vel=z, prev=z)


def centre_grid(wall_dist: np.ndarray, radius: float) -> np.ndarray:
    """bool[H, W]: cells where a disc centre may be. A point of cell c is at most sqrt(1/2) from c's
    centre, so `wall_dist(c) >= radius + sqrt(1/2)` keeps the whole disc off the walls from anywhere in c."""
    return np.asarray(wall_dist) >= radius + np.sqrt(0.5)


def check_room(wall_dist: np.ndarray, radius: float, name: str) -> np.ndarray:
    """The centre grid of a map, or ValueError naming the map when it has no cell for a disc centre."""
    ok = centre_grid(wall_dist, radius)
    if not ok.any():
        raise ValueError(f"map {name}: no room for a moving obstacle of radius {radius:g} (it needs cells at least "
                         f"{radius + np.sqrt(0.5):.2f} from every wall)")
    return ok


def spawn(key: jax.Array, cells: jax.Array, m: jax.Array, count: jax.Array, start: jax.Array, goal: jax.Array,
          n: int, speed: jax.Array, clear: jax.Array) -> Obstacles:
    """n obstacles uniform on map m's eroded grid (`cells` int32[M, N, 2]: row m's first `count` are map
    m's, indexed in one gather), each centre at least `clear` from `start` and `goal` where one of its
    `TRIES` draws is (else its farthest draw); heading uniform, speed uniform in [0, speed]."""
    k_idx, k_in, k_dir, k_speed = jax.random.split(key, 4)
    idx = jax.random.randint(k_idx, (n, TRIES), 0, jnp.maximum(count, 1))
    cand = cells[m, idx].astype(jnp.float32) + jax.random.uniform(k_in, (n, TRIES, 2), jnp.float32, 0.05, 0.95)
    room = jnp.minimum(jnp.linalg.norm(cand - start, axis=-1), jnp.linalg.norm(cand - goal, axis=-1))
    ok = room >= clear
    pick = jnp.where(jnp.any(ok, axis=1), jnp.argmax(ok, axis=1), jnp.argmax(room, axis=1))
    pos = jnp.take_along_axis(cand, pick[:, None, None], axis=1)[:, 0]
    angle = jax.random.uniform(k_dir, (n,), jnp.float32, 0.0, 2 * jnp.pi)
    vel = jax.random.uniform(k_speed, (n, 1), jnp.float32, 0.0, 1.0) * speed * jnp.stack(
        [jnp.sin(angle), jnp.cos(angle)], axis=1)
    return Obstacles(pos=pos, vel=vel, prev=pos)


def bounce(grid: jax.Array, p: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """One obstacle's step on the padded eroded grid: (new centre, new velocity, times [4], points [4, 2]).

    It moves along v until the grid stops it (time t1), reflects the blocked components and moves on
    for the rest of the step; a second stop reflects again and it waits out the step there.
    """
    t1, cell1, hit1 = physics.sweep(grid, p, v)
    p1 = physics.settle(p + t1 * v, cell1)
    v1 = jnp.where(hit1, -v, v)
    rest = (1.0 - t1) * v1
    t2, cell2, hit2 = physics.sweep(grid, p1, rest)
    p2 = physics.settle(p1 + t2 * rest, cell2)
    times = jnp.stack([0.0, t1, t1 + (1.0 - t1) * t2, 1.0])
    return p2, jnp.where(hit2, -v1, v1), times, jnp.stack([p, p1, p2, p2])


def advance(grid: jax.Array, obs: Obstacles) -> tuple[Obstacles, jax.Array, jax.Array]:
    """Every obstacle's step: (next state, times [K, 4], points [K, 4, 2])."""
    pos, vel, times, points = jax.vmap(bounce, (None, 0, 0))(grid, obs.pos, obs.vel)
    return Obstacles(pos=pos, vel=vel, prev=obs.pos), times, points


def closest_approach_sq(a_times: jax.Array, a_points: jax.Array, b_times: jax.Array, b_points: jax.Array) -> jax.Array:
    """Smallest squared distance between two piecewise-linear motions over the step (exact).

    Each motion has three pieces (knots `times` [4], `points` [4, 2]). On the overlap of a piece of one
    with a piece of the other both are linear in time, so their difference is too and its closest
    approach to 0 there is a point-to-segment distance; the minimum over the 3 x 3 overlaps is exact.
    """
    a0, a1, b0, b1 = a_times[:-1, None], a_times[1:, None], b_times[None, :-1], b_times[None, 1:]
    lo, hi = jnp.maximum(a0, b0), jnp.minimum(a1, b1)  # [3, 3], empty where hi < lo
    rel = lambda t: physics.path_at(a_times, a_points, t) - physics.path_at(b_times, b_points, t)
    r0, r1 = rel(lo), rel(hi)  # [3, 3, 2]: the relative motion at the ends of each overlap
    d = r1 - r0
    f = jnp.clip(-jnp.sum(r0 * d, -1) / jnp.maximum(jnp.sum(d * d, -1), 1e-12), 0.0, 1.0)
    q = r0 + f[..., None] * d
    return jnp.min(jnp.where(hi >= lo, jnp.sum(q * q, -1), jnp.inf))


def closest_approach(a_times: jax.Array, a_points: jax.Array, b_times: jax.Array, b_points: jax.Array) -> jax.Array:
    """Smallest distance between two piecewise-linear motions over the step (exact)."""
    return jnp.sqrt(closest_approach_sq(a_times, a_points, b_times, b_points))


def collides(a_times: jax.Array, a_points: jax.Array, times: jax.Array, points: jax.Array,
             radius: jax.Array) -> jax.Array:
    """Whether the agent's motion over the step comes closer than `radius` to any obstacle centre."""
    d2 = jax.vmap(closest_approach_sq, (None, None, 0, 0))(a_times, a_points, times, points)
    return jnp.any(d2 < radius * radius)


def edge_distance(pos: jax.Array, centres: jax.Array, radius: jax.Array) -> jax.Array:
    """Distance from `pos` to the nearest obstacle's edge (0 inside one)."""
    return jnp.maximum(jnp.min(jnp.linalg.norm(centres - pos, axis=-1)) - radius, 0.0)


def footprint(pos: jax.Array, centres: jax.Array, radius: jax.Array, size: int) -> jax.Array:
    """float32[size, size]: the discs as the patch samples them at `pos` + integer offsets.

    1 within radius - 1/2 of a centre, 0 beyond radius + 1/2, linear between: the same one-cell ramp that
    bilinear sampling gives a wall's edge.
    """
    off = physics.patch_offsets(size)
    dy = (pos[0] + off)[:, None] - centres[:, 0]  # [size, K]
    dx = (pos[1] + off)[:, None] - centres[:, 1]
    d2 = jnp.min(dy[:, None, :] ** 2 + dx[None, :, :] ** 2, axis=-1)  # the nearest centre: one root per cell
    return jnp.clip(radius + 0.5 - jnp.sqrt(d2), 0.0, 1.0)


def blocked_cells(centres: jax.Array, radius: jax.Array, shape: tuple[int, int], row0: jax.Array,
                  col0: jax.Array) -> jax.Array:
    """bool[h, w]: which cells of an h x w block whose first cell is (row0, col0) a disc overlaps."""
    h, w = shape
    rows = jnp.arange(h, dtype=jnp.float32) + row0
    cols = jnp.arange(w, dtype=jnp.float32) + col0
    dy = jnp.maximum(jnp.abs(centres[:, 0, None] - (rows[None] + 0.5)) - 0.5, 0.0)  # [K, h]
    dx = jnp.maximum(jnp.abs(centres[:, 1, None] - (cols[None] + 0.5)) - 0.5, 0.0)  # [K, w]
    return jnp.any(dy[:, :, None] ** 2 + dx[:, None, :] ** 2 < radius**2, axis=0)

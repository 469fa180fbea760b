"""Moving obstacles as small pure JAX functions: discs that bounce around the static map, their exact
collision with the agent over a step, their footprint in the patch and their clearance.

An obstacle is a disc of radius r whose centre moves at constant velocity. Centres move on the map's
*eroded* grid (`centre_grid`): the cells every point of which lies at least r from the static walls, so a
disc never overlaps a wall or the border. A centre that would leave the eroded grid bounces: the blocked
velocity component is reflected and the rest of the step continues in the new direction. Within a step
every motion (agent and obstacles) is piecewise linear in time, so the closest approach of the agent to
a disc over the step is exact (`collides`): no tunnelling however fast both move.

Wandering discs (`wander`): before each step every disc turns its heading by an angle drawn uniformly
in [-max_turn, max_turn], at unchanged speed, so a straight-line forecast of its course goes wrong
within a few steps. Tumbling discs (`tumble`): before each step every disc, with a given probability,
sets off on a new heading drawn uniformly from the whole circle, at unchanged speed: a sudden change of
course that neither its last two positions nor its velocity foretell. Stop-and-go discs (`stop_and_go`):
before each step every moving disc, with a given probability, halts where it is, and every halted one,
with the same probability, sets off again on a fresh course drawn as at reset: a still disc that
suddenly moves, which nothing observed foretells either.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.env import physics, sparse

TRIES = 16  # candidate cells drawn per obstacle at reset; the first clear of start and goal is used
PARKED = -1.0e4  # where a disc that is not in the episode waits, still: far off every map, patch and agent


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
    return Obstacles(pos=pos, vel=course(k_dir, k_speed, n, speed), prev=pos)


def course(k_dir: jax.Array, k_speed: jax.Array, n: int, speed: jax.Array) -> jax.Array:
    """float32[n, 2]: n velocities with headings uniform on the circle and speeds uniform in [0, speed]."""
    angle = jax.random.uniform(k_dir, (n,), jnp.float32, 0.0, 2 * jnp.pi)
    return jax.random.uniform(k_speed, (n, 1), jnp.float32, 0.0, 1.0) * speed * jnp.stack(
        [jnp.sin(angle), jnp.cos(angle)], axis=1)


def park(obs: Obstacles, count: jax.Array) -> Obstacles:
    """Only the first `count` discs in the episode: the others wait at (PARKED, PARKED) with no velocity.

    There every test of the step finds them absent as it is (no new code path): `glide` moves them by
    zero and vouches for them, `may_touch` rules them out, and their footprint, clearance and blocked
    cells are empty."""
    keep = (jnp.arange(obs.pos.shape[0]) < count)[:, None]
    pos = jnp.where(keep, obs.pos, PARKED)
    return Obstacles(pos=pos, vel=jnp.where(keep, obs.vel, 0.0), prev=pos)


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


def glide(grid: jax.Array, p: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`bounce`'s new centre for discs ([n, 2] centres and velocities) that meet no wall this step, and
    whether each surely does not (bool[n]); a disc that meets no wall keeps its velocity.

    Slower than 1 cell per step on each axis, a centre crosses at most one row and one column boundary,
    into the cells whose blocking `physics.sweep` would check; where all of them are free, the sweep
    stops nowhere and `bounce` reduces to what is computed here, operation for operation. Computed per
    axis on [n] columns (`physics.crossings` and `settle` work element-wise): XLA:CPU is slow on rows of
    2, and on the transposed [2, n] arrays too (docs/speed.md#where-the-8-disc-steps-time-goes).
    """
    (cy, sy, ty, _), (cx, sx, tx, _) = physics.crossings(p[:, 0], v[:, 0]), physics.crossings(p[:, 1], v[:, 1])
    xy, xx = (ty <= 1.0).astype(jnp.int32), (tx <= 1.0).astype(jnp.int32)  # each axis's boundary crossed, as 0 / 1
    entered = lambda dy, dx: physics.is_blocked(grid, jnp.stack([cy + dy, cx + dx]))
    meets = (xy * entered(sy, 0) | xx * entered(0, sx) | xy * xx * entered(sy, sx)).astype(bool)
    moved = jnp.stack([physics.settle(p[:, 0] + 1.0 * v[:, 0], cy + xy * sy),
                       physics.settle(p[:, 1] + 1.0 * v[:, 1], cx + xx * sx)], axis=1)
    return moved, (jnp.abs(v[:, 0]) < 1.0) & (jnp.abs(v[:, 1]) < 1.0) & ~meets


def wander(obs: Obstacles, max_turn: float, key: jax.Array) -> Obstacles:
    """The discs with their headings turned by angles drawn uniformly in [-max_turn, max_turn] (one per
    disc, from `key`), their speeds kept (a parked disc has none)."""
    a = jax.random.uniform(key, (obs.vel.shape[0], 1), jnp.float32, -max_turn, max_turn)
    c, s = jnp.cos(a), jnp.sin(a)
    vy, vx = obs.vel[:, :1], obs.vel[:, 1:]
    return obs.replace(vel=jnp.concatenate([c * vy - s * vx, s * vy + c * vx], axis=1))


def tumble(obs: Obstacles, rate: float, key: jax.Array) -> Obstacles:
    """The discs with, each with probability `rate` (drawn from `key`), a new heading uniform on the
    circle, their speeds kept (a parked disc has none)."""
    k_when, k_dir = jax.random.split(key)
    new = jax.random.uniform(k_when, (obs.vel.shape[0], 1), jnp.float32) < rate
    angle = jax.random.uniform(k_dir, (obs.vel.shape[0], 1), jnp.float32, 0.0, 2 * jnp.pi)
    speed = jnp.sqrt(jnp.sum(obs.vel * obs.vel, axis=1, keepdims=True))
    heading = speed * jnp.concatenate([jnp.sin(angle), jnp.cos(angle)], axis=1)
    return obs.replace(vel=jnp.where(new, heading, obs.vel))


def stop_and_go(obs: Obstacles, rate: float, speed: jax.Array, key: jax.Array) -> Obstacles:
    """The discs with, each with probability `rate` (drawn from `key`), a moving one halted (no velocity)
    and a halted one set off on a fresh `course` (heading uniform, speed uniform in [0, speed], as at
    reset); a parked disc stays parked and still. A disc is halted when its velocity is exactly zero."""
    k_when, k_dir, k_speed = jax.random.split(key, 3)
    n = obs.vel.shape[0]
    flip = jax.random.uniform(k_when, (n, 1), jnp.float32) < rate
    halted = jnp.all(obs.vel == 0.0, axis=1, keepdims=True)
    parked = obs.pos[:, :1] <= PARKED / 2
    fresh = course(k_dir, k_speed, n, speed)
    return obs.replace(vel=jnp.where(flip, jnp.where(halted & ~parked, fresh, 0.0), obs.vel))


def advance(grid: jax.Array, obs: Obstacles) -> tuple[Obstacles, jax.Array, jax.Array]:
    """Every obstacle's step: (next state, times [K, 4], points [K, 4, 2])."""
    pos, vel, times, points = jax.vmap(bounce, (None, 0, 0))(grid, obs.pos, obs.vel)
    return Obstacles(pos=pos, vel=vel, prev=obs.pos), times, points


def pieces(times: jax.Array, points: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """A piecewise-linear motion (knots `times` [4], `points` [4, 2]) as its three pieces' start times
    [3], start points [3, 2] and velocities [3, 2]; a piece of zero duration (a jump) gets a finite one."""
    dur = times[1:] - times[:-1]
    return times[:-1], points[:-1], (points[1:] - points[:-1]) / jnp.maximum(dur, 1e-9)[:, None]


def closest_approach_sq(a_times: jax.Array, a_points: jax.Array, b_times: jax.Array, b_points: jax.Array) -> jax.Array:
    """Smallest squared distance between two piecewise-linear motions over the step (exact).

    Each motion has three pieces (knots `times` [4], `points` [4, 2]). On the overlap [lo, hi] of piece i
    of one with piece j of the other both are linear in time, so their difference is too and its closest
    approach to 0 there is a point-to-segment distance; the minimum over the 3 x 3 overlaps is exact.
    Positions are taken from each piece's own start, `p_i + (t - t_i) v_i`, so a jump's large velocity
    only ever multiplies a zero duration.
    """
    ta, pa, va = pieces(a_times, a_points)
    tb, pb, vb = pieces(b_times, b_points)
    lo = jnp.maximum(ta[:, None], tb[None, :])  # [3, 3], empty where hi < lo
    hi = jnp.minimum(a_times[1:, None], b_times[None, 1:])
    r0 = (pa[:, None] + (lo - ta[:, None])[..., None] * va[:, None]) - (pb[None] + (lo - tb[None])[..., None] * vb[None])
    d = (hi - lo)[..., None] * (va[:, None] - vb[None])  # [3, 3, 2]: the relative motion over each overlap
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


def reach(points: jax.Array) -> jax.Array:
    """An upper bound on how far a motion (knots `points` [4, 2]) gets from its start over the step: the
    L1 length of its path (no square roots)."""
    return jnp.sum(jnp.abs(points[1:] - points[:-1]))


def may_touch(a_points: jax.Array, centre: jax.Array, vel: jax.Array, radius: jax.Array) -> jax.Array:
    """False only where the agent's motion (knots `a_points` [4, 2]) surely stays `radius` from a disc
    that starts at `centre` with velocity `vel`: each stays within its reach of its start (the agent: its
    path's L1 length; the disc, however it bounces: |vel|'s L1 norm, plus 1e-2 for the two stops' 1e-3
    placements and rounding), so they are never closer than the starts' distance less both reaches."""
    d = a_points[0] - centre
    far = radius + reach(a_points) + jnp.sum(jnp.abs(vel)) + 1e-2
    return jnp.sum(d * d) < far * far


def batch_step(grid: jax.Array, obs: Obstacles, a_times: jax.Array, a_points: jax.Array, radius: jax.Array,
               size: int) -> tuple[Obstacles, jax.Array]:
    """`advance` and `collides` for n environments (obstacles [n, K, 2], the agents' motions [n, 4] and
    [n, 4, 2]): (next obstacles, collision bool[n]).

    `bounce` and the exact collision test run only for the discs that `glide` cannot vouch for or that
    `may_touch` the agent, `size` at a time (`sparse.update_where`); the others glide and miss. The
    discs' knots are used only inside the test, so they are not kept."""
    n, k = obs.pos.shape[:2]
    p, v = obs.pos.reshape(n * k, 2), obs.vel.reshape(n * k, 2)
    glided, free = glide(grid, p, v)
    near = jax.vmap(jax.vmap(may_touch, (None, 0, 0, None)), (0, 0, 0, None))(a_points, obs.pos, obs.vel, radius)

    def exact(rows):
        pos, vel, times, points = jax.vmap(bounce, (None, 0, 0))(grid, p[rows], v[rows])
        agent = rows // k
        d2 = jax.vmap(closest_approach_sq)(a_times[agent], a_points[agent], times, points)
        return pos, vel, d2 < radius * radius

    pos, vel, hit = sparse.update_where(~free | near.reshape(-1), exact, (glided, v, jnp.zeros(n * k, bool)), size)
    return (Obstacles(pos=pos.reshape(n, k, 2), vel=vel.reshape(n, k, 2), prev=obs.pos),
            jnp.any(hit.reshape(n, k), axis=1))


def edge_distance(pos: jax.Array, centres: jax.Array, radius: jax.Array) -> jax.Array:
    """Distance from `pos` to the nearest obstacle's edge (0 inside one)."""
    d = centres - pos
    return jnp.maximum(jnp.sqrt(jnp.min(jnp.sum(d * d, axis=-1))) - radius, 0.0)  # one root: the nearest's


def footprint(pos: jax.Array, centres: jax.Array, radius: jax.Array, size: int) -> jax.Array:
    """float32[size, size]: the discs as the patch samples them at `pos` + integer offsets.

    1 within radius - 1/2 of a centre, 0 beyond radius + 1/2, linear between: the same one-cell ramp that
    bilinear sampling gives a wall's edge.
    """
    off = physics.patch_offsets(size)
    dy = (pos[0] + off)[None, :] - centres[:, 0:1]  # [K, size]: the discs leading, so XLA:CPU takes the minimum
    dx = (pos[1] + off)[None, :] - centres[:, 1:2]  # over whole patches, not along rows of 8
    # the squares stored once: fused, XLA would square again for every cell (docs/speed.md)
    dy2, dx2 = jax.lax.optimization_barrier((dy * dy, dx * dx))
    d2 = jnp.min(dy2[:, :, None] + dx2[:, None, :], axis=0)  # the nearest centre: one root per cell
    return jnp.clip(radius + 0.5 - jnp.sqrt(d2), 0.0, 1.0)


def footprint_at(points: jax.Array, centres: jax.Array, radius: jax.Array) -> jax.Array:
    """`footprint` at any sample points [..., 2] (a turned or spaced patch): the same one-cell ramp."""
    d = points[..., None, :] - centres  # [..., K, 2]
    d2 = jnp.min(jnp.sum(d * d, axis=-1), axis=-1, initial=jnp.inf)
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

"""Differential drive as small pure JAX functions: a heading, (linear, angular) velocity, motion on arcs.

The robot turns at a constant rate w while it drives at speed v, so over a step its centre follows a
circular arc (a straight line when w = 0). The step's motion is the polyline through `CHORDS` + 1 points
of that arc, evenly spaced in time, and collisions are exact against the polyline; the polyline strays
from the arc by at most `sagitta(v, w)` (about 0.025 cells at v = 1 cell and w = pi/4 per step). A robot
that touches a wall stops there (a bumper) with both velocities zero; it does not slide.

Headings are radians: heading h drives along (sin h, cos h) in (row, col), so h = 0 is along +col and
h = pi/2 along +row.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.env import body

CHORDS = 2  # chords per step: with the stop, 4 knots, the piecewise-linear motion the obstacle tests take


@struct.dataclass
class Drive:
    """The drive's state of one robot."""

    heading: jax.Array  # float32[], radians in [-pi, pi)
    speed: jax.Array  # float32[], linear velocity of the last step, cells per step
    turn: jax.Array  # float32[], angular velocity of the last step, radians per step


def still(heading: jax.Array) -> Drive:
    """A robot at rest with the given heading."""
    z = jnp.zeros((), jnp.float32)
    return Drive(heading=jnp.asarray(heading, jnp.float32), speed=z, turn=z)


def direction(heading: jax.Array) -> jax.Array:
    """float32[2]: the unit vector a heading drives along, (row, col)."""
    return jnp.stack([jnp.sin(heading), jnp.cos(heading)])


def wrap(angle: jax.Array) -> jax.Array:
    """An angle in [-pi, pi)."""
    return (angle + jnp.pi) % (2 * jnp.pi) - jnp.pi


def command(action: jax.Array, d: Drive, max_speed, max_turn, reverse: bool, accel: float,
            turn_accel: float) -> tuple[jax.Array, jax.Array]:
    """(v, w) from an action in [-1, 1]^2: action[0] sets the speed (over [-max, max] with `reverse`, else
    over [0, max]), action[1] the turn rate; each changes by at most its acceleration limit (0: none)."""
    a = jnp.clip(jnp.nan_to_num(action.astype(jnp.float32)), -1.0, 1.0)
    v = max_speed * (a[0] if reverse else 0.5 * (a[0] + 1.0))
    w = max_turn * a[1]
    if accel:
        v = d.speed + jnp.clip(v - d.speed, -accel, accel)
    if turn_accel:
        w = d.turn + jnp.clip(w - d.turn, -turn_accel, turn_accel)
    return v, w


def arc_point(p: jax.Array, heading: jax.Array, v: jax.Array, w: jax.Array, t) -> jax.Array:
    """Where the arc from p at `heading` with velocities (v, w) is at time t: the chord of angle w t, of
    length v t sinc(w t / 2), along the heading turned by w t / 2 (stable at w = 0)."""
    half = 0.5 * w * t
    return p + v * t * jnp.sinc(half / jnp.pi) * direction(heading + half)


def sagitta(v: jax.Array, w: jax.Array) -> jax.Array:
    """The most a chord of the step's polyline strays from its arc: R (1 - cos(phi / 2)) for radius R =
    |v / w| and chord angle phi = w / CHORDS, written as |v w| / (8 CHORDS^2) sinc^2 (stable at w = 0)."""
    x = jnp.abs(w) / (4 * CHORDS)
    return jnp.abs(v * w) / (8 * CHORDS**2) * jnp.sinc(x / jnp.pi) ** 2


def move(occ: jax.Array, p: jax.Array, d: Drive, v: jax.Array, w: jax.Array, radius: float):
    """One step on the arc: (new centre, contact, times float32[4], points float32[4, 2], new Drive).

    The knots are the polyline's (stopped at the first contact), reached at the times given, so the
    obstacles' exact collision test takes them unchanged."""
    p1 = arc_point(p, d.heading, v, w, 0.5)
    p2 = arc_point(p, d.heading, v, w, 1.0)
    ta, qa, hit_a = body.advance(occ, p, p1 - p, radius)
    tb, qb, hit_b = body.advance(occ, qa, jnp.where(hit_a, 0.0, p2 - p1), radius)
    hit = hit_a | hit_b
    times = jnp.stack([0.0, 0.5 * ta, 0.5 * ta + 0.5 * tb, 1.0]).astype(jnp.float32)
    moving = jnp.where(hit, times[2], 1.0)  # when it stopped
    nxt = Drive(heading=wrap(d.heading + w * moving), speed=jnp.where(hit, 0.0, v), turn=jnp.where(hit, 0.0, w))
    return qb, hit, times, jnp.stack([p, qa, qb, qb]), nxt


def to_robot(vec: jax.Array, heading: jax.Array) -> jax.Array:
    """A map-frame vector (row, col) in the robot's frame: (across, along) the heading, "across" being
    `direction(heading + pi / 2)`, where a positive turn rate turns it. The robot's own patch is drawn
    in this frame; at heading 0 the two frames agree."""
    c, s = jnp.cos(heading), jnp.sin(heading)
    return jnp.stack([c * vec[0] - s * vec[1], s * vec[0] + c * vec[1]])


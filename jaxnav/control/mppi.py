"""Sampling model-predictive control (MPPI) as Nav2's MPPI controller does it, batched over episodes.

Every step, for every agent: `samples` control sequences of `horizon` steps are drawn around a nominal
sequence (Gaussian noise of std `noise` per action axis, clipped to the action box; sample 0 is the
nominal itself), rolled forward under the agent's own kinematics, and scored by critics. The new nominal
is the softmin-weighted mean of the samples, weights exp(-(S - min S) / temperature); the agent takes its
first action, and the rest, shifted by one step, warm-starts the next step (the controller's memory).

The model is the environment's own, without its collision test: a holonomic agent moves by its velocity
(`nav.velocity`), a diff-drive one by `drive.command` (its speed, turn and acceleration limits) along the
arc (`drive.arc_point`). The discs, and in a fleet the other robots it sees, roll forward at their
current velocity.

Critics, summed over the horizon (lengths in cells):
- progress: the geodesic distance to the goal (on the cells the body fits in) at each point, w_goal / H;
- walls: the clearance c (the wall distance, bilinear, less the body's radius) costs `COLLISION` where c <
  `margin` and w_wall (inflation - c) within `inflation`, as Nav2's obstacles critic;
- discs: the same against the discs' edges, weighted w_disc;
- smoothness: w_smooth |a_t - a_{t-1}|^2, and Nav2's gamma / noise^2 <nominal, noise> control cost.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav import compiler
from jaxnav.control.controllers import Controller
from jaxnav.env import drive, nav
from jaxnav.env.robot import fits
from jaxnav.maps import geodesic
from jaxnav.maps.grid import wall_distance

COLLISION = 1e4  # a point closer than the margin: Nav2's collision cost, scaled to these critics


@dataclasses.dataclass(frozen=True)
class MppiSpec:
    """MPPI's settings (eval.py's --mppi-* flags). Tuned on the training bank only (docs/safety.md)."""

    samples: int = 128  # K sampled sequences per agent and step
    horizon: int = 16  # H steps each
    temperature: float = 0.3  # softmin selectiveness (0: the best sample; large: the plain mean)
    noise: float = 0.4  # std of the sampled perturbation per action axis
    gamma: float = 0.015  # Nav2's control-cost weight
    w_goal: float = 4.0  # progress
    w_wall: float = 0.5  # wall repulsion within `inflation`
    w_disc: float = 4.0  # disc repulsion within `inflation`
    w_smooth: float = 0.5
    margin: float = 0.2  # cells of clearance below which a point collides
    inflation: float = 1.0  # cells of clearance within which repulsion applies

    def check(self) -> None:
        """ValueError naming the setting out of range."""
        bounds = {"samples": (2, 8192), "horizon": (1, 256), "temperature": (1e-4, 1e4), "noise": (0.0, 4.0),
                  "gamma": (0.0, 10.0), "w_goal": (0.0, 1e4), "w_wall": (0.0, 1e4), "w_disc": (0.0, 1e4),
                  "w_smooth": (0.0, 1e4), "margin": (0.0, 8.0), "inflation": (0.0, 16.0)}
        for name, (lo, hi) in bounds.items():
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ValueError(f"--mppi-{name.replace('_', '-')} must be in [{lo:g}, {hi:g}], got {v}")


@struct.dataclass
class MppiParams:
    """What MPPI knows of one map: its fields and the agent's kinematics."""

    wall_dist: jax.Array  # float32[H + 2, W + 2], `signed_clearance`, `ringed` by a wall
    goal_cells: jax.Array  # int32[G, 2], the episodes' goal cells ...
    fields: jax.Array  # float32[G, H + 2, W + 2], ... their geodesic distance (cells the body fits in), walls
    # filled, `ringed` by their largest value
    radius: jax.Array  # the body's radius
    hit: jax.Array  # the agent's centre and a disc's closer than this collide (`nav.hit_radius`)
    max_speed: jax.Array
    max_turn: jax.Array
    temperature: jax.Array
    noise: jax.Array
    gamma: jax.Array
    weights: jax.Array  # float32[4]: w_goal, w_wall, w_disc, w_smooth
    margin: jax.Array
    inflation: jax.Array
    samples: int = struct.field(pytree_node=False, default=128)
    horizon: int = struct.field(pytree_node=False, default=16)
    diff: bool = struct.field(pytree_node=False, default=False)
    reverse: bool = struct.field(pytree_node=False, default=False)
    max_accel: float = struct.field(pytree_node=False, default=0.0)
    max_turn_accel: float = struct.field(pytree_node=False, default=0.0)


@struct.dataclass
class Memory:
    """Each agent's warm start: its nominal sequence and its noise key."""

    nominal: jax.Array  # float32[B, H, 2]
    key: jax.Array  # uint32[B, 2]


def filled(field: np.ndarray, rings: int = 2) -> np.ndarray:
    """A distance field with its unreachable cells given values that continue it: `rings` rings into the
    walls at one more than their least finite neighbour, the rest at the largest finite value + rings + 1,
    so that a bilinear sample beside a wall stays near the free side's value."""
    f = np.array(field, np.float64)
    big = (np.max(f[np.isfinite(f)]) if np.isfinite(f).any() else 0.0) + rings + 1
    for _ in range(rings):
        pad = np.pad(f, 1, constant_values=np.inf)
        h, w = f.shape
        near = np.min([pad[1 + di:1 + di + h, 1 + dj:1 + dj + w] for di in (-1, 0, 1) for dj in (-1, 0, 1)], axis=0)
        f = np.where(np.isfinite(f), f, near + 1.0)
    return np.where(np.isfinite(f), f, big).astype(np.float32)


def make(env_params: nav.EnvParams, blocked: np.ndarray, goals: np.ndarray, spec: MppiSpec = MppiSpec()) -> MppiParams:
    """MPPI for one map's params and the episodes' goals [n, 2] (one geodesic field per goal cell)."""
    if nav.num_maps(env_params) != 1:
        raise ValueError("the mppi controller plans on one map, not a bank")
    spec.check()
    blocked = np.asarray(blocked, bool)
    wd = wall_distance(blocked)
    rb = env_params.robot
    fit = blocked | ~fits(wd, rb.radius) if rb.radius else blocked
    cells = np.unique(np.floor(np.asarray(goals)).astype(np.int32), axis=0)
    fields = compiler.jit(jax.vmap(geodesic.distance_field, (None, 0)))(jnp.asarray(fit), jnp.asarray(cells))
    fields = np.stack([filled(f) for f in np.asarray(fields)])
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return MppiParams(wall_dist=f32(ringed(signed_clearance(blocked), -0.5)), goal_cells=jnp.asarray(cells),
                      fields=f32(ringed(fields, fields.max())), radius=f32(rb.radius),
                      hit=f32(nav.hit_radius(env_params)), max_speed=f32(rb.max_speed), max_turn=f32(rb.max_turn),
                      temperature=f32(spec.temperature), noise=f32(spec.noise), gamma=f32(spec.gamma),
                      weights=f32([spec.w_goal, spec.w_wall, spec.w_disc, spec.w_smooth]), margin=f32(spec.margin),
                      inflation=f32(spec.inflation), samples=spec.samples, horizon=spec.horizon,
                      diff=rb.drive == "diff", reverse=rb.reverse, max_accel=rb.max_accel,
                      max_turn_accel=rb.max_turn_accel)


def sample_at(grid: jax.Array, pts: jax.Array) -> jax.Array:
    """Bilinear samples at points [..., 2] (row, col) of a cell-centred grid padded by one ring (`ringed`):
    past the map's edge the ring's value."""
    coords = jnp.moveaxis(pts, -1, 0) + 0.5
    return jax.scipy.ndimage.map_coordinates(grid, list(coords), order=1, mode="nearest")


def ringed(grid: np.ndarray, outside: float) -> np.ndarray:
    """A grid [..., H, W] padded by one ring valued `outside` (what a sample past the edge meets)."""
    pad = [(0, 0)] * (grid.ndim - 2) + [(1, 1), (1, 1)]
    return np.pad(np.asarray(grid, np.float32), pad, constant_values=outside)


def signed_clearance(blocked: np.ndarray) -> np.ndarray:
    """The wall distance of free cells and minus the distance to the nearest free square of blocked ones:
    bilinear samples of it cross 0 on a wall's face (the plain distance field would give 0.25 there)."""
    inside = wall_distance(~blocked) if blocked.any() else np.zeros(blocked.shape, np.float32)
    return np.where(blocked, -inside, wall_distance(blocked)).astype(np.float32)


def roll(p: MppiParams, state: nav.EnvState, actions: jax.Array) -> jax.Array:
    """The agent's positions [H, 2] after each action of a sequence [H, 2] under its kinematics."""
    a = jnp.clip(actions, -1.0, 1.0)
    if not p.diff:
        return state.pos + jnp.cumsum(p.max_speed * a, axis=0)

    def step(carry, act):
        pos, d = carry
        v, w = drive.command(act, d, p.max_speed, p.max_turn, p.reverse, p.max_accel, p.max_turn_accel)
        nxt = drive.arc_point(pos, d.heading, v, w, 1.0)
        return (nxt, drive.Drive(heading=drive.wrap(d.heading + w), speed=v, turn=w)), nxt

    return jax.lax.scan(step, (state.pos, state.drive), a)[1]


def critics(p: MppiParams, state: nav.EnvState, field: jax.Array, actions: jax.Array, prev: jax.Array) -> jax.Array:
    """The cost of one sampled sequence [H, 2] (`prev`: the action before it)."""
    pts = roll(p, state, actions)
    w_goal, w_wall, w_disc, w_smooth = p.weights[0], p.weights[1], p.weights[2], p.weights[3]
    progress = w_goal * jnp.mean(sample_at(field, pts))
    wall = sample_at(p.wall_dist, pts) - p.radius
    t = jnp.arange(1, p.horizon + 1, dtype=jnp.float32)[:, None, None]
    centres = state.obstacles.pos[None] + t * state.obstacles.vel[None]  # [H, K, 2]
    if centres.shape[1]:
        edge = jnp.sqrt(jnp.min(jnp.sum((centres - pts[:, None]) ** 2, axis=-1), axis=1)) - p.hit
    else:
        edge = jnp.full(p.horizon, jnp.inf)
    near = lambda c, w: jnp.where(c < p.margin, COLLISION, w * jnp.maximum(p.inflation - c, 0.0))
    d = jnp.diff(jnp.concatenate([prev[None], jnp.clip(actions, -1.0, 1.0)]), axis=0)
    return progress + jnp.sum(near(wall, w_wall) + near(edge, w_disc)) + w_smooth * jnp.sum(d * d)


def plan_one(p: MppiParams, state: nav.EnvState, nominal: jax.Array, key: jax.Array) -> jax.Array:
    """One agent's MPPI update: the new nominal sequence [H, 2]."""
    eps = p.noise * jax.random.normal(key, (p.samples, p.horizon, 2), jnp.float32)
    eps = eps.at[0].set(0.0)  # the nominal itself is always a candidate
    seqs = jnp.clip(nominal[None] + eps, -1.0, 1.0)
    eps = seqs - nominal[None]
    goal = jnp.floor(state.goal).astype(jnp.int32)
    field = p.fields[jnp.argmax(jnp.all(p.goal_cells == goal, axis=1))]
    prev = nominal[0]
    cost = jax.vmap(lambda s: critics(p, state, field, s, prev))(seqs)
    cost = cost + p.gamma / jnp.maximum(p.noise * p.noise, 1e-6) * jnp.sum(nominal[None] * eps, axis=(1, 2))
    w = jax.nn.softmax(-(cost - jnp.min(cost)) / p.temperature)
    return jnp.einsum("k,khc->hc", w, seqs)


def init(p: MppiParams, state: nav.EnvState) -> Memory:
    """The memory of a batch of agents at their episodes' start: a standing nominal, keys by position."""
    n = state.pos.shape[0]
    rest = -1.0 if p.diff and not p.reverse else 0.0  # the action that stands still
    nominal = jnp.zeros((n, p.horizon, 2), jnp.float32).at[..., 0].set(rest)
    return Memory(nominal=nominal, key=jax.random.split(jax.random.PRNGKey(0), n))


def act(p: MppiParams, obs: nav.Observation, state: nav.EnvState, memory: Memory) -> tuple[jax.Array, Memory]:
    """Every agent's action and warm start (a batch)."""
    keys = jax.vmap(jax.random.split)(memory.key)
    nominal = jax.vmap(lambda s, u, k: plan_one(p, s, u, k))(state, memory.nominal, keys[:, 0])
    shifted = jnp.concatenate([nominal[:, 1:], nominal[:, -1:]], axis=1)
    return nominal[:, 0], Memory(nominal=shifted, key=keys[:, 1])


def controller(env_params: nav.EnvParams, blocked: np.ndarray, goals: np.ndarray, spec: MppiSpec = MppiSpec()) -> Controller:
    """The MPPI controller (`make`) as `rollout` runs it, with its memory."""
    return Controller("mppi", act, make(env_params, blocked, goals, spec), init)

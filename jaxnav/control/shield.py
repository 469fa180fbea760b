"""A safety shield over any controller's action: a pure function a robot can run beside its policy.

Each step it checks the proposed action over a short horizon, under the agent's own kinematics (a
holonomic agent moves by its velocity, a diff-drive one on its arcs within its speed, turn and
acceleration limits), against the walls and the discs' courses at their current velocity (bouncing off
walls as the environment's discs do; a fleet's other robots straight on). An action is safe when
its first step keeps clear and, after it, the agent can keep clear for the rest of the horizon either by
holding the action or by braking (with the options, also by an escape action held, or by a retreat: turning
on the spot, then straight on at full speed, as a forward-only robot backs out of a corridor). The course
is sampled `SUBSTEPS` times a step; `margin` covers what moves between two samples. A safe proposal
passes unchanged; otherwise the shield takes the nearest safe action (in action space) from a fixed set
of candidates under the same kinematics, braking last. When no candidate is safe it takes the one that
keeps clear longest: a disc still hits a robot that brakes, so braking then only gives up the last chance
to evade (over the learned diff-drive robot among 8 discs on scatter-10, collisions 14.0% with braking,
3.3% with this: docs/safety.md).

The walls are measured exactly: the distance from a sampled centre to the nearest blocked square around
it (the cells of `body.window`), which must exceed the body's radius and the margin.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.control import recovery, rollout
from jaxnav.control.controllers import Controller
from jaxnav.env import drive, nav, obstacles, physics

SUBSTEPS = 4  # samples of the course per step
DIRECTIONS = 16  # holonomic candidates: this many headings at full and half speed


@dataclasses.dataclass(frozen=True)
class ShieldSpec:
    """The shield's settings (--shield-horizon, --shield-margin, --shield-escapes, --shield-retreats,
    --shield-prioritized)."""

    horizon: int = 3  # steps checked
    margin: float = 0.25  # cells kept beyond contact
    escapes: bool = False  # after the first step, also each escape action held, not only the same or braking
    retreats: bool = False  # after the first step, also turning on the spot and then driving straight away
    prioritized: bool = False  # in a fleet, each robot checks against the actions those before it have chosen
    recover: int = 0  # > 0: after this many steps without progress, steer to the plan's next cell as long (`recovery`)

    @staticmethod
    def add_flags(g, fleets: bool = True, memory: bool = True) -> None:
        """--shield-horizon, --shield-margin, --shield-escapes, --shield-retreats, (`memory`) --shield-recover
        and (`fleets`) --shield-prioritized on an argparse parser or group (eval.py and jaxnav-export, each
        with its own --shield)."""
        g.add_argument("--shield-horizon", type=int, default=ShieldSpec.horizon,
                       help="--shield: steps checked (default: %(default)s)")
        g.add_argument("--shield-margin", type=float, default=ShieldSpec.margin,
                       help="--shield: cells kept beyond contact (default: %(default)s)")
        g.add_argument("--shield-escapes", action="store_true", help="--shield: after an action's first step, also "
                       "try holding each of a few escape actions (hard turns, other headings), not only the same "
                       "or braking (about 4x the shield's compute)")
        g.add_argument("--shield-retreats", action="store_true", help="--shield: after an action's first step, also "
                       "try turning on the spot for 1 to a half turn's steps and then driving straight on at full "
                       "speed: how a forward-only robot backs out of a corridor a disc comes down (diff drive; a "
                       "holonomic agent drives away in 8 directions)")
        if memory:
            g.add_argument("--shield-recover", type=int, default=ShieldSpec.recover, metavar="N",
                           help="--shield: a robot that has not moved a cell in N steps steers for N steps to the "
                           "next cell of the guidance's plan, checked by the shield, as Nav2's progress checker hands "
                           "a stuck robot to a recovery (default 0: off)")
        if not fleets:
            return
        g.add_argument("--shield-prioritized", action="store_true", help="--shield, in a fleet: robot 0 first, each "
                       "robot checks its action against the shielded actions the robots before it have just chosen "
                       "(the others at their last velocity)")

    @classmethod
    def of_flags(cls, on: bool, ns) -> ShieldSpec | None:
        """The shield asked for by --shield (`on`) and the settings `add_flags` adds, parsed into `ns` (None
        when off; ValueError naming a setting out of range, or given without --shield)."""
        asked = {f.name: getattr(ns, f"shield_{f.name}", f.default)  # a flag not added: its default
                 for f in dataclasses.fields(cls)}
        if not on:
            for name, value in asked.items():
                if value != getattr(cls, name):
                    raise ValueError(f"--shield-{name}: only with --shield")
            return None
        spec = cls(**asked)
        spec.check()
        return spec

    def check(self) -> None:
        """ValueError naming the setting out of range."""
        if not 1 <= self.horizon <= 64:
            raise ValueError(f"--shield-horizon must be in [1, 64], got {self.horizon}")
        if not 0 <= self.margin <= 4:
            raise ValueError(f"--shield-margin must be in [0, 4] cells, got {self.margin}")
        if not 0 <= self.recover <= 10_000:
            raise ValueError(f"--shield-recover must be in [0, 10000] steps, got {self.recover}")


@struct.dataclass
class ShieldParams:
    """What the shield knows: the padded occupancy and the agent's kinematics and size."""

    occupancy: jax.Array  # the environment's padded occupancy (`physics.is_blocked`)
    disc_grid: jax.Array  # where a disc's centre may not be (`obstacles.bounce`); [1, 1]: courses do not bounce
    radius: jax.Array  # the body's radius (0: a point)
    hit: jax.Array  # a disc's centre closer than this collides (`nav.hit_radius`)
    max_speed: jax.Array
    max_turn: jax.Array
    margin: jax.Array  # cells kept beyond contact
    candidates: jax.Array  # float32[C, 2], the fixed set; the last brakes
    escapes: jax.Array  # float32[E, 2], the continuations after a first step besides holding it (the last brakes)
    retreats: jax.Array  # float32[R, horizon - 1, 2], more continuations, step by step (R = 0: none)
    plan: recovery.Plan | None  # what the recovery steers by (None without one)
    horizon: int = struct.field(pytree_node=False, default=3)  # steps checked
    window: int = struct.field(pytree_node=False, default=2)  # cells around a sample searched for walls
    diff: bool = struct.field(pytree_node=False, default=False)
    reverse: bool = struct.field(pytree_node=False, default=False)
    max_accel: float = struct.field(pytree_node=False, default=0.0)
    max_turn_accel: float = struct.field(pytree_node=False, default=0.0)
    agents: int = struct.field(pytree_node=False, default=0)  # > 0: prioritized over fleets of this many robots
    recover: int = struct.field(pytree_node=False, default=0)  # > 0: the recovery's patience (`ShieldSpec.recover`)


def brake(diff: bool, reverse: bool) -> np.ndarray:
    """The action that asks for standing still: zero velocity (forward-only diff drive: speed action -1)."""
    return np.array([-1.0 if diff and not reverse else 0.0, 0.0], np.float32)


def candidates(diff: bool, reverse: bool) -> np.ndarray:
    """float32[C, 2]: the fixed candidate set, braking last. Holonomic: `DIRECTIONS` headings at full and
    half speed (the box's largest action along each); diff drive: a 5 x 5 grid of (speed, turn) actions."""
    if diff:
        grid = np.linspace(-1.0, 1.0, 5)
        out = np.array([(v, w) for v in grid for w in grid], np.float32)
    else:
        ang = 2 * np.pi * np.arange(DIRECTIONS) / DIRECTIONS
        unit = np.stack([np.sin(ang), np.cos(ang)], 1)
        unit = unit / np.max(np.abs(unit), axis=1, keepdims=True)
        out = np.concatenate([unit, 0.5 * unit]).astype(np.float32)
    stop = brake(diff, reverse)
    out = out[~np.all(out == stop, axis=1)]
    return np.concatenate([out, stop[None]])


def escapes(diff: bool, reverse: bool) -> np.ndarray:
    """float32[E, 2]: the escape continuations, braking last. Holonomic: 8 headings at full speed; diff drive:
    full speed with a hard turn either way or straight, a hard turn on the spot either way."""
    if diff:
        out = np.array([(1, -1), (1, 0), (1, 1), (0, -1), (0, 1)], np.float32)
        if not reverse:  # a forward-only robot's speed action maps [-1, 1] to [0, max]: 0 is half speed
            out[3:, 0] = -1.0
    else:
        ang = 2 * np.pi * np.arange(8) / 8
        unit = np.stack([np.sin(ang), np.cos(ang)], 1)
        out = (unit / np.max(np.abs(unit), axis=1, keepdims=True)).astype(np.float32)
    return np.concatenate([out, brake(diff, reverse)[None]])


def retreats(diff: bool, reverse: bool, max_turn: float, steps: int) -> np.ndarray:
    """float32[R, steps, 2]: the retreat continuations. Diff drive: a hard turn on the spot either way for
    k = 1 .. (a half turn's steps, at most `steps`) steps, then straight on at full speed; holonomic: the 8
    headings of `escapes` at full speed."""
    if not diff:
        return np.repeat(escapes(False, reverse)[:-1, None], steps, axis=1)
    spin = brake(True, reverse)[0]  # the speed action that stands
    out = []
    for k in range(1, min(int(math.ceil(math.pi / max_turn - 1e-6)), steps) + 1):
        for way in (-1.0, 1.0):
            out.append([(spin, way)] * k + [(1.0, 0.0)] * (steps - k))
    return np.asarray(out, np.float32).reshape(-1, steps, 2)


def make(env_params: nav.EnvParams, spec: ShieldSpec = ShieldSpec(), agents: int = 0) -> ShieldParams:
    """The shield for one environment's params (one map); `agents`: a fleet's robots (its batches are whole
    fleets, robot 0 first), which `spec.prioritized` needs."""
    if nav.num_maps(env_params) != 1:
        raise ValueError("the shield checks one map, not a bank")
    spec.check()
    if spec.prioritized and agents < 2:
        raise ValueError("--shield-prioritized: only for a fleet (--agents)")
    horizon, margin = spec.horizon, spec.margin
    rb = env_params.robot
    diff = rb.drive == "diff"
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    grid = env_params.map.disc_grid
    grid = grid if grid.shape == env_params.map.occupancy.shape else jnp.zeros((1, 1), jnp.float32)
    return ShieldParams(occupancy=env_params.map.occupancy, disc_grid=grid, radius=f32(rb.radius),
                        hit=f32(nav.hit_radius(env_params)),
                        max_speed=f32(rb.max_speed), max_turn=f32(rb.max_turn), margin=f32(margin),
                        candidates=jnp.asarray(candidates(diff, rb.reverse)),
                        escapes=jnp.asarray(escapes(diff, rb.reverse) if spec.escapes else brake(diff, rb.reverse)[None]),
                        retreats=jnp.asarray(retreats(diff, rb.reverse, float(rb.max_turn), horizon - 1) if spec.retreats
                                             else np.zeros((0, max(horizon - 1, 0), 2), np.float32)),
                        plan=recovery.plan_of(env_params) if spec.recover else None, horizon=horizon, recover=spec.recover,
                        window=int(math.ceil(rb.radius + margin)) + 1, diff=diff, reverse=rb.reverse,
                        max_accel=rb.max_accel, max_turn_accel=rb.max_turn_accel,
                        agents=agents if spec.prioritized else 0)


def course(p: ShieldParams, pos: jax.Array, d: drive.Drive | None, actions: jax.Array):
    """The centre's samples [S T, 2] over the steps' actions [T, 2] (S = `SUBSTEPS` a step), and the drive
    state after them."""
    frac = jnp.arange(1, SUBSTEPS + 1, dtype=jnp.float32) / SUBSTEPS

    def step(carry, a):
        q, dd = carry
        if not p.diff:
            v = p.max_speed * jnp.clip(a, -1.0, 1.0)
            return (q + v, dd), q + frac[:, None] * v
        v, w = drive.command(a, dd, p.max_speed, p.max_turn, p.reverse, p.max_accel, p.max_turn_accel)
        pts = jax.vmap(lambda t: drive.arc_point(q, dd.heading, v, w, t))(frac)
        return (pts[-1], drive.Drive(heading=drive.wrap(dd.heading + w), speed=v, turn=w)), pts

    carry, pts = (pos, d), []
    for a in actions:  # unrolled: a few steps, and a graph an ONNX runtime runs without a loop
        carry, q = step(carry, a)
        pts.append(q)
    return jnp.concatenate(pts), carry[1]


def blocked_at(occ: jax.Array, cells: jax.Array) -> jax.Array:
    """`physics.is_blocked` for cells [n, 2], written without a boolean select (which onnxruntime lacks)."""
    i, j = cells[:, 0] + physics.PAD, cells[:, 1] + physics.PAD
    inside = (i >= 0) & (i < occ.shape[0]) & (j >= 0) & (j < occ.shape[1])
    return ~inside | (occ[jnp.clip(i, 0, occ.shape[0] - 1), jnp.clip(j, 0, occ.shape[1] - 1)] > 0.5)


def wall_clearance(p: ShieldParams, q: jax.Array) -> jax.Array:
    """Exact distance from a point to the nearest blocked square within `window` cells of its own (at
    least `window` - 0.5 when none is)."""
    base = jnp.floor(q).astype(jnp.int32)
    off = jnp.arange(-p.window, p.window + 1, dtype=jnp.int32)
    corners = (base + jnp.stack(jnp.meshgrid(off, off, indexing="ij"), -1).reshape(-1, 2)).astype(jnp.float32)
    blocked = blocked_at(p.occupancy, corners.astype(jnp.int32))
    gap = jnp.maximum(jnp.abs(q - (corners + 0.5)) - 0.5, 0.0)
    d = jnp.sqrt(jnp.sum(gap * gap, axis=-1))
    return jnp.minimum(jnp.min(jnp.where(blocked, d, jnp.inf)), p.window - 0.5)


def disc_courses(p: ShieldParams, obs: obstacles.Obstacles, steps: int) -> jax.Array:
    """The discs' centres [S T, K, 2] at the course's samples over `steps` steps: each on its straight
    course, bouncing off the walls as the environment's discs do (`obstacles.advance`; without a disc grid,
    a fleet's other robots, at constant velocity)."""
    frac = jnp.arange(1, SUBSTEPS + 1, dtype=jnp.float32) / SUBSTEPS
    out = []
    for _ in range(steps):
        if p.disc_grid.shape == (1, 1):
            out.append(obs.pos[None] + frac[:, None, None] * obs.vel[None])
            obs = obs.replace(pos=obs.pos + obs.vel, prev=obs.pos)
            continue
        nxt, times, points = obstacles.advance(p.disc_grid, obs)
        at = jax.vmap(lambda t, q: jnp.stack([jnp.interp(frac, t, q[:, 0]), jnp.interp(frac, t, q[:, 1])], -1))
        out.append(jnp.moveaxis(at(times, points), 0, 1))  # [S, K, 2]
        obs = nxt
    return jnp.concatenate(out)


def clear_samples(p: ShieldParams, pts: jax.Array, centres: jax.Array) -> jax.Array:
    """bool[S T]: whether each sample of `pts` [S T, 2] keeps clear of the walls and of the discs at
    `centres` [S T, K, 2]."""
    ok = jax.vmap(lambda q: wall_clearance(p, q))(pts) > p.radius + p.margin
    if centres.shape[1]:
        ok &= jnp.all(jnp.sum((centres - pts[:, None]) ** 2, axis=-1) > (p.hit + p.margin) ** 2, axis=1)
    return ok


def clear(p: ShieldParams, pts: jax.Array, centres: jax.Array) -> jax.Array:
    """Whether the samples `pts` [S T, 2] keep clear of the walls and of the discs at `centres` [S T, K, 2]."""
    return jnp.all(clear_samples(p, pts, centres))


def clear_for(ok: jax.Array) -> jax.Array:
    """int32: how many samples a course keeps clear before its first unclear one (all of them when none is)."""
    return jnp.argmin(jnp.concatenate([ok, jnp.zeros(1, bool)])).astype(jnp.int32)


def lasts(p: ShieldParams, state: nav.EnvState, action: jax.Array, centres: jax.Array) -> jax.Array:
    """int32: how many of the horizon's samples the action keeps clear, holding it or, after its first
    step, braking (or, with escapes, holding any escape action; with retreats, any retreat), whichever lasts
    longest (`centres`: the discs' courses, `disc_courses`). All of them (`SUBSTEPS` x horizon) is safe."""
    first, d1 = course(p, state.pos, state.drive, action[None])
    ok = clear_samples(p, first, centres[:SUBSTEPS])
    if p.horizon == 1:
        return clear_for(ok)
    rest, later = p.horizon - 1, centres[SUBSTEPS:]

    def then(b):  # b: an action held, or one for each step
        pts, _ = course(p, first[-1], d1, jnp.broadcast_to(b, (rest, 2)))
        return clear_for(jnp.concatenate([ok, clear_samples(p, pts, later)]))

    if p.escapes.shape[0] == 1:  # braking only: written out, the graph the ONNX export has always had
        best = jnp.maximum(then(action), then(p.escapes[0]))
    else:
        best = jnp.maximum(then(action), jnp.max(jax.vmap(then)(p.escapes)))
    if p.retreats.shape[0]:
        best = jnp.maximum(best, jnp.max(jax.vmap(then)(p.retreats)))
    return best


def safe(p: ShieldParams, state: nav.EnvState, action: jax.Array, centres: jax.Array | None = None) -> jax.Array:
    """Whether one agent's action is safe: its first step clear, then holding it, braking or (with escapes)
    an escape action clear (`lasts`; `centres`: the discs' courses, `disc_courses`, computed when not given)."""
    if centres is None:
        centres = disc_courses(p, state.obstacles, p.horizon)
    return lasts(p, state, action, centres) == SUBSTEPS * p.horizon


def shield_one(p: ShieldParams, state: nav.EnvState, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One agent's (shielded action, whether the shield changed it). When no candidate is safe, the one
    that keeps clear longest (the nearest of those): the last moment to evade is often past when braking
    alone is checked, since a disc still hits a robot that stands."""
    action = jnp.clip(jnp.nan_to_num(action.astype(jnp.float32)), -1.0, 1.0)
    centres = disc_courses(p, state.obstacles, p.horizon)
    ok = safe(p, state, action, centres)
    last = jax.vmap(lambda a: lasts(p, state, a, centres))(p.candidates)
    dist = jnp.sum((p.candidates - action) ** 2, axis=1).at[-1].set(1e9)  # braking last among equals
    best = jnp.max(last)
    pick = jnp.argmin(jnp.where(last == best, dist, jnp.inf))
    return jnp.where(ok, action, p.candidates[pick]), ~ok


def shield_fleet(p: ShieldParams, robots: nav.EnvState, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One fleet's shielded actions [N, 2] and changes, bool[N], robot 0 first: each robot sees the robots
    before it at the velocity of the action they have just been given (its first step, wall contact
    aside), the rest at their last step's, as prioritized replanning does."""
    n = robots.pos.shape[0]
    seen = robots.obstacles  # [N, M, 2]: each robot's nearest others; which robots they are, from their centres
    who = jnp.argmin(jnp.sum((seen.pos[:, :, None] - robots.pos[None, None]) ** 2, axis=-1), axis=-1)  # [N, M]

    def one(i, carry):
        out, changed, vel = carry
        me = jax.tree_util.tree_map(lambda x: x[i], robots)
        known = jnp.where((who[i] < i)[:, None], vel[who[i]], seen.vel[i])
        a, c = shield_one(p, me.replace(obstacles=me.obstacles.replace(vel=known)), action[i])
        first, _ = course(p, me.pos, me.drive, a[None])
        return out.at[i].set(a), changed.at[i].set(c), vel.at[i].set(first[-1] - me.pos)

    start = (jnp.zeros((n, 2), jnp.float32), jnp.zeros(n, bool), jnp.zeros((n, 2), jnp.float32))
    out, changed, _ = jax.lax.fori_loop(0, n, one, start)
    return out, changed


def apply(p: ShieldParams, state: nav.EnvState, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A batch's shielded actions [B, 2] and where the shield intervened, bool[B] (prioritized: the batch is
    whole fleets of `p.agents`, each in order)."""
    if not p.agents:
        return jax.vmap(lambda s, a: shield_one(p, s, a))(state, action)
    fleets = jax.tree_util.tree_map(lambda x: x.reshape((-1, p.agents) + x.shape[1:]), (state, action))
    out, changed = jax.vmap(lambda r, a: shield_fleet(p, r, a))(*fleets)
    return out.reshape(-1, 2), changed.reshape(-1)


@struct.dataclass
class Memory:
    """The shielded controller's memory: the inner controller's, the interventions counted and the
    recovery's progress checker (() without one)."""

    inner: object
    interventions: jax.Array  # int32[B]
    progress: object = ()


def wrap(ctrl: Controller, p: ShieldParams) -> Controller:
    """`ctrl` with the shield over its actions ("<name> + shield"), counting interventions in its memory;
    with `p.recover`, under the recovery behaviour (`recovery`) too."""

    def init(params, state):
        return Memory(inner=rollout.start_memory(ctrl.init, params[0], state),
                      interventions=jnp.zeros(state.pos.shape[0], jnp.int32),
                      progress=recovery.start(state) if p.recover else ())

    def act(params, obs, state, memory):
        inner_params, sp = params
        a, inner = rollout.decide(ctrl.act, ctrl.init, inner_params, obs, state, memory.inner)
        progress = memory.progress
        if p.recover:
            progress = recovery.check(progress, state.pos, p.recover)
            a = recovery.act(progress, sp.plan, state, obs, a)
        a, changed = apply(sp, state, a)
        return a, Memory(inner=inner, interventions=memory.interventions + changed, progress=progress)

    return Controller(f"{ctrl.name} + shield", act, (ctrl.params, p), init)

"""Controllers for evaluation: the learned policy and two baselines that learn nothing.

Each is a `Controller`: `act(params, obs, state) -> action` over a batch of environments, the signature
`rollout` runs, so every evaluation path runs all of them unchanged and on the same episodes.

- `policy`: the trained actor; it reads the observation only.
- `follow`: steer along the observed goal vector at full speed (the guidance with no learning on top).
- `replan`: the classical answer to moving obstacles. Every step it computes the exact shortest-path
  distance field to the goal on the current occupancy (the static map plus the cells the obstacles'
  discs, inflated by `INFLATE`, overlap now) and moves at full speed towards the neighbouring cell that
  starts the shortest path; with no path it waits. The field is the wavefront of `geodesic.distance_field`
  (8-connected, never cutting a corner, the collision rule), vmapped over the episodes: every agent plans
  in the same compiled step, on any device. Without obstacles nothing changes between steps, so it plans
  once per episode. It reads the full state (obstacle centres) that the learned policy never sees.
  With a `horizon` H it also knows their velocities and plans in time: a cell is blocked when a disc,
  on its straight-line course over the next H steps, covers it while the agent could be there.

Under differential drive both baselines steer the robot's kinematics (`pursue`): the follower tracks a
point one cell along the guidance vector, the replanners the next cell of their path, by pure pursuit
(turn rate 2 v sin(a) / L for a point at bearing a and distance L, the speed lowered where the turn rate
would pass its limit, turning on the spot where the point is behind). With a body they plan on the cells
its centre fits in, and treat a disc as larger by the robot's radius.
"""
from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav import compiler
from jaxnav.control import rollout
from jaxnav.env import drive, nav, obstacles, sparse
from jaxnav.env.robot import fits
from jaxnav.maps import geodesic
from jaxnav.maps.grid import wall_distance

NAMES = ("policy", "follow", "replan")
INFLATE = 0.5  # the replanner treats a disc as this much larger (an obstacle moves up to 0.5 cells a step)


class Controller(NamedTuple):
    """A controller and its parameters: `act(params, obs, state) -> action [B, 2]`; one with a memory
    (`init(params, state) -> memory` for a batch at its start) is `act(params, obs, state, memory) ->
    (action, memory)`."""

    name: str
    act: Callable
    params: Any
    init: Callable | None = None


def full_speed(direction: jax.Array) -> jax.Array:
    """The largest action in the [-1, 1]^2 box along `direction` [..., 2] (zero for a zero direction)."""
    m = jnp.max(jnp.abs(direction), axis=-1, keepdims=True)
    return jnp.where(m > 1e-9, direction / jnp.maximum(m, 1e-9), 0.0)


@struct.dataclass
class Kinematics:
    """What a baseline needs of a diff-drive robot to turn a heading into an action."""

    max_speed: jax.Array
    max_turn: jax.Array
    goal_scale: jax.Array  # the goal vector's d / (d + scale)
    reverse: bool = struct.field(pytree_node=False, default=False)


def kinematics(env_params: nav.EnvParams) -> Kinematics | None:
    """A diff-drive robot's `Kinematics` (None for a holonomic one: the action is the velocity)."""
    if env_params.robot.drive != "diff":
        return None
    rb = env_params.robot
    return Kinematics(max_speed=rb.max_speed, max_turn=rb.max_turn, goal_scale=env_params.goal_scale, reverse=rb.reverse)


def pursue(target: jax.Array, k: Kinematics) -> jax.Array:
    """The diff-drive action [..., 2] tracking a point `target` [..., 2] given in the robot's frame
    (across, along the heading: `drive.to_robot`) by pure pursuit."""
    across, along = target[..., 0], target[..., 1]
    dist = jnp.sqrt(across * across + along * along)
    bearing = jnp.arctan2(across, along)
    sin = jnp.sin(bearing)
    v = k.max_speed * jnp.maximum(jnp.cos(bearing), 0.0)
    v = jnp.minimum(v, k.max_turn * dist / jnp.maximum(2 * jnp.abs(sin), 1e-6))  # a turn rate within the limit
    w = jnp.clip(2 * v * sin / jnp.maximum(dist, 1e-6), -k.max_turn, k.max_turn)
    w = jnp.where(jnp.cos(bearing) <= 0, jnp.sign(sin) * k.max_turn, w)  # behind: turn on the spot
    v = jnp.where(dist < 1e-6, 0.0, v)
    a_v = v / k.max_speed if k.reverse else 2 * v / k.max_speed - 1
    return jnp.stack([a_v, w / k.max_turn], axis=-1)


def follow_act(k: Kinematics | None, obs: nav.Observation, state: nav.EnvState | None = None) -> jax.Array:
    """Full speed along the observed goal vector; under diff drive, pursuit of the point one cell along it
    (or of the goal itself when nearer: the vector's length d / (d + scale) tells d)."""
    if k is None:
        return full_speed(obs.goal)
    g = obs.goal[..., :2]
    r = jnp.linalg.norm(g, axis=-1, keepdims=True)
    unit = g / jnp.maximum(r, 1e-6)
    return pursue(unit * jnp.minimum(1.0, k.goal_scale * r / jnp.maximum(1 - r, 1e-6)), k)


def follow(env_params: nav.EnvParams | None = None) -> Controller:
    """The follower for the params' robot (holonomic without params)."""
    return Controller("follow", follow_act, None if env_params is None else kinematics(env_params))


@struct.dataclass
class ReplanParams:
    """What the replanner knows: the static map, its distance fields and the obstacles' size (one map)."""

    blocked: jax.Array  # bool[H, W], the static map
    radius: jax.Array  # obstacle radius + INFLATE: the disc a footprint covers
    goal_cells: jax.Array  # int32[G, 2], the episodes' goal cells ...
    static_fields: jax.Array  # float32[G, H, W], ... and their exact distance fields on the static map
    disc_count: int = struct.field(pytree_node=False, default=0)
    window: int = struct.field(pytree_node=False, default=0)  # 0: plan on the whole map; R: see `replan`
    horizon: int = struct.field(pytree_node=False, default=0)  # steps of the discs' course it foresees
    kinematics: Kinematics | None = None  # a diff-drive robot's (None: holonomic)


def replan(env_params: nav.EnvParams, blocked: np.ndarray, goals: np.ndarray, window: int = 0,
           horizon: int = 0) -> Controller:
    """The replanning controller for one map's params and the episodes' goals [n, 2].

    `window` 0 replans on the whole map every step (exact). `window` R > 0 replans on the (2R + 1)^2
    cells around the agent, with the obstacles inside them, and leaves the window through its border
    cells at their static shortest-path distance: the classical split into a global plan on the static
    map and a local plan around what moves, much cheaper per decision. The static fields (one per
    distinct goal cell, built here) are its plan when nothing moves. `horizon` H > 0 plans in time
    instead of on the discs' footprints now (`foreseen`)."""
    if nav.num_maps(env_params) != 1:
        raise ValueError("the replan controller plans on one map, not a bank")
    if window < 0:
        raise ValueError(f"the replan window must be >= 0, got {window}")
    if horizon < 0:
        raise ValueError(f"the replan horizon must be >= 0, got {horizon}")
    if env_params.robot.radius:  # plan on the cells the body's centre fits in
        blocked = np.asarray(blocked) | ~fits(wall_distance(np.asarray(blocked, bool)), env_params.robot.radius)
    b = jnp.asarray(blocked, bool)
    cells, fields = np.zeros((1, 2), np.int32), jnp.zeros((1, 1, 1), jnp.float32)
    if window or not env_params.discs.count:  # the whole-map replanner with obstacles needs no static field
        cells = np.unique(np.floor(np.asarray(goals)).astype(np.int32), axis=0)
        fields = compiler.jit(jax.vmap(geodesic.distance_field, (None, 0)))(b, jnp.asarray(cells))
    params = ReplanParams(blocked=b, radius=env_params.discs.radius + INFLATE + env_params.robot.radius,
                          goal_cells=jnp.asarray(cells), static_fields=fields, disc_count=env_params.discs.count,
                          window=window, horizon=horizon, kinematics=kinematics(env_params))
    return Controller("replan", replan_act, params)


def footprints(obs: obstacles.Obstacles, radius, horizon: int, shape: tuple[int, int], row0, col0) -> jax.Array:
    """bool[H + 1, h, w]: the cells of an h x w block (first cell (row0, col0)) the discs cover now and
    after 1 .. H steps at their current velocity (bounces not foreseen; a parked disc stays parked)."""
    t = jnp.arange(horizon + 1, dtype=jnp.float32)[:, None, None]
    centres = obs.pos[None] + t * obs.vel[None]
    return jax.vmap(lambda c: obstacles.blocked_cells(c, radius, shape, row0, col0))(centres)


def foreseen(feet: jax.Array, arrival: jax.Array) -> jax.Array:
    """bool[h, w]: the cells a disc covers (`feet`, [H + 1, h, w]) at some step while the agent could be
    there: from one step before its fastest arrival (every move diagonal: `arrival` / sqrt 2 steps) to one
    step after its slowest (`arrival`, the static 8-connected path cost from the agent). Beyond the
    horizon nothing is foreseen."""
    last = feet.shape[0] - 1
    covered = jnp.cumsum(feet, axis=0)  # covered[t]: at how many of steps 0 .. t a disc covers the cell
    a = jnp.where(jnp.isfinite(arrival), arrival, 0.0)
    lo = jnp.floor(a / np.sqrt(2.0)).astype(jnp.int32) - 1
    hi = jnp.minimum(jnp.ceil(a).astype(jnp.int32) + 1, last)
    upto = lambda t: jnp.take_along_axis(covered, jnp.clip(t, 0, last)[None], axis=0)[0]
    return (lo <= last) & (upto(hi) > jnp.where(lo > 0, upto(lo - 1), 0))


def obstacle_cells(p: ReplanParams, obs: obstacles.Obstacles, static: jax.Array, cell: jax.Array, row0,
                   col0) -> jax.Array:
    """The cells the replanner treats as taken by the discs, on a block of the map (`static`, its blocked
    cells; `cell`, the agent's in it): their footprints now, or with a horizon those it foresees."""
    if not p.horizon:
        return obstacles.blocked_cells(obs.pos, p.radius, static.shape, row0, col0)
    feet = footprints(obs, p.radius, p.horizon, static.shape, row0, col0)
    return foreseen(feet, geodesic.distance_field(static, cell))


def plan(p: ReplanParams, state: nav.EnvState) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One agent's plan: (blocked now, distance field, the agent's cell in them), on the whole map or on
    the window around the agent."""
    goal = jnp.floor(state.goal).astype(jnp.int32)
    h, w = p.blocked.shape
    cell = jnp.clip(jnp.floor(state.pos).astype(jnp.int32), 0, jnp.array([h - 1, w - 1]))
    if p.disc_count and not p.window:
        now = p.blocked | obstacle_cells(p, state.obstacles, p.blocked, cell, 0.0, 0.0)
        return now, geodesic.distance_field(now, goal, until=cell), cell
    static = p.static_fields[jnp.argmax(jnp.all(p.goal_cells == goal, axis=1))]
    if not p.disc_count:
        return p.blocked, static, cell
    r = p.window
    size = 2 * r + 1
    corner = cell - r  # the window's first cell in map coordinates (may lie outside the map)
    crop = lambda a, fill: jax.lax.dynamic_slice(jnp.pad(a, r, constant_values=fill), tuple(corner + r), (size, size))
    around = crop(p.blocked, True)
    now = around | obstacle_cells(p, state.obstacles, around, jnp.array([r, r]), corner[0], corner[1])
    ring = jnp.ones((size, size), bool).at[1:-1, 1:-1].set(False)
    exits = jnp.where(ring, crop(static, jnp.inf), jnp.inf)  # leave the window at the static distance
    local_goal = goal - corner
    inside = jnp.all((local_goal >= 0) & (local_goal < size))
    exits = jnp.where(inside, exits.at[jnp.clip(local_goal[0], 0, size - 1), jnp.clip(local_goal[1], 0, size - 1)]
                      .set(0.0), exits)
    return now, geodesic.relax(now, exits, until=jnp.array([r, r])), jnp.array([r, r])


def next_cell(blocked: jax.Array, field: jax.Array, cell: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(the step to the neighbouring cell that starts the cheapest path from `cell`, whether there is one).

    A move must be allowed on `blocked` (both cells free, and for a diagonal both orthogonal neighbours:
    the collision rule) and end on a cell with a finite distance."""
    h, w = blocked.shape
    steps = jnp.array([(di, dj) for di, dj, _ in geodesic.MOVES], jnp.int32)
    cost = jnp.array([c for _, _, c in geodesic.MOVES], jnp.float32)
    free = lambda c: ~jnp.where(jnp.all((c >= 0) & (c < jnp.array([h, w])), axis=-1),
                                blocked[jnp.clip(c[..., 0], 0, h - 1), jnp.clip(c[..., 1], 0, w - 1)], True)
    dest = cell + steps
    ok = free(dest) & free(cell + steps * jnp.array([1, 0])) & free(cell + steps * jnp.array([0, 1]))
    d = jnp.where(ok, field[jnp.clip(dest[:, 0], 0, h - 1), jnp.clip(dest[:, 1], 0, w - 1)] + cost, jnp.inf)
    best = jnp.argmin(d)
    return steps[best], jnp.isfinite(d[best])


def step_target(state: nav.EnvState, step: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One agent's (target, whether the goal's cell is next to its own): the centre of the cell `step` from
    its own, or the goal itself once its cell is next."""
    near = jnp.all(jnp.abs(jnp.floor(state.goal) - jnp.floor(state.pos)) <= 1)
    return jnp.where(near, state.goal, jnp.floor(state.pos) + step + 0.5), near


def head_for(k: Kinematics | None, state: nav.EnvState, target: jax.Array) -> jax.Array:
    """One agent's action towards `target` at full speed: the velocity, or under diff drive its pursuit."""
    if k is None:
        return full_speed(target - state.pos)
    return pursue(drive.to_robot(target - state.pos, state.drive.heading), k)


def replan_one(p: ReplanParams, state: nav.EnvState) -> jax.Array:
    """One agent's action: full speed towards the centre of the next cell of its plan, or towards the goal
    itself once the goal's cell is next to its own; zero (wait) when no path exists."""
    blocked, field, cell = plan(p, state)
    step, ok = next_cell(blocked, field, cell)
    target, near = step_target(state, step)
    wait = 0.0 if p.kinematics is None else pursue(jnp.zeros(2), p.kinematics)  # standing still, not turning
    return jnp.where(ok | near, head_for(p.kinematics, state, target), wait)


def replan_act(p: ReplanParams, obs: nav.Observation, state: nav.EnvState) -> jax.Array:
    """Plan every agent's path on the current occupancy and steer along it (a batch)."""
    return jax.vmap(lambda s: replan_one(p, s))(state)


def prioritized(replanner: Controller, env_params: nav.EnvParams, agents: int) -> Controller:
    """Prioritized replanning for fleets of `agents` robots (`env_params`: one robot's, `fleet.env_of`).

    In a fixed order, robot 0 first, each robot plans with `replanner` (foreseeing: it needs a horizon
    to use velocities) around the others it sees: the robots before it at the velocity the action they
    have just chosen gives them this step (`nav.agent_motion`), the rest at their last step's."""
    if not replanner.params.horizon:
        raise ValueError("prioritized replanning needs a foreseeing replanner (horizon > 0): it plans on velocities")
    act = functools.partial(prioritized_act, agents=agents)
    return Controller("prioritized", act, (replanner.params, env_params))


def _fleet_order(p: ReplanParams, env_params: nav.EnvParams, robots: nav.EnvState) -> jax.Array:
    """One fleet's actions [N, 2] in priority order. A robot's plan depends only on the robots before it
    that it sees, so it is made as soon as theirs are: in rounds, every robot whose earlier neighbours
    have all chosen plans at once (the same actions as one robot after another, in a few batched rounds)."""
    n = robots.pos.shape[0]
    seen = robots.obstacles  # [N, M, 2]: each robot's nearest others; which robots they are, from their centres
    who = jnp.argmin(jnp.sum((seen.pos[:, :, None] - robots.pos[None, None]) ** 2, axis=-1), axis=-1)  # [N, M]
    earlier = who < jnp.arange(n)[:, None]

    def plan_rows(rows, vel, decided):
        me = jax.tree_util.tree_map(lambda x: x[rows], robots)
        nb = who[rows]
        known = jnp.where(decided[nb][..., None], vel[nb], seen.vel[rows])
        a = jax.vmap(replan_one, (None, 0))(p, me.replace(obstacles=me.obstacles.replace(vel=known)))
        moved = jax.vmap(nav.agent_motion, (0, 0, None))(me, a, env_params)[0]
        return a, moved - me.pos

    def round_(carry):
        act, vel, decided = carry
        ready = ~decided & jnp.all(decided[who] | ~earlier, axis=1)  # independent of each other
        act, vel = sparse.update_where(ready, lambda rows: plan_rows(rows, vel, decided), (act, vel), max(1, n // 4))
        return act, vel, decided | ready

    start = (jnp.zeros((n, 2), jnp.float32), jnp.zeros((n, 2), jnp.float32), jnp.zeros(n, bool))
    return jax.lax.while_loop(lambda c: ~jnp.all(c[2]), round_, start)[0]


def prioritized_act(params, obs: nav.Observation, state: nav.EnvState, agents: int) -> jax.Array:
    """Every fleet's actions (a flat batch of robots, `agents` per fleet)."""
    p, env_params = params
    fleets = jax.tree_util.tree_map(lambda x: x.reshape((-1, agents) + x.shape[1:]), state)
    return jax.vmap(lambda r: _fleet_order(p, env_params, r))(fleets).reshape(-1, 2)


def learned(act: Callable, actor_params) -> Controller:
    """The learned policy (`ddpg.greedy_act(nets)`) with its parameters."""
    return Controller("policy", act, actor_params)


def timing(ctrl: Controller, env_params: nav.EnvParams, states: nav.EnvState, repeats: int = 5) -> float:
    """Seconds one decision of `ctrl` takes for the whole batch `states` (observation included, compiled,
    best of `repeats`)."""
    def fn(p, s):  # from the batch's start: a fresh memory for a controller with one
        obs = jax.vmap(nav.observe, (0, None))(s, env_params)
        return rollout.decide(ctrl.act, ctrl.init, p, obs, s, rollout.start_memory(ctrl.init, p, s))[0]

    fn = compiler.jit(fn)
    jax.block_until_ready(fn(ctrl.params, states))
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(ctrl.params, states))
        best = min(best, time.perf_counter() - t)
    return best


"""The navigation environment, gymnax-style: pure `reset` and `step` over explicit params and state.

    params = make_params(load_map("maps/train.png"))
    obs, state = reset(key, params)
    obs, state, reward, terminated, truncated, info = step(key, state, action, params)

Everything is jit- and vmap-able; vmap over keys, states and actions with `params` shared (in_axes None).
The parameters and their building (maps, banks, guidance) are `jaxnav/env/params.py`, re-exported here.

Moving obstacles (`params.discs`, a `jaxnav.env.discs.Discs` spec with count K > 0;
`jaxnav/env/obstacles.py`): K discs per environment bounce around
the static map. The patch then has two channels, [P, P, 2]: walls and obstacles now, and the same one
step earlier, so their motion is observable; r_margin uses the distance to the nearest wall or obstacle
edge, and touching a disc ends the episode as a failure with a penalty. With K = 0 the environment is the
static one, operation for operation (the patch stays [P, P]). With `min_count` k0 < K each episode
draws how many of its K discs take part, uniformly in [k0, K]; the others are parked far away
(`obstacles.park`), so one program trains on a mix of densities. With `turn` > 0 the discs
wander: each turns its heading by up to that many radians before every step (`obstacles.wander`), so
their straight-line courses no longer tell where they will be; with `tumble` > 0 they tumble:
before every step each disc takes, with that probability, a new heading anywhere on the circle
(`obstacles.tumble`, after any wandering turn); with `stop` > 0 they stop and go: before every
step each moving disc halts, and each halted one sets off on a fresh course, with that probability
(`obstacles.stop_and_go`, last).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.env import body, drive, lidar, obstacles, physics, sparse
from jaxnav.env.discs import MOTION
from jaxnav.env.params import (  # noqa: F401  (the environment's front door: its parameters too)
    GUIDANCE,
    EnvParams,
    MapTables,
    Reward,
    constants,
    goal_size,
    make_bank_params,
    make_params,
    map_shape,
    nbytes,
    num_maps,
    patch_shape,
)
from jaxnav.maps import geodesic

# the batched step with obstacles (`vector_step`) computes its costly parts for at most 1/SPARSE_DISCS of the
# discs and 1/SPARSE_RESETS of the environments at a time (more rounds when more need them)
SPARSE_DISCS = 32
SPARSE_RESETS = 128
SPARSE_BODIES = 4  # and a holonomic body's exact swept test for at most 1/SPARSE_BODIES of the environments


@struct.dataclass
class EnvState:
    """One environment's state."""

    pos: jax.Array  # float32[2], (row, col)
    goal: jax.Array  # float32[2]
    time: jax.Array  # int32[], steps taken in this episode
    slot: jax.Array  # int32[], the goal's distance field (geodesic guidance; 0 otherwise)
    obstacles: obstacles.Obstacles  # leaves [K, 2]
    drive: drive.Drive | None = None  # heading and velocities under differential drive (None: holonomic)


@struct.dataclass
class Observation:
    """What the agent sees: its sensor's reading (the occupancy patch around it, or the lidar scan) and
    the normalised goal displacement (under diff drive in its own frame, then its own velocities)."""

    patch: jax.Array  # float32[P, P] (K = 0) or [P, P, 2] (now, one step earlier), 1 = blocked; lidar: [B] or [B, 2]
    goal: jax.Array  # float32[2], physics.goal_vector; diff drive: [4], then speed / max, turn rate / max


def flatten(obs: Observation):
    """An observation, or a batch of them, as one vector each: the patch's values, then the goal (NumPy in,
    NumPy out; JAX in, JAX out)."""
    xp = np if isinstance(obs.patch, np.ndarray) else jnp
    return xp.concatenate([obs.patch.reshape(obs.goal.shape[:-1] + (-1,)), obs.goal], axis=-1)


def goal_signal(pos: jax.Array, goal: jax.Array, slot: jax.Array, params: EnvParams) -> tuple[jax.Array, jax.Array]:
    """(observed goal vector, d_goal) at `pos` under the params' guidance."""
    if params.guidance == "geodesic":
        local = pos - jnp.stack([params.map.slot_row0[slot], 0.0])
        dist, grad = geodesic.sample(params.map.fields, slot, local, params.descent)
        return geodesic.guidance_vector(dist, grad, pos, goal, params.goal_scale), dist
    return physics.goal_vector(pos, goal, params.goal_scale), jnp.linalg.norm(goal - pos)


def patch(params: EnvParams, pos: jax.Array, now: jax.Array, prev: jax.Array,
          heading: jax.Array | None = None) -> jax.Array:
    """The sensor's reading at `pos` with the obstacle centres `now` and `prev` ([K, 2]): the patch [P, P]
    without obstacles, else [P, P, 2] (walls and obstacles now, walls and obstacles one step earlier); the
    lidar's scan [B] or [B, 2] likewise. Under diff drive both turn with the robot's `heading`."""
    h = jnp.float32(0.0) if heading is None else heading  # a holonomic robot senses in the map's frame
    if params.robot.sensor == "lidar":
        frames = (now, prev) if params.discs.count else ()
        return lidar.scan(params.map.occupancy, pos, h, params.robot.beams, params.robot.lidar_range, frames,
                          params.discs.radius)
    if heading is None and params.robot.patch_spacing == 1.0:
        walls = physics.patch_slice(params.map.occupancy, pos, params.patch_size)
        disc = lambda c: obstacles.footprint(pos, c, params.discs.radius, params.patch_size)
    else:  # samples off the grid's pitch or turned with the robot: bilinear at every point
        points = physics.patch_points(pos, h, params.patch_size, params.robot.patch_spacing)
        walls = physics.sample_occupancy(params.map.occupancy, points)
        disc = lambda c: obstacles.footprint_at(points, c, params.discs.radius)
    if not params.discs.count:
        return walls
    return jnp.stack([jnp.maximum(walls, disc(now)), jnp.maximum(walls, disc(prev))], axis=-1)


def heading_of(state: EnvState) -> jax.Array | None:
    """The robot's heading (None for a holonomic robot, whose sensor is drawn in the map's frame)."""
    return None if state.drive is None else state.drive.heading


def observed_goal(params: EnvParams, pos: jax.Array, goal: jax.Array, slot: jax.Array,
                  d: drive.Drive | None) -> jax.Array:
    """The observation's goal part: the guidance vector (`goal_part`)."""
    return goal_part(goal_signal(pos, goal, slot, params)[0], d, params)


def goal_part(vec: jax.Array, d: drive.Drive | None, params: EnvParams) -> jax.Array:
    """A guidance vector as the observation holds it: as it is for a holonomic robot; under diff drive in
    the robot's frame, followed by its speed and turn rate over their limits."""
    if d is None:
        return vec
    own = jnp.stack([d.speed / params.robot.max_speed, d.turn / params.robot.max_turn])
    return jnp.concatenate([drive.to_robot(vec, d.heading), own])


def observe(state: EnvState, params: EnvParams) -> Observation:
    """The observation of a state."""
    return Observation(patch=patch(params, state.pos, state.obstacles.pos, state.obstacles.prev, heading_of(state)),
                       goal=observed_goal(params, state.pos, state.goal, state.slot, state.drive))


def map_index(params: EnvParams, pos: jax.Array) -> jax.Array:
    """Which map of the bank a (stacked) position lies in."""
    return (jnp.floor(pos[0]) // (params.map.hw[0] + 2 * physics.PAD)).astype(jnp.int32)


def spawn_obstacles(key: jax.Array, pos: jax.Array, goal: jax.Array, params: EnvParams) -> obstacles.Obstacles:
    """The episode's obstacles for an agent starting at `pos` with goal `goal` (none when K = 0); with
    `discs.min_count` set, only a uniform draw in [min_count, K] of them take part."""
    if not params.discs.count:
        return obstacles.none()
    m = map_index(params, pos)
    obs = obstacles.spawn(key, params.map.disc_cells, m, params.map.disc_count[m], pos, goal, params.discs.count,
                          params.discs.speed, params.discs.clearance)
    if params.discs.min_count < 0:
        return obs
    k_count = jax.random.fold_in(key, 4)  # none of spawn's four, split(key, 4), which are fold_in(key, 0..3)
    count = jax.random.randint(k_count, (), params.discs.min_count, params.discs.count + 1)
    return obstacles.park(obs, count)


def reset_state(key: jax.Array, params: EnvParams) -> EnvState:
    """A fresh episode: one index draw into the start/goal table, each point uniform inside its cell."""
    k_idx, k_jit = jax.random.split(key)
    idx = jax.random.randint(k_idx, (), 0, params.map.pairs.shape[0])
    row = params.map.pairs[idx]
    jitter = jax.random.uniform(k_jit, (4,), jnp.float32, 0.05, 0.95)
    pts = row.astype(jnp.float32) + jitter
    obs = spawn_obstacles(jax.random.fold_in(key, 1), pts[:2], pts[2:], params)
    return EnvState(pos=pts[:2], goal=pts[2:], time=jnp.int32(0), slot=params.map.pair_slot[idx], obstacles=obs,
                    drive=start_drive(jax.random.fold_in(key, 2), params))


def start_drive(key: jax.Array, params: EnvParams) -> drive.Drive | None:
    """A diff-drive robot's start: at rest, heading uniform on the circle (None when holonomic)."""
    if params.robot.drive != "diff":
        return None
    return drive.still(jax.random.uniform(key, (), jnp.float32, -jnp.pi, jnp.pi))


def states_at(key: jax.Array, pos: jax.Array, goal: jax.Array, params: EnvParams,
              slot: jax.Array | None = None) -> EnvState:
    """Episode starts [n] at given positions and goals ([n, 2]), their obstacles drawn with `key`."""
    n = pos.shape[0]
    zeros = jnp.zeros(n, jnp.int32)
    keys = jax.random.split(key, n)
    obs = jax.vmap(spawn_obstacles, (0, 0, 0, None))(keys, pos, goal, params)
    d = jax.vmap(start_drive, (0, None))(jax.vmap(lambda k: jax.random.fold_in(k, 2))(keys), params)
    return EnvState(pos=pos, goal=goal, time=zeros, slot=zeros if slot is None else slot, obstacles=obs, drive=d)


def reset(key: jax.Array, params: EnvParams) -> tuple[Observation, EnvState]:
    """gymnax-style reset."""
    state = reset_state(key, params)
    return observe(state, params), state


@struct.dataclass
class Motion:
    """What one step moves, before its outcome: the agent's motion (piecewise linear over the step, see
    `physics.timed_move`) and the obstacles' (`obstacles.advance`; leaves [0, ...] when K = 0)."""

    pos: jax.Array  # float32[2], where the agent ends
    bend: jax.Array  # float32[2], where it met a wall and turned along it
    contact: jax.Array  # bool[], it touched a wall
    times: jax.Array  # float32[4] and ...
    points: jax.Array  # ... float32[4, 2]: the agent's knots
    obstacles: obstacles.Obstacles  # where they end
    o_times: jax.Array | None  # float32[K, 4] and ...
    o_points: jax.Array | None  # ... float32[K, 4, 2]: theirs (None from `vector_step_env`, which tests as it moves)
    drive: drive.Drive | None = None  # the diff drive's state after the step (None: holonomic)


def agent_motion(state: EnvState, action: jax.Array, params: EnvParams) -> tuple[jax.Array, ...]:
    """The agent's move by its (clipped) action: (new position, bend, contact, times [4], points [4, 2],
    drive state after it). Holonomic: the action is the velocity, sliding along walls (a body: `body`);
    diff drive: the action sets (v, w) and the robot follows the arc (`drive`), its bend the midpoint."""
    rb = params.robot
    if rb.drive == "diff":
        v, w = drive.command(action, state.drive, rb.max_speed, rb.max_turn, rb.reverse, rb.max_accel, rb.max_turn_accel)
        new, contact, times, points, d = drive.move(params.map.occupancy, state.pos, state.drive, v, w, rb.radius)
        return new, points[1], contact, times, points, d
    v = velocity(action, params)
    if params.robot.radius:
        return (*body.timed_move(params.map.occupancy, state.pos, v, params.robot.radius), None)
    return (*physics.timed_move(params.map.occupancy, state.pos, v), None)


def velocity(action: jax.Array, params: EnvParams) -> jax.Array:
    """A holonomic agent's velocity for its action: clipped to [-1, 1] per axis (NaN as 0), times max_speed."""
    return params.robot.max_speed * jnp.clip(jnp.nan_to_num(action.astype(jnp.float32)), -1.0, 1.0)


def swept_in_rows(params: EnvParams) -> bool:
    """Whether the batched step runs the body's swept test only where a wall is near (a holonomic body)."""
    return params.robot.drive != "diff" and bool(params.robot.radius)


def batch_agent_motion(state: EnvState, action: jax.Array, params: EnvParams) -> tuple[jax.Array, ...]:
    """`agent_motion` for a batch (leading axis). A holonomic body far from every wall this step moves
    freely (`body.far_from_walls`, `body.free_move`); the exact swept test runs only for the others, a
    share of the batch at a time (`sparse.update_where`): the same results."""
    if not swept_in_rows(params):
        return jax.vmap(agent_motion, (0, 0, None))(state, action, params)
    rb = params.robot
    v = velocity(action, params)
    far = jax.vmap(body.far_from_walls, (None, 0, 0, None))(params.map.wall_dist, state.pos, v, rb.radius)
    exact = jax.vmap(body.timed_move, (None, 0, 0, None))
    rows = lambda idx: exact(params.map.occupancy, state.pos[idx], v[idx], rb.radius)
    moved = sparse.update_where(~far, rows, jax.vmap(body.free_move)(state.pos, v),
                                max(1, action.shape[0] // SPARSE_BODIES))
    return (*moved, None)


TURN_STREAM = 9  # a step's key, folded with this, draws the wandering discs' turns (its reset uses others)
TUMBLE_STREAM = 10  # and folded with this, the tumbling discs' new headings
STOP_STREAM = 11  # and with this, which discs halt or set off and their fresh courses
NEEDS_KEY = (f"wandering, tumbling or stop-and-go obstacles (discs {', '.join(MOTION)} > 0) draw their turns: the step "
             "needs a key")


def draws_turns(params: EnvParams) -> bool:
    """Whether the discs' courses are random (wandering, tumbling or stop-and-go), so a step needs a key."""
    return any(getattr(params.discs, name) for name in MOTION)


def turned(obs: obstacles.Obstacles, params: EnvParams, key: jax.Array | None) -> obstacles.Obstacles:
    """The discs as they set off this step: wandering ones turned (`obstacles.wander`), tumbling ones
    given their new headings (`obstacles.tumble`) and stop-and-go ones halted or set off
    (`obstacles.stop_and_go`), in that order, each from the step's `key` folded with its own stream; else
    as they are (and `key` unused: it may be None)."""
    if not draws_turns(params):
        return obs
    if key is None:
        raise ValueError(NEEDS_KEY)
    if params.discs.turn:
        obs = obstacles.wander(obs, params.discs.turn, jax.random.fold_in(key, TURN_STREAM))
    if params.discs.tumble:
        obs = obstacles.tumble(obs, params.discs.tumble, jax.random.fold_in(key, TUMBLE_STREAM))
    if params.discs.stop:
        obs = obstacles.stop_and_go(obs, params.discs.stop, params.discs.speed, jax.random.fold_in(key, STOP_STREAM))
    return obs


def motion(state: EnvState, action: jax.Array, params: EnvParams, key: jax.Array | None = None) -> Motion:
    """Move the agent by its (clipped) action and every obstacle by its velocity (wandering ones turned
    first, with `key`)."""
    new_pos, bend, contact, times, points, d = agent_motion(state, action, params)
    if params.discs.count:
        moved, o_times, o_points = obstacles.advance(params.map.disc_grid, turned(state.obstacles, params, key))
    else:
        moved, o_times, o_points = state.obstacles, jnp.zeros((0, 4), jnp.float32), jnp.zeros((0, 4, 2), jnp.float32)
    return Motion(pos=new_pos, bend=bend, contact=contact, times=times, points=points, obstacles=moved,
                  o_times=o_times, o_points=o_points, drive=d)


def hit_radius(params: EnvParams) -> jax.Array:
    """How close the robot's centre may come to a disc's: the two radii together."""
    return params.discs.radius + params.robot.radius if params.robot.radius else params.discs.radius


def outcome(state: EnvState, mo: Motion, collision: jax.Array | None, params: EnvParams):
    """The step's (next state, reward, terminated, info) from its motion and whether the agent hit an
    obstacle (None when K = 0)."""
    path_dist = jnp.minimum(physics.segment_distance(state.pos, mo.bend, state.goal),
                            physics.segment_distance(mo.bend, mo.pos, state.goal))
    reached = path_dist <= params.goal_radius
    d_goal = goal_signal(mo.pos, state.goal, state.slot, params)[1]
    d_wall = physics.sample_field(params.map.wall_dist, mo.pos)
    if params.discs.count:
        d_wall = jnp.minimum(d_wall, obstacles.edge_distance(mo.pos, mo.obstacles.pos, params.discs.radius))
        reached = reached & ~collision
    if params.robot.radius:  # r_margin on the body's clearance
        d_wall = jnp.maximum(d_wall - params.robot.radius, 0.0)
    rw = params.reward
    r = physics.reward(d_goal, d_wall, reached, rw.c1, rw.c2, rw.c3, rw.margin_cutoff, rw.r_goal, rw.use_margin)
    nxt = EnvState(pos=mo.pos, goal=state.goal, time=state.time + 1, slot=state.slot, obstacles=mo.obstacles,
                   drive=mo.drive)
    info = {"contact": mo.contact, "d_wall": d_wall, "d_goal": d_goal}
    if params.discs.count:
        r = r - jnp.where(collision, params.reward.collision_penalty, 0.0)
        info["collision"] = collision
        return nxt, r.astype(jnp.float32), reached | collision, info
    info["collision"] = jnp.zeros((), bool)
    return nxt, r.astype(jnp.float32), reached, info


def step_env(state: EnvState, action: jax.Array, params: EnvParams,
             key: jax.Array | None = None) -> tuple[EnvState, jax.Array, jax.Array, dict]:
    """One step without auto-reset: returns (next state, reward, terminated, info).

    `terminated` is set when the goal is reached or an obstacle is hit (`info["collision"]`); a hit
    takes precedence over reaching the goal in the same step. `key` draws the turns of wandering,
    tumbling or stop-and-go obstacles (needed only when `draws_turns(params)`; `step` passes its own).
    """
    mo = motion(state, action, params, key)
    collision = None
    if params.discs.count:
        collision = obstacles.collides(mo.times, mo.points, mo.o_times, mo.o_points, hit_radius(params))
    return outcome(state, mo, collision, params)


def _ended(stepped: EnvState, r, terminated, info, nxt: EnvState, params: EnvParams):
    """step's outputs once the next states are chosen (`nxt`: fresh where the episode ended)."""
    truncated = (stepped.time >= params.max_steps) & ~terminated
    info = {**info, "final_obs": observe(stepped, params), "final_pos": stepped.pos,
            "final_obstacles": stepped.obstacles, "final_drive": stepped.drive, "length": stepped.time}
    return observe(nxt, params), nxt, r, terminated, truncated, info


def _done(stepped: EnvState, terminated: jax.Array, params: EnvParams) -> jax.Array:
    return terminated | (stepped.time >= params.max_steps)


def step(key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
    """gymnax-style step with auto-reset: (obs, state, reward, terminated, truncated, info).

    When the episode ends, `obs` and `state` belong to the next episode; the observation and position
    reached by this step stay in `info["final_obs"]` and `info["final_pos"]` (and the obstacles in
    `info["final_obstacles"]`) for bootstrapping.
    """
    stepped, r, terminated, info = step_env(state, action, params, key)
    fresh = reset_state(key, params)
    done = _done(stepped, terminated, params)
    nxt = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), fresh, stepped)
    return _ended(stepped, r, terminated, info, nxt, params)


def reset_where(keys: jax.Array, done: jax.Array, states: EnvState, params: EnvParams, size: int) -> EnvState:
    """`states` with a fresh episode (`reset_state(keys[i])`) in every row i where `done`, computed only
    for those rows, `size` at a time (`sparse.update_where`)."""
    return sparse.update_where(done, lambda rows: jax.vmap(reset_state, (0, None))(keys[rows], params), states, size)


def random_actions(key: jax.Array, n: int) -> jax.Array:
    """Uniform actions in [-1, 1]^2 for `n` environments."""
    return jax.random.uniform(key, (n, 2), jnp.float32, -1.0, 1.0)


def vector_reset(key: jax.Array, params: EnvParams, n: int):
    """Reset `n` environments at once."""
    return jax.vmap(reset, in_axes=(0, None))(jax.random.split(key, n), params)


@functools.partial(jax.jit, static_argnums=2)
def fresh_states(key: jax.Array, params: EnvParams, n: int) -> EnvState:
    """The states of `vector_reset(key, params, n)`, `n` fresh episode starts, as one compiled program (per
    params shape and n). Called eagerly, every operation of a reset would be a program of its own, about a
    hundred on first use."""
    return vector_reset(key, params, n)[1]


given_states = jax.jit(states_at)  # `states_at` as one compiled program


def vector_step_env(state: EnvState, action: jax.Array, params: EnvParams, keys: jax.Array | None = None):
    """`step_env` for a batch of environments (leading axis of `state` and `action`; `keys` [n], one per
    environment, for obstacles whose courses are random: `draws_turns`).

    With moving obstacles the costly parts (bounce, exact collision test) run only for the discs that
    may meet a wall this step or come close enough to touch the agent (`obstacles.batch_step`); the
    results are the same.
    """
    if not params.discs.count and not swept_in_rows(params):
        return jax.vmap(step_env, (0, 0, None))(state, action, params)
    new_pos, bend, contact, times, points, d = batch_agent_motion(state, action, params)
    if not params.discs.count:
        n = action.shape[0]
        mo = Motion(pos=new_pos, bend=bend, contact=contact, times=times, points=points, obstacles=state.obstacles,
                    o_times=jnp.zeros((n, 0, 4), jnp.float32), o_points=jnp.zeros((n, 0, 4, 2), jnp.float32), drive=d)
        return jax.vmap(outcome, (0, 0, None, None))(state, mo, None, params)
    discs = jax.vmap(turned, (0, None, 0))(state.obstacles, params, keys)  # as they are unless random
    size = max(1, action.shape[0] * params.discs.count // SPARSE_DISCS)
    moved, collision = obstacles.batch_step(params.map.disc_grid, discs, times, points, hit_radius(params), size)
    mo = Motion(pos=new_pos, bend=bend, contact=contact, times=times, points=points, obstacles=moved,
                o_times=None, o_points=None, drive=d)  # the discs' knots served the collision test only
    return jax.vmap(outcome, (0, 0, 0, None))(state, mo, collision, params)


def vector_step(key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
    """Step a batch of environments (leading axis of `state` and `action`) at once: `step` for each.

    With moving obstacles, or a holonomic body, it is `vector_step_env`, and the reset is computed only
    for the environments whose episode ended (`reset_where`); the results are the same.
    """
    n = action.shape[0]
    keys = jax.random.split(key, n)
    if not params.discs.count and not swept_in_rows(params):
        return jax.vmap(step, in_axes=(0, 0, 0, None))(keys, state, action, params)
    stepped, r, terminated, info = vector_step_env(state, action, params, keys)
    nxt = reset_where(keys, _done(stepped, terminated, params), stepped, params, max(1, n // SPARSE_RESETS))
    return jax.vmap(_ended, (0, 0, 0, 0, 0, None))(stepped, r, terminated, info, nxt, params)

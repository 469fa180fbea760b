"""The navigation environment, gymnax-style: pure `reset` and `step` over explicit params and state.

    params = make_params(load_map("maps/train.png"))
    obs, state = reset(key, params)
    obs, state, reward, terminated, truncated, info = step(key, state, action, params)

Everything is jit- and vmap-able; vmap over keys, states and actions with `params` shared (in_axes None).

A map bank (`make_bank_params`) is several maps in one EnvParams: their padded occupancy grids are stacked
one above the other, so a position in map m is its map position shifted down by `m * (H + 2 PAD)` rows and
the physics is unchanged (the blocked padding keeps every agent and patch inside its own map). A reset
draws one row of the concatenated start/goal tables, which picks the map and the pair together. A bank
of one map is exactly `make_params`.

Guidance: "euclidean" (the paper's) observes the straight-line goal vector and pays -c1 * |goal - pos|;
"geodesic" observes the steepest descent of the shortest-path distance field to the episode's goal and
pays -c1 * that distance. Its fields are precomputed, one per goal cell of the start/goal table, on the
static map only: the planner behind the guidance does not know the moving obstacles.

Moving obstacles (`discs`, a `jaxnav.discs.Discs` spec, held here as `n_obstacles` K > 0 and the
`obstacle_*` fields; `jaxnav/env/obstacles.py`): K discs per environment bounce around
the static map. The patch then has two channels, [P, P, 2]: walls and obstacles now, and the same one
step earlier, so their motion is observable; r_margin uses the distance to the nearest wall or obstacle
edge, and touching a disc ends the episode as a failure with a penalty. With K = 0 the environment is the
static one, operation for operation (the patch stays [P, P]). With `min_obstacles` k0 < K each episode
draws how many of its K discs take part, uniformly in [k0, K]; the others are parked far away
(`obstacles.park`), so one program trains on a mix of densities. With `obstacle_turn` > 0 the discs
wander: each turns its heading by up to that many radians before every step (`obstacles.wander`), so
their straight-line courses no longer tell where they will be; with `obstacle_tumble` > 0 they tumble:
before every step each disc takes, with that probability, a new heading anywhere on the circle
(`obstacles.tumble`, after any wandering turn); with `obstacle_stop` > 0 they stop and go: before every
step each moving disc halts, and each halted one sets off on a fresh course, with that probability
(`obstacles.stop_and_go`, last).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.discs import Discs, as_discs
from jaxnav.env import body, drive, lidar, obstacles, physics, sparse
from jaxnav.maps import geodesic
from jaxnav.maps.grid import PATCH_SIZE, MapData
from jaxnav.robot import Robot, fits

GUIDANCE = ("euclidean", "geodesic")
# the batched step with obstacles (`vector_step`) computes its costly parts for at most 1/SPARSE_DISCS of the
# discs and 1/SPARSE_RESETS of the environments at a time (more rounds when more need them)
SPARSE_DISCS = 32
SPARSE_RESETS = 128


@struct.dataclass
class EnvParams:
    """The map's arrays and every constant of the environment (all traced leaves but `patch_size`)."""

    occupancy: jax.Array  # float32[M (H + 2 PAD), W + 2 PAD], 1 = blocked, padded maps stacked (M = 1: one map)
    wall_dist: jax.Array  # float32[M (H + 2 PAD) - 2 PAD, W], distance from each cell centre to the nearest wall
    pairs: jax.Array  # int32[P, 4], valid (start_row, start_col, goal_row, goal_col) cells, stacked rows
    pair_slot: jax.Array  # int32[P], the distance field of each pair's goal (all 0 under euclidean guidance)
    fields: jax.Array  # float32[K, H + 4, W + 4], geodesic.field_table per goal ([1, 1, 1] unused if euclidean)
    slot_row0: jax.Array  # float32[K], first stacked row of each field's map
    max_speed: jax.Array = 1.0  # cells per step at |action| = 1 on an axis
    goal_radius: jax.Array = 1.0  # the goal is reached when the path passes this close to it
    goal_scale: jax.Array = 10.0  # goal vector = displacement / (distance + goal_scale)
    c1: jax.Array = 0.05  # r_dist = -c1 * d_goal
    c2: jax.Array = 0.3  # r_margin = -c2 * (d_wall + 0.5) ** -c3 ...
    c3: jax.Array = 1.75
    margin_cutoff: jax.Array = 6.0  # ... when d_wall <= margin_cutoff
    use_margin: jax.Array = 1.0  # 1.0 = with r_margin, 0.0 = the paper's ablation without it
    r_goal: jax.Array = 10.0  # paid on the step the goal is reached
    max_steps: jax.Array = 400  # episodes are truncated after this many steps
    obstacle_radius: jax.Array = 1.0  # moving obstacles' radius (the centre grid is built for it)
    obstacle_speed: jax.Array = 0.5  # their speeds are drawn per episode, uniform in [0, this]
    obstacle_clear: jax.Array = 4.0  # at reset their centres are this far from the start and the goal
    collision_penalty: jax.Array = 25.0  # paid on the step an obstacle is hit (the episode ends there)
    obstacle_grid: jax.Array = None  # float32, like occupancy: 1 where no disc centre may be ([1, 1] if K = 0)
    obstacle_cells: jax.Array = None  # int32[M, N, 2], stacked cells of each map's centre grid
    obstacle_count: jax.Array = None  # int32[M], how many of each map's N rows are its own
    patch_size: int = struct.field(pytree_node=False, default=PATCH_SIZE)
    guidance: str = struct.field(pytree_node=False, default="euclidean")
    map_hw: tuple = struct.field(pytree_node=False, default=(0, 0))  # (H, W) of every map of the bank
    n_obstacles: int = struct.field(pytree_node=False, default=0)  # K moving obstacles per environment
    min_obstacles: int = struct.field(pytree_node=False, default=-1)  # fewest per episode, drawn in [this, K] (-1: K)
    obstacle_turn: float = struct.field(pytree_node=False, default=0.0)  # radians a disc may turn per step (0: straight)
    obstacle_tumble: float = struct.field(pytree_node=False, default=0.0)  # chance per step of a new heading (0: never)
    obstacle_stop: float = struct.field(pytree_node=False, default=0.0)  # chance per step of halting or setting off
    max_turn: jax.Array = np.pi / 4  # diff drive: radians per step at |angular action| = 1
    # the robot (`jaxnav.robot.Robot`; the defaults are the paper's point agent)
    robot_radius: float = struct.field(pytree_node=False, default=0.0)  # its disc, cells
    drive: str = struct.field(pytree_node=False, default="holonomic")  # or "diff"
    reverse: bool = struct.field(pytree_node=False, default=False)  # diff: may drive backwards
    accel: float = struct.field(pytree_node=False, default=0.0)  # diff: largest speed change per step (0: none)
    turn_accel: float = struct.field(pytree_node=False, default=0.0)  # diff: largest turn-rate change per step
    sensor: str = struct.field(pytree_node=False, default="patch")  # or "lidar"
    beams: int = struct.field(pytree_node=False, default=64)  # lidar beams
    lidar_range: float = struct.field(pytree_node=False, default=8.0)  # cells
    patch_spacing: float = struct.field(pytree_node=False, default=1.0)  # cells between patch samples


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


def patch_shape(patch_size: int, n_obstacles: int, robot: Robot = Robot()) -> tuple[int, ...]:
    """An observation's sensor reading: [P, P] (lidar: [B]), or [P, P, 2] ([B, 2]) with moving obstacles
    (now, and one step earlier)."""
    base = (robot.beams,) if robot.sensor == "lidar" else (patch_size, patch_size)
    return base + ((2,) if n_obstacles else ())


def goal_size(robot: Robot = Robot()) -> int:
    """Length of an observation's goal part: the goal vector, and under diff drive the two velocities."""
    return 4 if robot.drive == "diff" else 2


def flatten(obs: Observation):
    """An observation, or a batch of them, as one vector each: the patch's values, then the goal (NumPy in,
    NumPy out; JAX in, JAX out)."""
    xp = np if isinstance(obs.patch, np.ndarray) else jnp
    return xp.concatenate([obs.patch.reshape(obs.goal.shape[:-1] + (-1,)), obs.goal], axis=-1)


SCALARS = ("max_speed", "goal_radius", "goal_scale", "c1", "c2", "c3", "margin_cutoff", "use_margin", "r_goal",
           "max_steps", "collision_penalty")  # the constants a keyword of make_params sets
DISC_SCALARS = {"obstacle_radius": "radius", "obstacle_speed": "speed", "obstacle_clear": "clearance"}  # from Discs


def make_params(m: MapData, patch_size: int = PATCH_SIZE, guidance: str = "euclidean", discs: Discs | int = 0,
                robot: Robot = Robot(), **consts) -> EnvParams:
    """EnvParams for a precomputed map; `discs` its moving obstacles (a `Discs` spec, or how many with the
    spec's defaults), `robot` its robot; keywords set any of SCALARS (e.g. use_margin=0.0)."""
    return make_bank_params([m], [m.pairs], patch_size, guidance, discs, robot, **consts)


# the `Robot` fields EnvParams holds as static fields, by their EnvParams names (max_speed and max_turn are
# traced leaves, set in make_bank_params)
ROBOT_STATICS = {"radius": "robot_radius", "drive": "drive", "reverse": "reverse", "accel": "accel",
                 "turn_accel": "turn_accel", "sensor": "sensor", "beams": "beams", "lidar_range": "lidar_range",
                 "patch_spacing": "patch_spacing"}


def robot_of(params: EnvParams) -> Robot:
    """The robot spec that made `params` (on the host)."""
    return Robot(max_speed=float(params.max_speed), max_turn=float(params.max_turn),
                 **{name: getattr(params, field) for name, field in ROBOT_STATICS.items()})


def _scalars(consts: dict, d: Discs) -> dict:
    unknown = set(consts) - set(SCALARS)
    if unknown:
        hint = " (the discs' settings go in discs=Discs(...))" if unknown & set(DISC_SCALARS) else ""
        raise TypeError(f"unknown environment constants: {sorted(unknown)}{hint}")
    out = {f: jnp.asarray(consts.get(f, getattr(EnvParams, f)), jnp.int32 if f == "max_steps" else jnp.float32)
           for f in SCALARS}
    return {**out, **{f: jnp.asarray(getattr(d, name), jnp.float32) for f, name in DISC_SCALARS.items()}}


def discs_of(params: EnvParams) -> Discs:
    """The moving-obstacle spec that made `params` (on the host)."""
    return Discs(count=params.n_obstacles, min_count=params.min_obstacles, radius=float(params.obstacle_radius),
                 speed=float(params.obstacle_speed), clearance=float(params.obstacle_clear),
                 turn=params.obstacle_turn, tumble=params.obstacle_tumble, stop=params.obstacle_stop)


def _stack_fields(grids: list[np.ndarray]) -> np.ndarray:
    """Unpadded fields stacked at the occupancy's pitch of H + 2 PAD rows; the rows between maps repeat
    each map's edge rows, so a field sampled past a map's edge reads its edge, as for a single map."""
    tall = np.concatenate([np.pad(g, ((physics.PAD, physics.PAD), (0, 0)), mode="edge") for g in grids])
    return tall[physics.PAD:tall.shape[0] - physics.PAD]


def _centre_tables(maps: list[MapData], h: int, w: int, radius: float) -> tuple[np.ndarray, ...]:
    """The stacked, padded centre grid of a bank and each map's list of centre cells (stacked rows)."""
    pitch = h + 2 * physics.PAD
    grids, cells = [], []
    for k, m in enumerate(maps):
        ok = obstacles.check_room(m.wall_dist, radius, m.name)
        grids.append(physics.pad_occupancy(np.pad(~ok, ((0, h - ok.shape[0]), (0, w - ok.shape[1])),
                                                  constant_values=True)))
        cells.append(np.argwhere(ok).astype(np.int32) + np.array([k * pitch, 0], np.int32))
    n = max(len(c) for c in cells)
    table = np.stack([np.concatenate([c, np.repeat(c[:1], n - len(c), axis=0)]) for c in cells])
    return np.concatenate(grids), table, np.array([len(c) for c in cells], np.int32)


def make_bank_params(maps: list[MapData], tables: list[np.ndarray], patch_size: int = PATCH_SIZE,
                     guidance: str = "euclidean", discs: Discs | int = 0, robot: Robot = Robot(),
                     **consts) -> EnvParams:
    """EnvParams for a bank of maps, each with its start/goal table (local cells, int[P_m, 4]).

    Maps are padded with blocked cells to a common shape. Under geodesic guidance one distance field is
    built per distinct goal cell of each table. With discs (`Discs`, checked there: DiscError naming the
    setting) each map also gets the grid their centres move on (ValueError naming a map that has no room
    for one); a min_count below the count makes each episode draw how many take part, and turn, tumble
    and stop make them wander, tumble and stop and go (all 0: straight courses, the same program as before).
    A robot with a body plans its geodesic guidance on the cells its centre can occupy (`robot.fits`).
    """
    if guidance not in GUIDANCE:
        raise ValueError(f"guidance must be one of {GUIDANCE}, got {guidance!r}")
    d = as_discs(discs).checked().effective()
    robot = robot.checked()
    h = max(m.blocked.shape[0] for m in maps)
    w = max(m.blocked.shape[1] for m in maps)
    fit = lambda a, v: np.pad(a, ((0, h - a.shape[0]), (0, w - a.shape[1])), constant_values=v)
    blocked = [fit(m.blocked, True) for m in maps]
    pitch = h + 2 * physics.PAD
    occ = np.concatenate([physics.pad_occupancy(b) for b in blocked])
    wall = _stack_fields([fit(m.wall_dist.astype(np.float32), 0.0) for m in maps])
    pairs, slots, fields, row0 = [], [], [], []
    for k, (b, t) in enumerate(zip(blocked, tables)):
        t = np.asarray(t, np.int32)
        shift = np.array([k * pitch, 0, k * pitch, 0], np.int32)
        pairs.append(t + shift)
        if guidance == "geodesic":
            goals, inverse = np.unique(t[:, 2:], axis=0, return_inverse=True)
            slots.append(inverse.reshape(-1).astype(np.int32) + sum(len(f) for f in fields))
            room = b if not robot.radius else ~fits(maps[k].wall_dist, robot.radius)
            room = np.pad(room, ((0, h - room.shape[0]), (0, w - room.shape[1])), constant_values=True)
            fields.append(np.asarray(geodesic.field_table(room, goals)))
            row0.append(np.full(len(goals), k * pitch, np.float32))
        else:
            slots.append(np.zeros(len(t), np.int32))
    if guidance == "geodesic":
        fields_arr, row0_arr = np.concatenate(fields), np.concatenate(row0)
    else:
        fields_arr, row0_arr = np.zeros((1, 1, 1), np.float32), np.zeros(1, np.float32)
    scalars = _scalars(consts, d)
    if robot.max_speed != Robot.max_speed:
        scalars["max_speed"] = jnp.float32(robot.max_speed)
    if d.count:
        grid, cells, count = _centre_tables(maps, h, w, d.radius)
    else:
        grid, cells, count = np.zeros((1, 1), np.float32), np.zeros((1, 1, 2), np.int32), np.zeros(1, np.int32)
    return EnvParams(occupancy=jnp.asarray(occ), wall_dist=jnp.asarray(wall), pairs=jnp.asarray(np.concatenate(pairs)),
                     pair_slot=jnp.asarray(np.concatenate(slots)), fields=jnp.asarray(fields_arr),
                     slot_row0=jnp.asarray(row0_arr), obstacle_grid=jnp.asarray(grid), obstacle_cells=jnp.asarray(cells),
                     obstacle_count=jnp.asarray(count), patch_size=patch_size, guidance=guidance, map_hw=(h, w),
                     n_obstacles=d.count, min_obstacles=d.min_count, obstacle_turn=float(d.turn),
                     obstacle_tumble=float(d.tumble), obstacle_stop=float(d.stop), max_turn=jnp.float32(robot.max_turn),
                     **{field: getattr(robot, name) for name, field in ROBOT_STATICS.items()}, **scalars)


def num_maps(params: EnvParams) -> int:
    """Maps in the bank."""
    return params.occupancy.shape[0] // (params.map_hw[0] + 2 * physics.PAD)


def nbytes(params: EnvParams) -> int:
    """Memory held by the params' arrays (the map bank)."""
    return sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(params))


def map_shape(params: EnvParams) -> tuple[int, int]:
    """(H, W) of each map of the bank (of the map, for one)."""
    return params.map_hw


def goal_signal(pos: jax.Array, goal: jax.Array, slot: jax.Array, params: EnvParams) -> tuple[jax.Array, jax.Array]:
    """(observed goal vector, d_goal) at `pos` under the params' guidance."""
    if params.guidance == "geodesic":
        local = pos - jnp.stack([params.slot_row0[slot], 0.0])
        dist, grad = geodesic.sample(params.fields, slot, local)
        return geodesic.guidance_vector(dist, grad, pos, goal, params.goal_scale), dist
    return physics.goal_vector(pos, goal, params.goal_scale), jnp.linalg.norm(goal - pos)


def patch(params: EnvParams, pos: jax.Array, now: jax.Array, prev: jax.Array,
          heading: jax.Array | None = None) -> jax.Array:
    """The sensor's reading at `pos` with the obstacle centres `now` and `prev` ([K, 2]): the patch [P, P]
    without obstacles, else [P, P, 2] (walls and obstacles now, walls and obstacles one step earlier); the
    lidar's scan [B] or [B, 2] likewise. Under diff drive both turn with the robot's `heading`."""
    h = jnp.float32(0.0) if heading is None else heading  # a holonomic robot senses in the map's frame
    if params.sensor == "lidar":
        frames = (now, prev) if params.n_obstacles else ()
        return lidar.scan(params.occupancy, pos, h, params.beams, params.lidar_range, frames, params.obstacle_radius)
    if heading is None and params.patch_spacing == 1.0:
        walls = physics.patch_slice(params.occupancy, pos, params.patch_size)
        disc = lambda c: obstacles.footprint(pos, c, params.obstacle_radius, params.patch_size)
    else:  # samples off the grid's pitch or turned with the robot: bilinear at every point
        points = physics.patch_points(pos, h, params.patch_size, params.patch_spacing)
        walls = physics.sample_occupancy(params.occupancy, points)
        disc = lambda c: obstacles.footprint_at(points, c, params.obstacle_radius)
    if not params.n_obstacles:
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
    own = jnp.stack([d.speed / params.max_speed, d.turn / params.max_turn])
    return jnp.concatenate([drive.to_robot(vec, d.heading), own])


def observe(state: EnvState, params: EnvParams) -> Observation:
    """The observation of a state."""
    return Observation(patch=patch(params, state.pos, state.obstacles.pos, state.obstacles.prev, heading_of(state)),
                       goal=observed_goal(params, state.pos, state.goal, state.slot, state.drive))


def map_index(params: EnvParams, pos: jax.Array) -> jax.Array:
    """Which map of the bank a (stacked) position lies in."""
    return (jnp.floor(pos[0]) // (params.map_hw[0] + 2 * physics.PAD)).astype(jnp.int32)


def spawn_obstacles(key: jax.Array, pos: jax.Array, goal: jax.Array, params: EnvParams) -> obstacles.Obstacles:
    """The episode's obstacles for an agent starting at `pos` with goal `goal` (none when K = 0); with
    `min_obstacles` set, only a uniform draw in [min_obstacles, K] of them take part."""
    if not params.n_obstacles:
        return obstacles.none()
    m = map_index(params, pos)
    obs = obstacles.spawn(key, params.obstacle_cells, m, params.obstacle_count[m], pos, goal, params.n_obstacles,
                          params.obstacle_speed, params.obstacle_clear)
    if params.min_obstacles < 0:
        return obs
    k_count = jax.random.fold_in(key, 4)  # none of spawn's four, split(key, 4), which are fold_in(key, 0..3)
    count = jax.random.randint(k_count, (), params.min_obstacles, params.n_obstacles + 1)
    return obstacles.park(obs, count)


def reset_state(key: jax.Array, params: EnvParams) -> EnvState:
    """A fresh episode: one index draw into the start/goal table, each point uniform inside its cell."""
    k_idx, k_jit = jax.random.split(key)
    idx = jax.random.randint(k_idx, (), 0, params.pairs.shape[0])
    row = params.pairs[idx]
    jitter = jax.random.uniform(k_jit, (4,), jnp.float32, 0.05, 0.95)
    pts = row.astype(jnp.float32) + jitter
    obs = spawn_obstacles(jax.random.fold_in(key, 1), pts[:2], pts[2:], params)
    return EnvState(pos=pts[:2], goal=pts[2:], time=jnp.int32(0), slot=params.pair_slot[idx], obstacles=obs,
                    drive=start_drive(jax.random.fold_in(key, 2), params))


def start_drive(key: jax.Array, params: EnvParams) -> drive.Drive | None:
    """A diff-drive robot's start: at rest, heading uniform on the circle (None when holonomic)."""
    if params.drive != "diff":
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
    if params.drive == "diff":
        v, w = drive.command(action, state.drive, params.max_speed, params.max_turn, params.reverse, params.accel,
                             params.turn_accel)
        new, contact, times, points, d = drive.move(params.occupancy, state.pos, state.drive, v, w, params.robot_radius)
        return new, points[1], contact, times, points, d
    a = jnp.clip(jnp.nan_to_num(action.astype(jnp.float32)), -1.0, 1.0)
    if params.robot_radius:
        return (*body.timed_move(params.occupancy, state.pos, params.max_speed * a, params.robot_radius), None)
    return (*physics.timed_move(params.occupancy, state.pos, params.max_speed * a), None)


TURN_STREAM = 9  # a step's key, folded with this, draws the wandering discs' turns (its reset uses others)
TUMBLE_STREAM = 10  # and folded with this, the tumbling discs' new headings
STOP_STREAM = 11  # and with this, which discs halt or set off and their fresh courses
# the EnvParams fields that make the discs' courses random (`Discs` turn, tumble and stop), each 0 for straight
# courses
COURSES = ("obstacle_turn", "obstacle_tumble", "obstacle_stop")
NEEDS_KEY = f"wandering, tumbling or stop-and-go obstacles ({', '.join(COURSES)} > 0) draw their turns: the step needs a key"


def draws_turns(params: EnvParams) -> bool:
    """Whether the discs' courses are random (wandering, tumbling or stop-and-go), so a step needs a key."""
    return any(getattr(params, name) for name in COURSES)


def turned(obs: obstacles.Obstacles, params: EnvParams, key: jax.Array | None) -> obstacles.Obstacles:
    """The discs as they set off this step: wandering ones turned (`obstacles.wander`), tumbling ones
    given their new headings (`obstacles.tumble`) and stop-and-go ones halted or set off
    (`obstacles.stop_and_go`), in that order, each from the step's `key` folded with its own stream; else
    as they are (and `key` unused: it may be None)."""
    if not draws_turns(params):
        return obs
    if key is None:
        raise ValueError(NEEDS_KEY)
    if params.obstacle_turn:
        obs = obstacles.wander(obs, params.obstacle_turn, jax.random.fold_in(key, TURN_STREAM))
    if params.obstacle_tumble:
        obs = obstacles.tumble(obs, params.obstacle_tumble, jax.random.fold_in(key, TUMBLE_STREAM))
    if params.obstacle_stop:
        obs = obstacles.stop_and_go(obs, params.obstacle_stop, params.obstacle_speed, jax.random.fold_in(key, STOP_STREAM))
    return obs


def motion(state: EnvState, action: jax.Array, params: EnvParams, key: jax.Array | None = None) -> Motion:
    """Move the agent by its (clipped) action and every obstacle by its velocity (wandering ones turned
    first, with `key`)."""
    new_pos, bend, contact, times, points, d = agent_motion(state, action, params)
    if params.n_obstacles:
        moved, o_times, o_points = obstacles.advance(params.obstacle_grid, turned(state.obstacles, params, key))
    else:
        moved, o_times, o_points = state.obstacles, jnp.zeros((0, 4), jnp.float32), jnp.zeros((0, 4, 2), jnp.float32)
    return Motion(pos=new_pos, bend=bend, contact=contact, times=times, points=points, obstacles=moved,
                  o_times=o_times, o_points=o_points, drive=d)


def hit_radius(params: EnvParams) -> jax.Array:
    """How close the robot's centre may come to a disc's: the two radii together."""
    return params.obstacle_radius + params.robot_radius if params.robot_radius else params.obstacle_radius


def outcome(state: EnvState, mo: Motion, collision: jax.Array | None, params: EnvParams):
    """The step's (next state, reward, terminated, info) from its motion and whether the agent hit an
    obstacle (None when K = 0)."""
    path_dist = jnp.minimum(physics.segment_distance(state.pos, mo.bend, state.goal),
                            physics.segment_distance(mo.bend, mo.pos, state.goal))
    reached = path_dist <= params.goal_radius
    d_goal = goal_signal(mo.pos, state.goal, state.slot, params)[1]
    d_wall = physics.sample_field(params.wall_dist, mo.pos)
    if params.n_obstacles:
        d_wall = jnp.minimum(d_wall, obstacles.edge_distance(mo.pos, mo.obstacles.pos, params.obstacle_radius))
        reached = reached & ~collision
    if params.robot_radius:  # r_margin on the body's clearance
        d_wall = jnp.maximum(d_wall - params.robot_radius, 0.0)
    r = physics.reward(d_goal, d_wall, reached, params.c1, params.c2, params.c3, params.margin_cutoff,
                       params.r_goal, params.use_margin)
    nxt = EnvState(pos=mo.pos, goal=state.goal, time=state.time + 1, slot=state.slot, obstacles=mo.obstacles,
                   drive=mo.drive)
    info = {"contact": mo.contact, "d_wall": d_wall, "d_goal": d_goal}
    if params.n_obstacles:
        r = r - jnp.where(collision, params.collision_penalty, 0.0)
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
    if params.n_obstacles:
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
    if not params.n_obstacles:
        return jax.vmap(step_env, (0, 0, None))(state, action, params)
    discs = jax.vmap(turned, (0, None, 0))(state.obstacles, params, keys)  # as they are unless random
    new_pos, bend, contact, times, points, d = jax.vmap(agent_motion, (0, 0, None))(state, action, params)
    size = max(1, action.shape[0] * params.n_obstacles // SPARSE_DISCS)
    moved, collision = obstacles.batch_step(params.obstacle_grid, discs, times, points, hit_radius(params), size)
    mo = Motion(pos=new_pos, bend=bend, contact=contact, times=times, points=points, obstacles=moved,
                o_times=None, o_points=None, drive=d)  # the discs' knots served the collision test only
    return jax.vmap(outcome, (0, 0, 0, None))(state, mo, collision, params)


def vector_step(key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
    """Step a batch of environments (leading axis of `state` and `action`) at once: `step` for each.

    With moving obstacles it is `vector_step_env`, and the reset (drawing K obstacles) is computed only
    for the environments whose episode ended (`reset_where`); the results are the same.
    """
    n = action.shape[0]
    keys = jax.random.split(key, n)
    if not params.n_obstacles:
        return jax.vmap(step, in_axes=(0, 0, 0, None))(keys, state, action, params)
    stepped, r, terminated, info = vector_step_env(state, action, params, keys)
    nxt = reset_where(keys, _done(stepped, terminated, params), stepped, params, max(1, n // SPARSE_RESETS))
    return jax.vmap(_ended, (0, 0, 0, 0, 0, None))(stepped, r, terminated, info, nxt, params)

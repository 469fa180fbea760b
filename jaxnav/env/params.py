"""The environment's parameters, nested by concern, and how they are built from maps.

    params = make_params(load_map("maps/train.png"), discs=Discs(count=8), robot=Robot(radius=0.5))
    params.map.occupancy, params.reward.c1, params.discs.radius, params.robot.max_speed

A map bank (`make_bank_params`) is several maps in one EnvParams: their padded occupancy grids are stacked
one above the other, so a position in map m is its map position shifted down by `m * (H + 2 PAD)` rows and
the physics is unchanged (the blocked padding keeps every agent and patch inside its own map). A reset
draws one row of the concatenated start/goal tables, which picks the map and the pair together. A bank
of one map is exactly `make_params`.

Guidance: "euclidean" (the paper's) observes the straight-line goal vector and pays -c1 * |goal - pos|;
"geodesic" observes the steepest descent of the shortest-path distance field to the episode's goal and
pays -c1 * that distance. Its fields are precomputed, one per goal cell of the start/goal table, on the
static map only: the planner behind the guidance does not know the moving obstacles.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.env import obstacles, physics
from jaxnav.env.discs import Discs, as_discs
from jaxnav.env.robot import Robot, fits
from jaxnav.maps import geodesic
from jaxnav.maps.grid import PATCH_SIZE, MapData

GUIDANCE = ("euclidean", "geodesic")


@struct.dataclass
class MapTables:
    """The bank's arrays: occupancy, wall distance, start/goal pairs, guidance fields, the discs' centre grid."""

    occupancy: jax.Array  # float32[M (H + 2 PAD), W + 2 PAD], 1 = blocked, padded maps stacked (M = 1: one map)
    wall_dist: jax.Array  # float32[M (H + 2 PAD) - 2 PAD, W], distance from each cell centre to the nearest wall
    pairs: jax.Array  # int32[P, 4], valid (start_row, start_col, goal_row, goal_col) cells, stacked rows
    pair_slot: jax.Array  # int32[P], the distance field of each pair's goal (all 0 under euclidean guidance)
    fields: jax.Array  # float32[K, H + 4, W + 4], geodesic.field_table per goal ([1, 1, 1] unused if euclidean)
    slot_row0: jax.Array  # float32[K], first stacked row of each field's map
    disc_grid: jax.Array  # float32, like occupancy: 1 where no disc centre may be ([1, 1] without discs)
    disc_cells: jax.Array  # int32[M, N, 2], stacked cells of each map's centre grid
    disc_count: jax.Array  # int32[M], how many of each map's N rows are its own
    hw: tuple = struct.field(pytree_node=False, default=(0, 0))  # (H, W) of every map of the bank


@struct.dataclass
class Reward:
    """The reward's constants (traced leaves): r = r_goal [reached] - c1 d_goal - c2 (d_wall + 0.5)^-c3
    [d_wall <= margin_cutoff, use_margin] - collision_penalty [hit a disc]."""

    c1: jax.Array = 0.05  # r_dist = -c1 * d_goal
    c2: jax.Array = 0.3  # r_margin = -c2 * (d_wall + 0.5) ** -c3 ...
    c3: jax.Array = 1.75
    margin_cutoff: jax.Array = 6.0  # ... when d_wall <= margin_cutoff
    use_margin: jax.Array = 1.0  # 1.0 = with r_margin, 0.0 = the paper's ablation without it
    r_goal: jax.Array = 10.0  # paid on the step the goal is reached
    collision_penalty: jax.Array = 25.0  # paid on the step a disc is hit (the episode ends there)


@struct.dataclass
class EnvParams:
    """Everything an episode depends on: the map bank, the reward, the discs, the robot, and the episode's
    own constants (traced but for `patch_size` and `guidance`)."""

    map: MapTables
    reward: Reward
    discs: Discs  # the moving obstacles (count 0: the static map)
    robot: Robot  # the agent's body, drive and sensor (the defaults: the paper's point)
    goal_radius: jax.Array = 1.0  # the goal is reached when the path passes this close to it
    goal_scale: jax.Array = 10.0  # goal vector = displacement / (distance + goal_scale)
    max_steps: jax.Array = 400  # episodes are truncated after this many steps
    patch_size: int = struct.field(pytree_node=False, default=PATCH_SIZE)
    guidance: str = struct.field(pytree_node=False, default="euclidean")
    descent: str = struct.field(pytree_node=False, default="central")  # geodesic: the field's differences


EPISODE = ("goal_radius", "goal_scale", "max_steps")  # EnvParams' own constants
CONSTS = EPISODE + tuple(f.name for f in dataclasses.fields(Reward))  # what a keyword of make_params sets


def make_params(m: MapData, patch_size: int = PATCH_SIZE, guidance: str = "euclidean", discs: Discs | int = 0,
                robot: Robot = Robot(), descent: str = "central", **consts) -> EnvParams:
    """EnvParams for a precomputed map; `discs` its moving obstacles (a `Discs` spec, or how many with the
    spec's defaults), `robot` its robot; keywords set any of CONSTS (e.g. use_margin=0.0)."""
    return make_bank_params([m], [m.pairs], patch_size, guidance, discs, robot, descent, **consts)


def _constants(consts: dict) -> tuple[dict, Reward]:
    """The episode's constants and the reward, as float32 leaves (max_steps int32)."""
    unknown = set(consts) - set(CONSTS)
    if unknown:
        hint = " (the discs' and the robot's settings go in discs=Discs(...) and robot=Robot(...))"
        raise TypeError(f"unknown environment constants: {sorted(unknown)}{hint}")
    leaf = lambda f, default: jnp.asarray(consts.get(f, default), jnp.int32 if f == "max_steps" else jnp.float32)
    episode = {f: leaf(f, getattr(EnvParams, f)) for f in EPISODE}
    return episode, Reward(**{f.name: leaf(f.name, f.default) for f in dataclasses.fields(Reward)})


def constants(params: EnvParams) -> dict:
    """The keywords of make_params that give `params`' constants (to rebuild it on other tables)."""
    return {**{f: getattr(params, f) for f in EPISODE},
            **{f.name: getattr(params.reward, f.name) for f in dataclasses.fields(Reward)}}


def traced(spec):
    """A spec (`Discs`, `Robot`) with its traced leaves as float32 arrays, as EnvParams holds it."""
    return jax.tree_util.tree_map(jnp.float32, spec)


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


def _guidance_tables(maps: list[MapData], blocked: list[np.ndarray], tables: list[np.ndarray], h: int, w: int,
                     guidance: str, robot: Robot) -> tuple[np.ndarray, ...]:
    """The stacked start/goal pairs, each pair's field slot, the fields and each field's first stacked row."""
    pitch = h + 2 * physics.PAD
    pairs, slots, fields, row0 = [], [], [], []
    for k, (b, t) in enumerate(zip(blocked, tables)):
        t = np.asarray(t, np.int32)
        pairs.append(t + np.array([k * pitch, 0, k * pitch, 0], np.int32))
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
    return np.concatenate(pairs), np.concatenate(slots), fields_arr, row0_arr


def make_bank_params(maps: list[MapData], tables: list[np.ndarray], patch_size: int = PATCH_SIZE,
                     guidance: str = "euclidean", discs: Discs | int = 0, robot: Robot = Robot(),
                     descent: str = "central", **consts) -> EnvParams:
    """EnvParams for a bank of maps, each with its start/goal table (local cells, int[P_m, 4]).

    Maps are padded with blocked cells to a common shape. Under geodesic guidance one distance field is
    built per distinct goal cell of each table. With discs (`Discs`, checked there: DiscError naming the
    setting) each map also gets the grid their centres move on (ValueError naming a map that has no room
    for one); a min_count below the count makes each episode draw how many take part, and turn, tumble
    and stop make them wander, tumble and stop and go (all 0: straight courses, the same program as before).
    A robot with a body plans its geodesic guidance on the cells its centre can occupy (`robot.fits`).
    `descent` is how geodesic guidance differences its fields (`geodesic.sample`).
    """
    if guidance not in GUIDANCE:
        raise ValueError(f"guidance must be one of {GUIDANCE}, got {guidance!r}")
    if descent not in geodesic.DESCENTS:
        raise ValueError(f"descent must be one of {geodesic.DESCENTS}, got {descent!r}")
    d = as_discs(discs).checked().effective()
    robot = robot.checked()
    h = max(m.blocked.shape[0] for m in maps)
    w = max(m.blocked.shape[1] for m in maps)
    fit = lambda a, v: np.pad(a, ((0, h - a.shape[0]), (0, w - a.shape[1])), constant_values=v)
    blocked = [fit(m.blocked, True) for m in maps]
    occ = np.concatenate([physics.pad_occupancy(b) for b in blocked])
    wall = _stack_fields([fit(m.wall_dist.astype(np.float32), 0.0) for m in maps])
    pairs, slots, fields, row0 = _guidance_tables(maps, blocked, tables, h, w, guidance, robot)
    episode, reward = _constants(consts)
    if d.count:
        grid, cells, count = _centre_tables(maps, h, w, d.radius)
    else:
        grid, cells, count = np.zeros((1, 1), np.float32), np.zeros((1, 1, 2), np.int32), np.zeros(1, np.int32)
    tables = MapTables(occupancy=jnp.asarray(occ), wall_dist=jnp.asarray(wall), pairs=jnp.asarray(pairs),
                       pair_slot=jnp.asarray(slots), fields=jnp.asarray(fields), slot_row0=jnp.asarray(row0),
                       disc_grid=jnp.asarray(grid), disc_cells=jnp.asarray(cells), disc_count=jnp.asarray(count),
                       hw=(h, w))
    return EnvParams(map=tables, reward=reward, discs=traced(d), robot=traced(robot), patch_size=patch_size,
                     guidance=guidance, descent=descent, **episode)


def num_maps(params: EnvParams) -> int:
    """Maps in the bank."""
    return params.map.occupancy.shape[0] // (params.map.hw[0] + 2 * physics.PAD)


def nbytes(params: EnvParams) -> int:
    """Memory held by the params' arrays (the map bank)."""
    return sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(params))


def map_shape(params: EnvParams) -> tuple[int, int]:
    """(H, W) of each map of the bank (of the map, for one)."""
    return params.map.hw


def patch_shape(patch_size: int, n_discs: int, robot: Robot = Robot()) -> tuple[int, ...]:
    """An observation's sensor reading: [P, P] (lidar: [B]), or [P, P, 2] ([B, 2]) with moving obstacles
    (now, and one step earlier)."""
    base = (robot.beams,) if robot.sensor == "lidar" else (patch_size, patch_size)
    return base + ((2,) if n_discs else ())


def goal_size(robot: Robot = Robot()) -> int:
    """Length of an observation's goal part: the goal vector, and under diff drive the two velocities."""
    return 4 if robot.drive == "diff" else 2

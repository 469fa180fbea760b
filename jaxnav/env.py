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
pays -c1 * that distance. Its fields are precomputed, one per goal cell of the start/goal table.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

import numpy as np

from jaxnav import geodesic, physics
from jaxnav.maps import PATCH_SIZE, MapData

GUIDANCE = ("euclidean", "geodesic")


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
    patch_size: int = struct.field(pytree_node=False, default=PATCH_SIZE)
    guidance: str = struct.field(pytree_node=False, default="euclidean")
    map_hw: tuple = struct.field(pytree_node=False, default=(0, 0))  # (H, W) of every map of the bank


@struct.dataclass
class EnvState:
    """One environment's state."""

    pos: jax.Array  # float32[2], (row, col)
    goal: jax.Array  # float32[2]
    time: jax.Array  # int32[], steps taken in this episode
    slot: jax.Array  # int32[], the goal's distance field (geodesic guidance; 0 otherwise)


@struct.dataclass
class Observation:
    """What the agent sees: the occupancy patch around it and the normalised goal displacement."""

    patch: jax.Array  # float32[patch_size, patch_size], 1 = blocked
    goal: jax.Array  # float32[2], physics.goal_vector


SCALARS = ("max_speed", "goal_radius", "goal_scale", "c1", "c2", "c3", "margin_cutoff", "use_margin", "r_goal",
           "max_steps")


def make_params(m: MapData, patch_size: int = PATCH_SIZE, guidance: str = "euclidean", **consts) -> EnvParams:
    """EnvParams for a precomputed map; keywords set any constant (e.g. use_margin=0.0)."""
    return make_bank_params([m], [m.pairs], patch_size, guidance, **consts)


def _scalars(consts: dict) -> dict:
    unknown = set(consts) - set(SCALARS)
    if unknown:
        raise TypeError(f"unknown environment constants: {sorted(unknown)}")
    return {f: jnp.asarray(consts.get(f, getattr(EnvParams, f)), jnp.int32 if f == "max_steps" else jnp.float32)
            for f in SCALARS}


def _stack_fields(grids: list[np.ndarray]) -> np.ndarray:
    """Unpadded fields stacked at the occupancy's pitch of H + 2 PAD rows; the rows between maps repeat
    each map's edge rows, so a field sampled past a map's edge reads its edge, as for a single map."""
    tall = np.concatenate([np.pad(g, ((physics.PAD, physics.PAD), (0, 0)), mode="edge") for g in grids])
    return tall[physics.PAD:tall.shape[0] - physics.PAD]


def make_bank_params(maps: list[MapData], tables: list[np.ndarray], patch_size: int = PATCH_SIZE,
                     guidance: str = "euclidean", **consts) -> EnvParams:
    """EnvParams for a bank of maps, each with its start/goal table (local cells, int[P_m, 4]).

    Maps are padded with blocked cells to a common shape. Under geodesic guidance one distance field is
    built per distinct goal cell of each table.
    """
    if guidance not in GUIDANCE:
        raise ValueError(f"guidance must be one of {GUIDANCE}, got {guidance!r}")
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
            fields.append(np.asarray(geodesic.field_table(b, goals)))
            row0.append(np.full(len(goals), k * pitch, np.float32))
        else:
            slots.append(np.zeros(len(t), np.int32))
    if guidance == "geodesic":
        fields_arr, row0_arr = np.concatenate(fields), np.concatenate(row0)
    else:
        fields_arr, row0_arr = np.zeros((1, 1, 1), np.float32), np.zeros(1, np.float32)
    return EnvParams(occupancy=jnp.asarray(occ), wall_dist=jnp.asarray(wall), pairs=jnp.asarray(np.concatenate(pairs)),
                     pair_slot=jnp.asarray(np.concatenate(slots)), fields=jnp.asarray(fields_arr),
                     slot_row0=jnp.asarray(row0_arr), patch_size=patch_size, guidance=guidance, map_hw=(h, w),
                     **_scalars(consts))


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


def observe(state: EnvState, params: EnvParams) -> Observation:
    """The observation of a state."""
    patch = physics.patch_slice(params.occupancy, state.pos, params.patch_size)
    return Observation(patch=patch, goal=goal_signal(state.pos, state.goal, state.slot, params)[0])


def reset_state(key: jax.Array, params: EnvParams) -> EnvState:
    """A fresh episode: one index draw into the start/goal table, each point uniform inside its cell."""
    k_idx, k_jit = jax.random.split(key)
    idx = jax.random.randint(k_idx, (), 0, params.pairs.shape[0])
    row = params.pairs[idx]
    jitter = jax.random.uniform(k_jit, (4,), jnp.float32, 0.05, 0.95)
    pts = row.astype(jnp.float32) + jitter
    return EnvState(pos=pts[:2], goal=pts[2:], time=jnp.int32(0), slot=params.pair_slot[idx])


def reset(key: jax.Array, params: EnvParams) -> tuple[Observation, EnvState]:
    """gymnax-style reset."""
    state = reset_state(key, params)
    return observe(state, params), state


def step_env(state: EnvState, action: jax.Array, params: EnvParams) -> tuple[EnvState, jax.Array, jax.Array, dict]:
    """One step without auto-reset: returns (next state, reward, terminated, info)."""
    a = jnp.clip(jnp.nan_to_num(action.astype(jnp.float32)), -1.0, 1.0)
    new_pos, bend, contact = physics.move(params.occupancy, state.pos, params.max_speed * a)
    path_dist = jnp.minimum(physics.segment_distance(state.pos, bend, state.goal),
                            physics.segment_distance(bend, new_pos, state.goal))
    reached = path_dist <= params.goal_radius
    d_goal = goal_signal(new_pos, state.goal, state.slot, params)[1]
    d_wall = physics.sample_field(params.wall_dist, new_pos)
    r = physics.reward(d_goal, d_wall, reached, params.c1, params.c2, params.c3, params.margin_cutoff,
                       params.r_goal, params.use_margin)
    nxt = EnvState(pos=new_pos, goal=state.goal, time=state.time + 1, slot=state.slot)
    info = {"contact": contact, "d_wall": d_wall, "d_goal": d_goal}
    return nxt, r.astype(jnp.float32), reached, info


def step(key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
    """gymnax-style step with auto-reset: (obs, state, reward, terminated, truncated, info).

    When the episode ends, `obs` and `state` belong to the next episode; the observation and position
    reached by this step stay in `info["final_obs"]` and `info["final_pos"]` for bootstrapping.
    """
    stepped, r, terminated, info = step_env(state, action, params)
    truncated = (stepped.time >= params.max_steps) & ~terminated
    done = terminated | truncated
    fresh = reset_state(key, params)
    nxt = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), fresh, stepped)
    info = {**info, "final_obs": observe(stepped, params), "final_pos": stepped.pos, "length": stepped.time}
    return observe(nxt, params), nxt, r, terminated, truncated, info


def random_actions(key: jax.Array, n: int) -> jax.Array:
    """Uniform actions in [-1, 1]^2 for `n` environments."""
    return jax.random.uniform(key, (n, 2), jnp.float32, -1.0, 1.0)


def vector_reset(key: jax.Array, params: EnvParams, n: int):
    """Reset `n` environments at once."""
    return jax.vmap(reset, in_axes=(0, None))(jax.random.split(key, n), params)


def vector_step(key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
    """Step a batch of environments (leading axis of `state` and `action`) at once."""
    keys = jax.random.split(key, action.shape[0])
    return jax.vmap(step, in_axes=(0, 0, 0, None))(keys, state, action, params)


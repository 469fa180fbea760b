"""The navigation environment, gymnax-style: pure `reset` and `step` over explicit params and state.

    params = make_params(load_map("maps/train.png"))
    obs, state = reset(key, params)
    obs, state, reward, terminated, truncated, info = step(key, state, action, params)

Everything is jit- and vmap-able; vmap over keys, states and actions with `params` shared (in_axes None).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import physics
from jaxnav.maps import PATCH_SIZE, MapData


@struct.dataclass
class EnvParams:
    """The map's arrays and every constant of the environment (all traced leaves but `patch_size`)."""

    occupancy: jax.Array  # float32[H + 2 PAD, W + 2 PAD], 1 = blocked, padded (physics.pad_occupancy)
    wall_dist: jax.Array  # float32[H, W], distance from each cell centre to the nearest blocked square
    pairs: jax.Array  # int32[P, 4], valid (start_row, start_col, goal_row, goal_col) cells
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


@struct.dataclass
class EnvState:
    """One environment's state."""

    pos: jax.Array  # float32[2], (row, col)
    goal: jax.Array  # float32[2]
    time: jax.Array  # int32[], steps taken in this episode


@struct.dataclass
class Observation:
    """What the agent sees: the occupancy patch around it and the normalised goal displacement."""

    patch: jax.Array  # float32[patch_size, patch_size], 1 = blocked
    goal: jax.Array  # float32[2], physics.goal_vector


SCALARS = ("max_speed", "goal_radius", "goal_scale", "c1", "c2", "c3", "margin_cutoff", "use_margin", "r_goal",
           "max_steps")


def make_params(m: MapData, patch_size: int = PATCH_SIZE, **consts) -> EnvParams:
    """EnvParams for a precomputed map; keywords set any constant (e.g. use_margin=0.0)."""
    unknown = set(consts) - set(SCALARS)
    if unknown:
        raise TypeError(f"unknown environment constants: {sorted(unknown)}")
    scalars = {f: jnp.asarray(consts.get(f, getattr(EnvParams, f)), jnp.int32 if f == "max_steps" else jnp.float32)
               for f in SCALARS}
    return EnvParams(
        occupancy=jnp.asarray(physics.pad_occupancy(m.blocked)),
        wall_dist=jnp.asarray(m.wall_dist, jnp.float32),
        pairs=jnp.asarray(m.pairs, jnp.int32),
        patch_size=patch_size,
        **scalars,
    )


def map_shape(params: EnvParams) -> tuple[int, int]:
    """(H, W) of the map inside the padded occupancy grid."""
    h, w = params.occupancy.shape
    return h - 2 * physics.PAD, w - 2 * physics.PAD


def observe(state: EnvState, params: EnvParams) -> Observation:
    """The observation of a state."""
    patch = physics.patch_slice(params.occupancy, state.pos, params.patch_size)
    return Observation(patch=patch, goal=physics.goal_vector(state.pos, state.goal, params.goal_scale))


def reset_state(key: jax.Array, params: EnvParams) -> EnvState:
    """A fresh episode: one index draw into the start/goal table, each point uniform inside its cell."""
    k_idx, k_jit = jax.random.split(key)
    row = params.pairs[jax.random.randint(k_idx, (), 0, params.pairs.shape[0])]
    jitter = jax.random.uniform(k_jit, (4,), jnp.float32, 0.05, 0.95)
    pts = row.astype(jnp.float32) + jitter
    return EnvState(pos=pts[:2], goal=pts[2:], time=jnp.int32(0))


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
    d_goal = jnp.linalg.norm(state.goal - new_pos)
    d_wall = physics.sample_field(params.wall_dist, new_pos)
    r = physics.reward(d_goal, d_wall, reached, params.c1, params.c2, params.c3, params.margin_cutoff,
                       params.r_goal, params.use_margin)
    nxt = EnvState(pos=new_pos, goal=state.goal, time=state.time + 1)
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


"""A fixed-size replay ring buffer that lives on the device, inside the compiled training loop.

Transitions store positions, not patches: a patch is a pure function of the map and the position (and of
the moving obstacles' centres, stored too when there are any), so the learner rebuilds it when it samples
(48 bytes a transition without obstacles instead of about 1 KB).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One step of one environment (a leading batch axis in the buffer)."""

    pos: jax.Array  # float32[2], position before the step
    goal: jax.Array  # float32[2], the observed goal vector before the step
    action: jax.Array  # float32[2], the action taken (after noise and clipping)
    reward: jax.Array  # float32[]
    terminated: jax.Array  # float32[], 1.0 when the goal was reached (no bootstrap)
    next_pos: jax.Array  # float32[2], position after the step, before any auto-reset
    next_goal: jax.Array  # float32[2], goal vector after the step, before any auto-reset
    obstacles: jax.Array  # float32[3, K, 2], obstacle centres one step before, at and after the step
    heading: jax.Array | None = None  # float32[2], diff drive: the heading before and after the step (None: holonomic)


@struct.dataclass
class Buffer:
    """Ring-buffer state: storage, the next write slot and how many slots hold data."""

    data: Transition  # each leaf [capacity, ...]
    insert: jax.Array  # int32[], next slot written
    size: jax.Array  # int32[], filled slots (<= capacity)


def transition_spec(n_obstacles: int = 0, goal_size: int = 2, heading: bool = False) -> Transition:
    """One zero transition, the template of the storage (`goal_size` 4 and a `heading` under diff drive)."""
    z2 = jnp.zeros(2, jnp.float32)
    z = jnp.zeros((), jnp.float32)
    g = jnp.zeros(goal_size, jnp.float32)
    return Transition(pos=z2, goal=g, action=z2, reward=z, terminated=z, next_pos=z2, next_goal=g,
                      obstacles=jnp.zeros((3, n_obstacles, 2), jnp.float32), heading=z2 if heading else None)


def init(capacity: int, n_obstacles: int = 0, goal_size: int = 2, heading: bool = False) -> Buffer:
    """An empty buffer of `capacity` transitions."""
    spec = transition_spec(n_obstacles, goal_size, heading)
    data = jax.tree_util.tree_map(lambda x: jnp.zeros((capacity,) + x.shape, x.dtype), spec)
    return Buffer(data=data, insert=jnp.int32(0), size=jnp.int32(0))


def add(buf: Buffer, batch: Transition, valid: jax.Array | None = None) -> Buffer:
    """Write a batch of transitions (leading axis n <= capacity) at the insert point, wrapping around;
    with `valid` (bool[n]) only those rows, one after another in their order."""
    cap = buf.data.reward.shape[0]
    n = batch.reward.shape[0]
    if valid is None:
        idx = (buf.insert + jnp.arange(n, dtype=jnp.int32)) % cap
        count = n
        data = jax.tree_util.tree_map(lambda store, x: store.at[idx].set(x), buf.data, batch)
    else:  # the others are scattered past the end, and dropped
        count = jnp.sum(valid, dtype=jnp.int32)
        idx = jnp.where(valid, (buf.insert + jnp.cumsum(valid, dtype=jnp.int32) - 1) % cap, cap)
        data = jax.tree_util.tree_map(lambda store, x: store.at[idx].set(x, mode="drop"), buf.data, batch)
    return Buffer(data=data, insert=(buf.insert + count) % cap, size=jnp.minimum(buf.size + count, cap))


def sample(buf: Buffer, key: jax.Array, batch_size: int) -> Transition:
    """Uniform draw, with replacement, of `batch_size` transitions from the filled slots."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buf.size, 1))
    return jax.tree_util.tree_map(lambda store: store[idx], buf.data)


def nbytes(buf: Buffer) -> int:
    """Memory held by the buffer's storage."""
    return sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(buf.data))

"""Greedy episodes of a controller, many at once: outcomes only (fast), or with the full paths recorded.

A controller is `act(params, obs, state) -> action` for a batch: a learned policy reads only the
observation; a planner (`jaxnav.control.controllers`) may read the full state, obstacles included. One
with a memory (MPPI's warm start) passes its `init` and is `act(params, obs, state, memory) -> (action,
memory)`; the memory's leaves are per episode.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.env import nav


@struct.dataclass
class Episodes:
    """Outcome of each of n episodes."""

    success: jax.Array  # bool[n], the goal was reached within max_steps
    collided: jax.Array  # bool[n], the episode ended on a moving obstacle
    length: jax.Array  # int32[n], steps taken (max_steps when it timed out)
    ret: jax.Array  # float32[n], undiscounted return
    contacts: jax.Array  # int32[n], steps that ended in wall contact


@struct.dataclass
class _Carry:
    state: nav.EnvState
    done: jax.Array
    ep: Episodes
    t: jax.Array
    path: jax.Array  # float32[T + 1, n, 2]: positions after each step ([0, n, 2] when not recording)
    centres: jax.Array  # float32[T + 1, n, K, 2]: obstacle centres likewise
    keys: jax.Array  # uint32[n, 2]: each episode's key for its obstacles' random courses ([n, 0] without)
    memory: Any = ()  # the controller's, leaves [n, ...] (none for a controller without one)


def decide(act: Callable, init: Callable | None, params, obs: nav.Observation, state: nav.EnvState, memory):
    """(actions, memory) of a controller with or without a memory (`init` None: `memory` passes through)."""
    if init is None:
        return act(params, obs, state), memory
    return act(params, obs, state, memory)


def start_memory(init: Callable | None, params, state: nav.EnvState):
    """A controller's memory for a batch at its start (() for one without)."""
    return () if init is None else init(params, state)


def _advance(c: _Carry, act: Callable, params, env_params: nav.EnvParams, init: Callable | None = None) -> _Carry:
    """One greedy step of every unfinished episode; finished ones stay frozen."""
    obs = jax.vmap(nav.observe, (0, None))(c.state, env_params)
    live = ~c.done
    keep = lambda a, b: jnp.where(live.reshape(live.shape + (1,) * (a.ndim - 1)), a, b)
    action, memory = decide(act, init, params, obs, c.state, c.memory)
    c = c.replace(memory=jax.tree_util.tree_map(keep, memory, c.memory))  # a finished episode's stays as it was
    keys = jax.vmap(jax.random.fold_in, (0, None))(c.keys, c.t) if nav.draws_turns(env_params) else None
    nxt, r, term, info = nav.vector_step_env(c.state, action, env_params, keys)
    state = jax.tree_util.tree_map(keep, nxt, c.state)
    hit = live & info["collision"]
    ep = Episodes(success=c.ep.success | (live & term & ~hit), collided=c.ep.collided | hit,
                  length=c.ep.length + live, ret=c.ep.ret + jnp.where(live, r, 0.0),
                  contacts=c.ep.contacts + (live & info["contact"]))
    done = c.done | term | (c.t + 1 >= env_params.max_steps)
    if c.path.shape[0]:
        c = c.replace(path=c.path.at[c.t + 1].set(state.pos), centres=c.centres.at[c.t + 1].set(state.obstacles.pos))
    return c.replace(state=state, done=done, ep=ep, t=c.t + 1)


def _start(key: jax.Array, env_params: nav.EnvParams, n: int, starts: nav.EnvState | None, record: int,
           init: Callable | None = None, params=None) -> _Carry:
    state = starts if starts is not None else nav.vector_reset(key, env_params, n)[1]
    n = state.pos.shape[0]
    zeros = jnp.zeros(n, jnp.int32)
    no = jnp.zeros(n, bool)
    ep = Episodes(success=no, collided=no, length=zeros, ret=jnp.zeros(n, jnp.float32), contacts=zeros)
    rows = record + 1 if record else 0
    path = jnp.zeros((rows,) + state.pos.shape, jnp.float32)
    centres = jnp.zeros((rows,) + state.obstacles.pos.shape, jnp.float32)
    if record:
        path, centres = path.at[0].set(state.pos), centres.at[0].set(state.obstacles.pos)
    keys = (jax.random.split(jax.random.fold_in(key, nav.TURN_STREAM), n) if nav.draws_turns(env_params)
            else jnp.zeros((n, 0), jnp.uint32))
    return _Carry(state=state, done=no, ep=ep, t=jnp.int32(0), path=path, centres=centres, keys=keys,
                  memory=start_memory(init, params, state))


# Episodes from which `_run` finishes the last few on their own (a second compiled copy of the step): it
# pays where many episodes are evaluated many times, as train.py's 1000 after every chunk, and costs
# compile time elsewhere (docs/speed.md#design-choices-measured).
TAIL_MIN_EPISODES = 256


def _run(act: Callable, params, env_params: nav.EnvParams, key: jax.Array, n: int, starts: nav.EnvState | None,
         record: int, init: Callable | None = None) -> _Carry:
    """Every episode until it ends. Of `TAIL_MIN_EPISODES` or more, once at most n // 8 are still running,
    those few are gathered and finish on their own, so one slow episode does not keep all n stepping to
    `max_steps` (the periodic evaluation was then about 40% of a default training run). Each episode's
    steps are the same either way."""
    c = _start(key, env_params, n, starts, record, init, params)
    n = c.done.shape[0]
    step = lambda c: _advance(c, act, params, env_params, init)
    unfinished = lambda c: ~jnp.all(c.done)
    if n < TAIL_MIN_EPISODES:
        return jax.lax.while_loop(unfinished, step, c)
    m = n // 8
    c = jax.lax.while_loop(lambda c: jnp.sum(~c.done) > m, step, c)
    idx = jnp.nonzero(~c.done, size=m, fill_value=n)[0]  # the live episodes; n marks an empty slot
    take = lambda x: x[jnp.minimum(idx, n - 1)]
    take_rows = lambda x: x[:, jnp.minimum(idx, n - 1)]
    tail = _Carry(state=jax.tree_util.tree_map(take, c.state), done=take(c.done) | (idx == n),
                  ep=jax.tree_util.tree_map(take, c.ep), t=c.t, path=take_rows(c.path), centres=take_rows(c.centres),
                  keys=take(c.keys), memory=jax.tree_util.tree_map(take, c.memory))
    tail = jax.lax.while_loop(unfinished, step, tail)
    put = lambda full, part: full.at[idx].set(part, mode="drop")
    put_rows = lambda full, part: full.at[:, idx].set(part, mode="drop")
    return c.replace(ep=jax.tree_util.tree_map(put, c.ep, tail.ep), path=put_rows(c.path, tail.path),
                     centres=put_rows(c.centres, tail.centres), memory=jax.tree_util.tree_map(put, c.memory, tail.memory))


def run_greedy(act: Callable, params, env_params: nav.EnvParams, key: jax.Array, n: int,
               starts: nav.EnvState | None = None, init: Callable | None = None) -> Episodes:
    """n episodes from fresh start/goal pairs (or `starts`), until all have ended; no paths kept (`init`:
    a controller's memory, see above)."""
    return _run(act, params, env_params, key, n, starts, 0, init).ep


def record_paths(act: Callable, params, env_params: nav.EnvParams, key: jax.Array, n: int, max_steps: int,
                 starts: nav.EnvState | None = None,
                 init: Callable | None = None) -> tuple[Episodes, jax.Array, nav.EnvState, jax.Array]:
    """Like `run_greedy` (with `env_params.max_steps` = `max_steps`), also returning positions
    [max_steps + 1, n, 2] (row t after step t; rows past an episode's length are not written), the
    starts and the obstacle centres [max_steps + 1, n, K, 2]."""
    return record(act, params, env_params, key, n, max_steps, starts, init)[:4]


def record(act: Callable, params, env_params: nav.EnvParams, key: jax.Array, n: int, max_steps: int,
           starts: nav.EnvState | None = None, init: Callable | None = None):
    """`record_paths`, and the controller's memory at the end (per episode, as it was when it ended)."""
    c0 = _start(key, env_params, n, starts, 0)
    c = _run(act, params, env_params, key, n, c0.state, max_steps, init)
    return c.ep, c.path, c0.state, c.centres, c.memory

"""Greedy episodes of a policy, many at once: outcomes only (fast), or with the full paths recorded."""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import env


@struct.dataclass
class Episodes:
    """Outcome of each of n episodes."""

    success: jax.Array  # bool[n], the goal was reached within max_steps
    length: jax.Array  # int32[n], steps taken (max_steps when it timed out)
    ret: jax.Array  # float32[n], undiscounted return
    contacts: jax.Array  # int32[n], steps that ended in wall contact


@struct.dataclass
class _Carry:
    state: env.EnvState
    done: jax.Array
    ep: Episodes
    t: jax.Array


def _advance(c: _Carry, act: Callable, params, env_params: env.EnvParams) -> tuple[_Carry, jax.Array]:
    """One greedy step of every unfinished episode; finished ones stay frozen."""
    obs = jax.vmap(env.observe, (0, None))(c.state, env_params)
    action = act(params, obs)
    nxt, r, term, info = jax.vmap(env.step_env, (0, 0, None))(c.state, action, env_params)
    live = ~c.done
    state = jax.tree_util.tree_map(lambda a, b: jnp.where(live[:, None] if a.ndim > 1 else live, a, b), nxt, c.state)
    ep = Episodes(success=c.ep.success | (live & term), length=c.ep.length + live,
                  ret=c.ep.ret + jnp.where(live, r, 0.0), contacts=c.ep.contacts + (live & info["contact"]))
    done = c.done | term | (c.t + 1 >= env_params.max_steps)
    return _Carry(state=state, done=done, ep=ep, t=c.t + 1), state.pos


def _start(key: jax.Array, env_params: env.EnvParams, n: int, starts: env.EnvState | None) -> _Carry:
    state = starts if starts is not None else env.vector_reset(key, env_params, n)[1]
    n = state.pos.shape[0]
    zeros = jnp.zeros(n, jnp.int32)
    ep = Episodes(success=jnp.zeros(n, bool), length=zeros, ret=jnp.zeros(n, jnp.float32), contacts=zeros)
    return _Carry(state=state, done=jnp.zeros(n, bool), ep=ep, t=jnp.int32(0))


def run_greedy(act: Callable, params, env_params: env.EnvParams, key: jax.Array, n: int,
               starts: env.EnvState | None = None) -> Episodes:
    """n episodes from fresh start/goal pairs (or `starts`), until all have ended; no paths kept.

    Once at most n // 8 episodes are still running, those few are gathered and finish on their own, so
    one slow episode does not keep all n stepping to `max_steps` (the periodic evaluation was then about
    40% of a default training run). Each episode's steps are the same either way.
    """
    c = _start(key, env_params, n, starts)
    n = c.done.shape[0]
    m = max(1, n // 8)
    step = lambda c: _advance(c, act, params, env_params)[0]
    c = jax.lax.while_loop(lambda c: jnp.sum(~c.done) > m, step, c)
    idx = jnp.nonzero(~c.done, size=m, fill_value=n)[0]  # the live episodes; n marks an empty slot
    take = lambda x: x[jnp.minimum(idx, n - 1)]
    tail = _Carry(state=jax.tree_util.tree_map(take, c.state), done=take(c.done) | (idx == n),
                  ep=jax.tree_util.tree_map(take, c.ep), t=c.t)
    tail = jax.lax.while_loop(lambda c: ~jnp.all(c.done), step, tail)
    return jax.tree_util.tree_map(lambda full, part: full.at[idx].set(part, mode="drop"), c.ep, tail.ep)


def record_paths(act: Callable, params, env_params: env.EnvParams, key: jax.Array, n: int, max_steps: int,
                 starts: env.EnvState | None = None) -> tuple[Episodes, jax.Array, env.EnvState]:
    """Like `run_greedy` for `max_steps` steps, also returning positions [max_steps + 1, n, 2] and starts."""
    c0 = _start(key, env_params, n, starts)
    c, path = jax.lax.scan(lambda c, _: _advance(c, act, params, env_params), c0, None, length=max_steps)
    return c.ep, jnp.concatenate([c0.state.pos[None], path], axis=0), c0.state

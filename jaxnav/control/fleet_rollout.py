"""A controller driving every robot of many fleets at once: episodic fleets until each has ended, or
lifelong fleets for their horizon, with the fleet metrics.

The controller is the single-agent one (`act(params, obs, state) -> action`), called on the robots of
all fleets as one flat batch (observations and per-robot states [E N, ...]): a learned policy, the
follower and the replanners run unchanged; `controllers.prioritized` also reads the fleet's order.

Per robot: success (reached its goal), collided (touched another robot), length (steps to its goal),
deadlocked (`STALL` steps on the map without getting `PROGRESS` cells nearer its goal, by the guidance's
distance), and, lifelong, goals reached and collisions. Per fleet: makespan (episodic: the step at which
its last robot finished, `max_steps` if one never did) and the sum of costs (the lengths of all its
robots, `max_steps` for one that did not reach its goal).
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.control import rollout
from jaxnav.env import fleet, nav

STALL = 50  # steps without progress that make a deadlock
PROGRESS = 0.5  # cells of the goal distance that count as progress


@struct.dataclass
class FleetEpisodes:
    """Outcomes of E fleets of N robots (robot leaves flat, [E N])."""

    success: jax.Array  # bool[E N]: reached its goal (lifelong: at least one)
    collided: jax.Array  # bool[E N]: touched another robot (lifelong: at least once)
    length: jax.Array  # int32[E N]: steps until it finished (episodic)
    deadlocked: jax.Array  # bool[E N]: went STALL steps without progress
    goals: jax.Array  # int32[E N]: goals reached
    collisions: jax.Array  # int32[E N]: collisions
    makespan: jax.Array  # int32[E]: steps until the fleet's last robot finished (episodic)
    steps: jax.Array  # int32[E]: steps the fleet ran


@struct.dataclass
class _Carry:
    fs: fleet.FleetState  # leaves [E, ...]
    key: jax.Array  # draws the lifelong fleets' new goals and starts
    best: jax.Array  # float32[E, N], the nearest each robot has come to its current goal
    stall: jax.Array  # int32[E, N], steps since it last made progress
    ep: FleetEpisodes  # robot leaves [E, N] while running
    over: jax.Array  # bool[E]
    t: jax.Array
    path: jax.Array  # float32[T + 1, N, 2]: fleet 0's robots after each step ([0, N, 2]: not recording)
    goal: jax.Array  # float32[T + 1, N, 2]: and their goals
    on_map: jax.Array  # bool[T + 1, N]: and which were on the map
    memory: Any = ()  # the controller's (`rollout`), leaves [E N, ...]


def _blank(fs: fleet.FleetState, key: jax.Array, record: int) -> _Carry:
    e, n = fs.active.shape
    zi, zb = jnp.zeros((e, n), jnp.int32), jnp.zeros((e, n), bool)
    ep = FleetEpisodes(success=zb, collided=zb, length=zi, deadlocked=zb, goals=zi, collisions=zi,
                       makespan=jnp.zeros(e, jnp.int32), steps=jnp.zeros(e, jnp.int32))
    rows = record + 1 if record else 0
    c = _Carry(fs=fs, key=key, best=jnp.full((e, n), jnp.inf), stall=zi, ep=ep, over=jnp.zeros(e, bool), t=jnp.int32(0),
               path=jnp.full((rows, n, 2), jnp.nan), goal=jnp.zeros((rows, n, 2)), on_map=jnp.zeros((rows, n), bool))
    return _record(c, 0)


def _record(c: _Carry, row) -> _Carry:
    if not c.path.shape[0]:
        return c
    r = c.fs.robots
    return c.replace(path=c.path.at[row].set(jnp.where(c.fs.active[0, :, None], r.pos[0], jnp.nan)),
                     goal=c.goal.at[row].set(r.goal[0]), on_map=c.on_map.at[row].set(c.fs.active[0]))


def _advance(c: _Carry, act: Callable, params, fp: fleet.FleetParams, init: Callable | None) -> _Carry:
    """One step of every running fleet; ended fleets stay frozen."""
    e, n = c.fs.active.shape
    robots = fleet.robots_of(c.fs)
    obs = jax.vmap(nav.observe, (0, None))(robots, fp.env)
    action, memory = rollout.decide(act, init, params, obs, robots, c.memory)
    moving = (c.fs.active & ~c.over[:, None]).reshape(-1)  # the memory of a robot that has left stays as it was
    keep = lambda a, b: jnp.where(moving.reshape(moving.shape + (1,) * (a.ndim - 1)), a, b)
    c = c.replace(memory=jax.tree_util.tree_map(keep, memory, c.memory))
    action = action.reshape(e, n, -1)
    keys = jax.random.split(jax.random.fold_in(c.key, c.t), e)
    nxt, r, term, trunc, info, over = jax.vmap(fleet._advance, (0, 0, 0, None))(keys, c.fs, action, fp)
    run = ~c.over
    live = info["valid"] & run[:, None]
    hit = live & info["collision"]
    reached = live & term & ~hit
    # a goal reached or renewed (lifelong) starts the progress count afresh
    fresh = reached | hit | (live & trunc)
    d = info["d_goal"]
    better = d < c.best - PROGRESS
    best = jnp.where(fresh, jnp.inf, jnp.where(live & better, d, c.best))
    stall = jnp.where(fresh | better, 0, c.stall + live)
    ep = c.ep
    finished = live & (term | trunc)
    ep = ep.replace(success=ep.success | reached, collided=ep.collided | hit,
                    length=jnp.where(reached & (ep.length == 0), info["length"], ep.length),
                    deadlocked=ep.deadlocked | (stall >= STALL), goals=ep.goals + reached,
                    collisions=ep.collisions + hit,
                    makespan=jnp.where(run & jnp.any(finished, axis=1), c.t + 1, ep.makespan),
                    steps=ep.steps + run)
    keep = lambda a, b: jnp.where(run.reshape((e,) + (1,) * (a.ndim - 1)), a, b)
    c = c.replace(fs=jax.tree_util.tree_map(keep, nxt, c.fs), best=best, stall=stall, ep=ep, over=c.over | over,
                  t=c.t + 1)
    return _record(c, c.t)


def _finish(c: _Carry, fp: fleet.FleetParams) -> FleetEpisodes:
    ep = c.ep
    e, n = ep.success.shape
    if fp.mode == "episodic":  # a robot that never reached its goal, or a fleet that never finished: the limit
        ep = ep.replace(length=jnp.where(ep.success, ep.length, fp.env.max_steps),
                        makespan=jnp.where(jnp.all(ep.success, axis=1), ep.makespan, fp.env.max_steps))
    robot = lambda x: x.reshape(e * n)
    return ep.replace(success=robot(ep.success), collided=robot(ep.collided), length=robot(ep.length),
                      deadlocked=robot(ep.deadlocked), goals=robot(ep.goals), collisions=robot(ep.collisions))


def starts(key: jax.Array, fp: fleet.FleetParams, e: int) -> fleet.FleetState:
    """E fresh fleets (the episodes every controller is run on)."""
    return jax.vmap(fleet.reset_state, (0, None))(jax.random.split(key, e), fp)


def run(act: Callable, params, fp: fleet.FleetParams, fs: fleet.FleetState, key: jax.Array, record: int = 0,
        init: Callable | None = None):
    """Every fleet of `fs` ([E, ...]) driven by the controller until it ends (episodic) or for its
    horizon (lifelong), new goals and starts drawn with `key`: the FleetEpisodes, and with `record` > 0
    fleet 0's positions, goals and presence over its first `record` steps ([record + 1, N, ...], NaN
    where a robot has left; `record` must cover the whole run), and the controller's memory at the end
    (`init`: a controller with one, as `rollout` runs it; () without)."""
    step = lambda c: _advance(c, act, params, fp, init)
    c = _blank(fs, key, record).replace(memory=rollout.start_memory(init, params, fleet.robots_of(fs)))
    if fp.mode == "lifelong":
        c = jax.lax.fori_loop(0, fp.horizon, lambda _, c: step(c), c)
    else:
        c = jax.lax.while_loop(lambda c: ~jnp.all(c.over), step, c)
    return _finish(c, fp), c.path, c.goal, c.on_map, c.memory


def summary(ep: FleetEpisodes, fp: fleet.FleetParams) -> dict:
    """The fleet metrics as numbers: per-robot rates, makespan and sum of costs (episodic), throughput
    (goals per robot per 1,000 steps) and collisions per robot per 1,000 steps (lifelong)."""
    out = {"robots": int(ep.success.size), "success": float(jnp.mean(ep.success)),
           "collision": float(jnp.mean(ep.collided)), "deadlock": float(jnp.mean(ep.deadlocked))}
    if fp.mode == "episodic":
        n = fp.agents
        out.update(makespan=float(jnp.mean(ep.makespan)),
                   sum_of_costs=float(jnp.mean(ep.length.reshape(-1, n).sum(axis=1))))
    else:
        per = 1000.0 / jnp.maximum(jnp.repeat(ep.steps, fp.agents), 1)
        out.update(throughput=float(jnp.mean(ep.goals * per)), collisions_per_1000=float(jnp.mean(ep.collisions * per)))
    return out

"""The fused training program: all environments and the DDPG learner in one compiled `lax.scan`.

    trainer = make_trainer(cfg)
    state = trainer.init(key, env_params)               # TrainState
    state, metrics = trainer.run_chunk(state, env_params)  # cfg.chunk_iters iterations, one compiled call
    train = make_train(cfg, env_params); state, metrics = compiler.jit(train)(key)   # the whole run

Every function takes the seed's state first, so `jax.vmap` over seeds is `vmap(f, in_axes=(0, None))`.
"""
from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import compiler
from jaxnav.config import TrainConfig
from jaxnav.env import fleet, nav
from jaxnav.learn import buffer, ddpg


@struct.dataclass
class TrainState:
    """Everything a run carries from one iteration to the next (one seed)."""

    learner: ddpg.LearnerState
    buffer: buffer.Buffer
    env_state: nav.EnvState | fleet.FleetState  # leaves [num_envs, ...] (a fleet's robots: [num_envs, agents, ...])
    obs: nav.Observation  # leaves [n, ...], n = num_envs x agents: one row per robot
    ep_return: jax.Array  # float32[n], return of each robot's running episode so far
    env_steps: jax.Array  # int32[], environment steps taken (all envs)
    key: jax.Array


@struct.dataclass
class IterMetrics:
    """Per-iteration figures (stacked over iterations by the scan)."""

    reward: jax.Array  # mean reward over envs this step
    episodes: jax.Array  # episodes that ended this step
    successes: jax.Array  # ... of which reached the goal
    return_sum: jax.Array  # summed return of the episodes that ended
    length_sum: jax.Array  # summed length of the episodes that ended
    contact: jax.Array  # fraction of envs in wall contact this step
    saturation: jax.Array  # fraction of action components of the policy (pre-noise) with |a| > 0.99
    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array
    collisions: jax.Array  # ... episodes that ended on a moving obstacle


class Trainer(NamedTuple):
    """The compiled pieces of a run for one config."""

    init: Callable  # (key, env_params) -> TrainState
    run_chunk: Callable  # (TrainState, env_params) -> (TrainState, IterMetrics[chunk_iters])
    nets: ddpg.Networks


def init_state(key: jax.Array, env_params: nav.EnvParams, cfg: TrainConfig, replica=None) -> TrainState:
    """A fresh run: new networks, an empty buffer, all environments reset. `replica` (data parallel): the
    device's index; replicas of one key share the networks and get environments and keys of their own."""
    k_learn, k_env, k_run = jax.random.split(key, 3)
    if replica is not None:
        k_env, k_run = jax.random.fold_in(k_env, replica), jax.random.fold_in(k_run, replica)
    resetting = fleet.vector_reset if cfg.agents > 1 else nav.vector_reset
    obs, state = resetting(k_env, env_params, cfg.num_envs)
    return TrainState(learner=ddpg.init_learner(k_learn, cfg.learner, fleet.env_of(env_params).patch_size),
                      buffer=buffer.init(cfg.buffer_size, cfg.discs_seen, nav.goal_size(cfg.robot),
                                         cfg.robot_drive == "diff"),
                      env_state=state, obs=obs,
                      ep_return=jnp.zeros(cfg.steps_per_iter, jnp.float32), env_steps=jnp.int32(0), key=k_run)


def rebuild_batch(t: buffer.Transition, env_params: nav.EnvParams | fleet.FleetParams) -> ddpg.Batch:
    """Observations of sampled transitions: patches are recomputed from the stored positions (and obstacle
    centres: t.obstacles[:, 0 / 1 / 2] are one step before, at and after the step; a fleet's robot: its
    nearest others)."""
    env_params = fleet.env_of(env_params)
    o = t.obstacles
    patch = jax.vmap(nav.patch, (None, 0, 0, 0, 0))
    before, after = (None, None) if t.heading is None else (t.heading[:, 0], t.heading[:, 1])  # diff drive: its frame
    return ddpg.Batch(patch=patch(env_params, t.pos, o[:, 1], o[:, 0], before), goal=t.goal, action=t.action,
                      reward=t.reward, terminated=t.terminated,
                      next_patch=patch(env_params, t.next_pos, o[:, 2], o[:, 1], after), next_goal=t.next_goal)


def explore(ts: TrainState, key: jax.Array, nets: ddpg.Networks, cfg: TrainConfig) -> tuple[jax.Array, jax.Array]:
    """Behaviour actions: uniform during warm-up, else policy + clipped Gaussian noise; also the policy's."""
    k_noise, k_rand = jax.random.split(key)
    pi = nets.actor_fn(ts.learner.actor, ts.obs.patch, ts.obs.goal)
    noisy = jnp.clip(pi + ts.learner.hyper.expl_noise * jax.random.normal(k_noise, pi.shape), -1.0, 1.0)
    uniform = jax.random.uniform(k_rand, pi.shape, jnp.float32, -1.0, 1.0)
    return jnp.where(ts.env_steps < cfg.warmup_steps, uniform, noisy), pi


def headings(state: nav.EnvState, info: dict) -> jax.Array | None:
    """float32[n, 2]: each robot's heading before and after the step (None when holonomic)."""
    if state.drive is None:
        return None
    return jnp.stack([state.drive.heading, info["final_drive"].heading], axis=1)


def rows_mean(valid: jax.Array | None) -> Callable:
    """The mean over the batch's rows (`valid`: over a fleet's robots on the map only)."""
    if valid is None:
        return jnp.mean
    def mean(x):
        per_row = x.size // x.shape[0]
        return jnp.sum(jnp.where(valid.reshape(valid.shape + (1,) * (x.ndim - 1)), x, 0.0)) / jnp.maximum(
            jnp.sum(valid) * per_row, 1)
    return mean


def learn(ls: ddpg.LearnerState, buf: buffer.Buffer, key: jax.Array, env_params: nav.EnvParams,
          nets: ddpg.Networks, cfg: TrainConfig) -> tuple[ddpg.LearnerState, dict]:
    """`cfg.updates_per_iter` gradient steps on fresh minibatches; metrics averaged over them."""
    def body(ls, k):
        k_sample, k_update = jax.random.split(k)
        batch = rebuild_batch(buffer.sample(buf, k_sample, cfg.batch_size), env_params)
        return ddpg.update(ls, batch, k_update, nets)

    ls, m = jax.lax.scan(body, ls, jax.random.split(key, cfg.updates_per_iter))
    return ls, jax.tree_util.tree_map(jnp.mean, m)


def iteration(ts: TrainState, env_params: nav.EnvParams, nets: ddpg.Networks,
              cfg: TrainConfig) -> tuple[TrainState, IterMetrics]:
    """Step every environment once, store the transitions, then learn."""
    key, k_act, k_step, k_learn = jax.random.split(ts.key, 4)
    action, pi = explore(ts, k_act, nets, cfg)
    stepping = fleet.vector_step if cfg.agents > 1 else nav.vector_step
    obs, state, r, term, trunc, info = stepping(k_step, ts.env_state, action, env_params)
    before = fleet.robots_of(ts.env_state)  # each robot's state before the step
    centres = jnp.stack([before.obstacles.prev, before.obstacles.pos, info["final_obstacles"].pos], 1)
    # a collision ends the episode but is no terminal state for the TD target: bootstrapping through it (as
    # through a time limit) makes its value the penalty plus the value of where it happened, never less
    # costly than going on; with a terminal value the goal distance's cost would stop there, and a far
    # agent would gain by hitting an obstacle
    tr = buffer.Transition(pos=before.pos, goal=ts.obs.goal, action=action, reward=r,
                           terminated=(term & ~info["collision"]).astype(jnp.float32), next_pos=info["final_pos"],
                           next_goal=info["final_obs"].goal, obstacles=centres, heading=headings(before, info))
    buf = buffer.add(ts.buffer, tr, info.get("valid"))  # a fleet's finished robots add nothing
    learner, lm = learn(ts.learner, buf, k_learn, env_params, nets, cfg)
    ret = ts.ep_return + r
    done = term | trunc
    mean = rows_mean(info.get("valid"))
    m = IterMetrics(
        reward=mean(r), episodes=jnp.sum(done).astype(jnp.float32),
        successes=jnp.sum(term & ~info["collision"]).astype(jnp.float32),
        collisions=jnp.sum(info["collision"]).astype(jnp.float32),
        return_sum=jnp.sum(jnp.where(done, ret, 0.0)),
        length_sum=jnp.sum(jnp.where(done, info["length"], 0)).astype(jnp.float32),
        contact=mean(info["contact"].astype(jnp.float32)),
        saturation=mean((jnp.abs(pi) > 0.99).astype(jnp.float32)), **lm)
    ts = ts.replace(learner=learner, buffer=buf, env_state=state, obs=obs, ep_return=jnp.where(done, 0.0, ret),
                    env_steps=ts.env_steps + cfg.steps_per_iter, key=key)
    return ts, m


def run_iterations(ts: TrainState, env_params: nav.EnvParams, nets: ddpg.Networks, cfg: TrainConfig,
                   length: int) -> tuple[TrainState, IterMetrics]:
    """`length` iterations under `lax.scan`; metrics stacked over iterations."""
    body = lambda carry, _: iteration(carry, env_params, nets, cfg)
    return jax.lax.scan(body, ts, None, length=length)


def make_trainer(cfg: TrainConfig) -> Trainer:
    """Jitted init and chunk functions for one config (compiled once, reused for every chunk)."""
    nets = ddpg.make_networks(cfg.learner)
    init = compiler.jit(functools.partial(init_state, cfg=cfg))
    chunk = compiler.jit(functools.partial(run_iterations, nets=nets, cfg=cfg, length=cfg.chunk_iters), donate_argnums=0)
    return Trainer(init=init, run_chunk=chunk, nets=nets)


def make_train(cfg: TrainConfig, env_params: nav.EnvParams) -> Callable:
    """`train(key) -> (TrainState, IterMetrics[iterations])`: the whole run as one jittable function.

    It scans over chunks of `cfg.chunk_iters` iterations, the same inner program that `make_trainer`'s
    `run_chunk` compiles, so a run cut into host-side chunks gives the same numbers.
    """
    nets = ddpg.make_networks(cfg.learner)
    n_chunks = -(-cfg.iterations // cfg.chunk_iters)

    def train(key: jax.Array):
        ts = init_state(key, env_params, cfg)
        chunk = lambda ts, _: run_iterations(ts, env_params, nets, cfg, cfg.chunk_iters)
        ts, m = jax.lax.scan(chunk, ts, None, length=n_chunks)
        return ts, jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), m)

    return train

"""The compiled functions of a config on its device layout: init, one chunk of training, evaluation."""
from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from jaxnav import compiler
from jaxnav.config import TrainConfig
from jaxnav.control import fleet_rollout, rollout
from jaxnav.env import nav
from jaxnav.learn import ddpg
from jaxnav.maps.grid import MapData
from jaxnav.train import parallel, trainer
from jaxnav.train.bank import env_params_for, eval_params_for


class Setup(NamedTuple):
    """Everything compiled or precomputed for a config."""

    maps: list[MapData]  # the training bank (one map for most runs)
    params: nav.EnvParams  # training env
    init: Callable  # keys [S] -> TrainState [R] (R: seeds, or data-parallel replicas)
    run_chunk: Callable  # (TrainState [R], params) -> (TrainState, IterMetrics [R, chunk])
    greedy: Callable  # (actor params [S], key) -> Episodes [S, eval_episodes]: the greedy evaluation
    layout: parallel.Layout


def make_setup(cfg: TrainConfig, maps: list[MapData]) -> Setup:
    """Both start/goal tables (evaluation draws fresh pairs from its own) and the jitted functions of the
    config's device layout (`jaxnav.train.parallel`): seeds vmapped (and sharded over the devices), or one
    agent's replicas in `shard_map` with their gradients averaged."""
    layout = parallel.layout_for(cfg)
    params = env_params_for(maps, cfg)
    eval_params = eval_params_for(maps, cfg)
    act = ddpg.greedy_act(ddpg.make_networks(cfg.learner))
    if cfg.agents > 1:  # whole fleets, as many robots as --eval-episodes asks for
        e = max(1, cfg.eval_episodes // cfg.agents)
        fleets = lambda ap, k: fleet_rollout.run(act, ap, eval_params, fleet_rollout.starts(k, eval_params, e), k)[0]
        greedy = jax.vmap(fleets, in_axes=(0, None))
    else:
        greedy = jax.vmap(lambda ap, k: rollout.run_greedy(act, ap, eval_params, k, cfg.eval_episodes), in_axes=(0, None))
    if layout.mode == "data":
        local = parallel.local_config(cfg, layout)
        nets = ddpg.make_networks(local.learner, axis_name=parallel.AXIS)
        replicas = jnp.arange(layout.replicas)
        init = lambda keys: jax.vmap(lambda r: trainer.init_state(keys[0], params, local, replica=r))(replicas)
        chunk = parallel.replica_map(lambda ts, p: trainer.run_iterations(ts, p, nets, local, cfg.chunk_iters), layout)
    else:
        nets = ddpg.make_networks(cfg.learner)
        init = jax.vmap(lambda k: trainer.init_state(k, params, cfg))
        chunk = jax.vmap(lambda ts, p: trainer.run_iterations(ts, p, nets, cfg, cfg.chunk_iters), in_axes=(0, None))
    if layout.mode == "single":
        jitted = (compiler.jit(init), compiler.jit(chunk, donate_argnums=0), compiler.jit(greedy))
    else:
        s, r = layout.sharded(), layout.replicated()
        params = jax.device_put(params, r)
        jitted = (compiler.jit(init, out_shardings=s), compiler.jit(chunk, donate_argnums=0, out_shardings=(s, s)),
                  compiler.jit(greedy, out_shardings=r))
    return Setup(maps, params, *jitted, layout)


def config_hyper(cfg: TrainConfig, n: int) -> dict:
    """The learner's hyperparameters of a config as a state dict with n rows (seeds or replicas). A resumed
    run takes them from its config: it may go on with another --total-steps, hence another learning-rate
    schedule, and checkpoints from before the optimisers' settings were traced do not hold them."""
    rows = lambda x: np.repeat(np.asarray(x)[None], n, axis=0)
    return serialization.to_state_dict(jax.tree_util.tree_map(rows, ddpg.make_hyper(cfg.learner)))


def seed_keys(cfg: TrainConfig) -> jax.Array:
    """One key per seed: seed i of the run uses cfg.seed + i."""
    return jnp.stack([jax.random.PRNGKey(cfg.seed + i) for i in range(cfg.num_seeds)])

"""More devices and hosts, with jax.sharding: seeds spread over devices, or one agent data-parallel.

Every run's state has one leading axis (`TrainState` leaves [R, ...]); what R is depends on the layout:
- "single" (one device): R = --num-seeds, vmapped; the single-device program exactly.
- "seeds" (--num-seeds S over N devices, S divisible by N): the same program with the seed axis sharded,
  S / N seeds per device; no communication.
- "data" (--num-seeds 1 over N devices): R = N replicas of one agent. Each device steps num_envs / N
  environments, writes its own buffer shard of buffer_size / N and samples batch_size / N from it;
  the gradients are averaged over the devices (`lax.pmean` in `shard_map`), so every replica holds the
  same parameters. --num-envs, --batch-size and --buffer-size stay global.

Across hosts (`jax.distributed`), the devices are those of every process and the same layouts apply;
`gather` brings a global state to every process (a collective: all call it) and only process 0 writes.
A data-parallel checkpoint written on N devices resumes on M (`replicas_for`).
"""
from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jaxnav.config import ConfigError, TrainConfig

AXIS = "devices"


@dataclasses.dataclass(frozen=True)
class Layout:
    """How a run uses its devices."""

    mode: str  # "single", "seeds" or "data"
    devices: tuple  # the jax devices used
    replicas: int  # the state's leading axis: seeds, or data-parallel replicas

    @property
    def mesh(self) -> Mesh | None:
        return None if self.mode == "single" else Mesh(np.array(self.devices), (AXIS,))

    def sharded(self) -> NamedSharding | None:
        """Leading axis split over the devices."""
        return None if self.mesh is None else NamedSharding(self.mesh, P(AXIS))

    def replicated(self) -> NamedSharding | None:
        return None if self.mesh is None else NamedSharding(self.mesh, P())


def layout_for(cfg: TrainConfig) -> Layout:
    """The layout of a config on this process's view of the devices (ConfigError naming the flag)."""
    available = jax.devices()
    n = cfg.devices or len(available)
    if not 1 <= n <= len(available):
        hint = (" (on a CPU, XLA_FLAGS=--xla_force_host_platform_device_count=N before the run makes N)"
                if available[0].platform == "cpu" else "")
        raise ConfigError(f"--devices {cfg.devices}: {len(available)} device(s) available{hint}")
    devices = tuple(available[:n])
    if n == 1:
        return Layout("single", devices, cfg.num_seeds)
    if cfg.num_seeds > 1:
        if cfg.num_seeds % n:
            raise ConfigError(f"--num-seeds {cfg.num_seeds} must be divisible by the {n} devices (--devices)")
        return Layout("seeds", devices, cfg.num_seeds)
    for flag in ("num_envs", "batch_size", "buffer_size"):
        if getattr(cfg, flag) % n:
            raise ConfigError(f"--{flag.replace('_', '-')} {getattr(cfg, flag)} must be divisible by the {n} devices "
                              f"of a data-parallel run (--devices)")
    return Layout("data", devices, n)


def local_config(cfg: TrainConfig, layout: Layout) -> TrainConfig:
    """One device's share of a data-parallel config (the config itself otherwise): its environments,
    batch, buffer, warm-up and steps; the iterations (hence the learning-rate schedule) are unchanged."""
    if layout.mode != "data":
        return cfg
    n = layout.replicas
    return dataclasses.replace(cfg, num_envs=cfg.num_envs // n, batch_size=cfg.batch_size // n,
                               buffer_size=cfg.buffer_size // n, warmup_steps=cfg.warmup_steps // n,
                               total_steps=-(-cfg.total_steps // n))


def replica_map(fn: Callable, layout: Layout) -> Callable:
    """`fn(ts, params) -> (ts, metrics)` on one replica's state as a function of the data-parallel state
    (leaves [R, ...], one replica per device), in `shard_map` over the layout's devices; the params are
    whole on every device and the metrics gain the replica axis.

    The state's zero-size leaves (the obstacle arrays of a run without obstacles) go round it: they hold
    nothing, so `fn` gets zeros of their shape and its own are dropped. JAX 0.11.2's CPU compiler crashes
    (a segmentation fault) on a `shard_map` whose outputs hold a zero-size array beside others."""
    def run(ts, params):
        leaves, tree = jax.tree_util.tree_flatten(ts)

        def whole(arrays, lead):  # the state from its non-empty leaves, zeros of shape lead + [...] for the rest
            given = iter(arrays)
            return tree.unflatten([next(given) if x.size else jnp.zeros(lead + x.shape[1:], x.dtype) for x in leaves])

        def one(arrays, params):
            ts, m = fn(whole([a[0] for a in arrays], ()), params)
            stacked = lambda t: jax.tree_util.tree_map(lambda x: x[None], t)
            return [x for x in jax.tree_util.tree_leaves(stacked(ts)) if x.size], stacked(m)

        arrays, m = jax.shard_map(one, mesh=layout.mesh, in_specs=(P(AXIS), P()), out_specs=(P(AXIS), P(AXIS)),
                                  check_vma=False)([x for x in leaves if x.size], params)
        return whole(arrays, leaves[0].shape[:1]), m
    return run


def gather(tree: Any) -> Any:
    """A (possibly multi-host) device tree as NumPy on this process; every process must call it. The
    leaves that span processes are replicated by one compiled program (per mesh and leaf shapes), not one
    per leaf; those this process holds whole are fetched as they are."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    spread = [i for i, x in enumerate(leaves) if isinstance(x, jax.Array) and not x.is_fully_addressable]
    if not spread:  # one process (or nothing that spans processes): as it is, on the host
        return jax.device_get(tree)
    meshes = {getattr(leaves[i].sharding, "mesh", None) for i in spread}
    if len(meshes) != 1 or None in meshes:  # not one mesh: leaf by leaf
        from jax.experimental import multihost_utils
        return multihost_utils.process_allgather(tree, tiled=True)
    out = [None if i in spread else jax.device_get(x) for i, x in enumerate(leaves)]
    for i, x in zip(spread, _replicate(meshes.pop(), len(spread))(*(leaves[i] for i in spread))):
        out[i] = np.asarray(x.addressable_data(0))
    return jax.tree_util.tree_unflatten(treedef, out)


@functools.cache
def _replicate(mesh: Mesh, n: int):
    """n arrays of `mesh` replicated on all its devices (an all-gather across the processes)."""
    return jax.jit(lambda *xs: xs, out_shardings=(NamedSharding(mesh, P()),) * n)


def put(tree: Any, layout: Layout) -> Any:
    """A host tree (leading axis R) onto the layout's devices."""
    s = layout.sharded()
    return jax.device_put(tree) if s is None else jax.device_put(tree, s)


SUMMED = ("episodes", "successes", "return_sum", "length_sum", "collisions")


def combine(m, layout: Layout):
    """Per-replica metrics [R, iters] as one agent's [1, iters] in data-parallel mode (counts summed over
    the devices, the rest averaged); unchanged otherwise."""
    if layout.mode != "data":
        return m
    return m.replace(**{f.name: (np.sum if f.name in SUMMED else np.mean)(getattr(m, f.name), axis=0, keepdims=True)
                        for f in dataclasses.fields(m)})


def replicas_for(state: dict, cfg: TrainConfig, n: int) -> dict:
    """A stored data-parallel state dict (leaves [N, ...]) as n replicas: the networks of replica 0 for
    all, the environments and replay transitions pooled and dealt out evenly (a remainder of fewer than
    n transitions is dropped), step counts shared out, keys derived afresh. State with N = n unchanged."""
    old = np.asarray(state["env_steps"]).shape[0]
    if old == n:
        return state
    if cfg.num_envs % n or cfg.buffer_size % n:
        raise ConfigError(f"--devices {n}: --num-envs and --buffer-size must be divisible by it to resume")
    first = lambda t: jax.tree_util.tree_map(lambda x: np.repeat(np.asarray(x)[:1], n, axis=0), t)
    def deal(t):  # [N, E / N, ...] -> [n, E / n, ...]
        return jax.tree_util.tree_map(lambda x: np.asarray(x).reshape(
            (n, np.asarray(x).shape[0] * np.asarray(x).shape[1] // n) + np.asarray(x).shape[2:]), t)
    buf = state["buffer"]
    size, cap = np.asarray(buf["size"]), cfg.buffer_size // n
    pooled = jax.tree_util.tree_map(lambda x: np.concatenate([np.asarray(x)[r, :size[r]] for r in range(old)]),
                                    buf["data"])
    each = min(cap, int(size.sum()) // n)
    data = jax.tree_util.tree_map(
        lambda x: np.concatenate([x[: n * each].reshape((n, each) + x.shape[1:]),
                                  np.zeros((n, cap - each) + x.shape[1:], x.dtype)], axis=1), pooled)
    steps = np.full(n, int(np.asarray(state["env_steps"]).sum()) // n, np.asarray(state["env_steps"]).dtype)
    key0 = np.asarray(state["key"])[0]
    keys = np.stack([np.asarray(jax.random.fold_in(key0, r)) for r in range(n)])
    return {**state, "learner": first(state["learner"]), "env_state": deal(state["env_state"]), "obs": deal(state["obs"]),
            "ep_return": deal(state["ep_return"]), "env_steps": steps, "key": keys,
            "buffer": {"data": data, "insert": np.full(n, each % cap, np.int32), "size": np.full(n, each, np.int32)}}

"""`Policy.act` under geodesic guidance with goals it has not seen: 64 agents, 64 new goal cells a call.

    python -m jaxnav.studies.policy_act [--map maze2.png] [--agents 64]

The policy is a freshly initialised one (the time does not depend on its weights). Prints the first call
(compiling), a second call with 64 other new goals, a call with goals seen before, and, for comparison,
the fields built one goal at a time, as each new goal cell was before the batched build.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.adapters import policy
from jaxnav.config import TrainConfig
from jaxnav.learn import ddpg
from jaxnav.maps import geodesic
from jaxnav.maps.files import resolve_map_path
from jaxnav.maps.grid import load_map
from jaxnav.train import bank, checkpoint, trainer


def fresh_policy(cfg: TrainConfig, folder: str) -> policy.Policy:
    """The Policy of an untrained run of `cfg`, saved as a checkpoint and loaded back."""
    maps = bank.bank_for(cfg)
    params = bank.env_params_for(maps, cfg)
    keys = jnp.stack([jax.random.PRNGKey(0)])
    shapes = jax.eval_shape(jax.vmap(lambda k: trainer.init_state(k, params, cfg)), keys)
    learner = jax.jit(jax.vmap(lambda k: ddpg.init_learner(k, cfg.learner, params.patch_size)))(keys)
    ts = jax.tree_util.tree_map(lambda x: np.zeros(x.shape, x.dtype), shapes).replace(learner=learner)
    path = f"{folder}/{checkpoint.FILENAME}"
    checkpoint.save(path, cfg, [(m.name, m.blocked) for m in maps], jax.device_get(ts), {"chunks": 0, "rows": []})
    return policy.load(path)


def seconds(fn) -> float:
    t = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxnav.studies.policy_act", description=__doc__.splitlines()[0])
    p.add_argument("--map", default="maze2.png")
    p.add_argument("--agents", type=int, default=64)
    ns = p.parse_args(argv)
    cfg = TrainConfig(map=ns.map, procedural=0, guidance="geodesic", num_envs=4, buffer_size=16, goals_per_map=4)
    m = load_map(resolve_map_path(ns.map), min_goal_dist=4.0)
    with tempfile.TemporaryDirectory() as folder:
        pi = fresh_policy(cfg, folder)
    cells = np.random.default_rng(0).permutation(np.argwhere(~m.blocked))[: 3 * ns.agents] + 0.5
    pos = np.repeat(cells[-1:], ns.agents, axis=0).astype(np.float32)
    goals = [cells[k * ns.agents:(k + 1) * ns.agents].astype(np.float32) for k in range(3)]
    first = seconds(lambda: pi.act(m.blocked, pos, goals[0]))
    new = seconds(lambda: pi.act(m.blocked, pos, goals[1]))
    seen = seconds(lambda: pi.act(m.blocked, pos, goals[0]))
    cells3 = np.floor(goals[2]).astype(np.int32)
    one_by_one = seconds(lambda: [geodesic.field_table(m.blocked, c[None]) for c in cells3])
    print(f"Policy.act on {ns.map} ({m.blocked.shape[0]}x{m.blocked.shape[1]}), {ns.agents} agents, {ns.agents} new "
          f"goal cells a call: first call {first:.2f} s (compiling), next {new:.2f} s, goals seen before {seen:.3f} s; "
          f"their fields one goal at a time: {one_by_one:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

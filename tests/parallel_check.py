"""Run by tests/test_parallel.py in a process that sees two CPU devices
(XLA_FLAGS=--xla_force_host_platform_device_count=2): trains on two devices, resumes the seeds' run on one
and on two, updates on one and on two, and prints what it found as JSON for the test to assert on (the
data-parallel run is resumed on one device by test_parallel.py itself, in a one-device process)."""
import dataclasses
import json
import os
import shutil
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from helpers import TINY  # noqa: E402

from jaxnav import compiler
from jaxnav.cli import train as train_cli  # noqa: E402
from jaxnav.learn import ddpg
from jaxnav.studies import devices as device_bench
from jaxnav.train import checkpoint, parallel

FLAGS = [*TINY, "--total-steps", "640"]


def rows(path):
    return np.loadtxt(os.path.join(path, "metrics.csv"), delimiter=",", skiprows=1)


def replicas_equal(path):
    leaves = jax.tree_util.tree_leaves(checkpoint.load(path).state["learner"])
    return all(np.array_equal(np.asarray(x)[0], np.asarray(x)[r]) for x in leaves for r in range(np.shape(x)[0]))


def update_on_shards(n: int, ld: checkpoint.Loaded) -> dict:
    """One gradient step of a data-parallel checkpoint's learner (its replica 0) on a fixed global batch of
    64: on one device, and as n shards of 64 / n whose gradients are averaged (the data-parallel update).
    Largest parameter and loss differences."""
    cfg = dataclasses.replace(ld.config, batch_size=64)
    nets = ddpg.make_networks(cfg.learner)
    template = jax.eval_shape(lambda: ddpg.init_learner(jax.random.PRNGKey(0), cfg.learner, 11))  # shapes: nothing compiled
    replica = jax.tree_util.tree_map(lambda x: x[0], ld.state["learner"])
    ls = jax.tree_util.tree_map(jnp.asarray, checkpoint.restore_into(template, replica, "data_2"))
    rng = np.random.default_rng(1)  # drawn on the host: no program to compile for the batch
    b = 64
    batch = ddpg.Batch(patch=rng.uniform(size=(b, 11, 11)), goal=rng.uniform(-0.5, 1.0, (b, 2)),
                       action=rng.uniform(-1.0, 1.0, (b, 2)), reward=rng.normal(size=b), terminated=np.zeros(b),
                       next_patch=rng.uniform(size=(b, 11, 11)), next_goal=rng.uniform(-0.5, 1.0, (b, 2)))
    batch = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), batch)
    key = jax.random.PRNGKey(1)
    one, m_one = jax.jit(lambda ls, batch: ddpg.update(ls, batch, key, nets))(ls, batch)
    sharded_nets = ddpg.make_networks(cfg.learner, axis_name=parallel.AXIS)
    layout = parallel.Layout("data", tuple(jax.devices()[:n]), n)
    spec = jax.sharding.PartitionSpec(parallel.AXIS)
    run = jax.shard_map(lambda ls, batch: ddpg.update(ls, batch, key, sharded_nets), mesh=layout.mesh,
                        in_specs=(jax.sharding.PartitionSpec(), spec), out_specs=jax.sharding.PartitionSpec(),
                        check_vma=False)
    many, m_many = jax.jit(run)(ls, batch)
    leaves = lambda *trees: [np.asarray(x) for t in trees for x in jax.tree_util.tree_leaves(t)]  # compared on the host
    diff = max(float(np.max(np.abs(a - c))) for a, c in zip(leaves(one.actor, one.critic), leaves(many.actor, many.critic)))
    moved = max(float(np.max(np.abs(a - c))) for a, c in zip(leaves(one.critic), leaves(ls.critic)))
    return {"param_diff": diff, "param_step": moved, "critic_loss": [float(m_one["critic_loss"]),
                                                                      float(m_many["critic_loss"])]}


def main(out: str) -> None:
    assert len(jax.devices()) == 2, jax.devices()
    compiler.use_cache()  # the session's, as train.py finds it (helpers.cli_env)
    res = {}
    for name, extra in (("seeds_2", ["--num-seeds", "2", "--devices", "2"]), ("data_2", ["--devices", "2"])):
        res[name + "_rc"] = train_cli.main([*FLAGS, *extra, "--out", os.path.join(out, name)])
    res["seeds_rows"] = rows(os.path.join(out, "seeds_2")).shape[0]
    res["data_replicas_equal"] = replicas_equal(os.path.join(out, "data_2"))
    for name, devices in (("seeds_2", "1"), ("seeds_2", "2")):
        path = os.path.join(out, f"{name}-resumed-on-{devices}")
        shutil.copytree(os.path.join(out, name), path)
        res[f"{name}_resume_{devices}_rc"] = train_cli.main(["--resume", path, "--total-steps", "800", "--devices", devices])
        res[f"{name}_resume_{devices}_rows"] = rows(path).shape[0]
    # the chunk after the checkpoint, both seeds on one device against one seed per device
    on_1, on_2 = (rows(os.path.join(out, f"seeds_2-resumed-on-{d}")) for d in (1, 2))
    res["seeds_max_diff"] = float(np.nanmax(np.abs(on_1[-2:] - on_2[-2:])))  # its row per seed
    data = checkpoint.load(os.path.join(out, "data_2"))
    res["update"] = update_on_shards(2, data)
    # the device benchmark on the configs trained above: their programs are in the compilation cache
    configs = {"data": data.config, "seeds": checkpoint.load(os.path.join(out, "seeds_2")).config}
    res["bench"] = device_bench.devices_here(2, quick=True, configs=configs)
    print(json.dumps(res))


if __name__ == "__main__":
    main(sys.argv[1])

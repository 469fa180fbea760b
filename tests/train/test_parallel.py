"""More devices on CPU: forced host devices in a child process (the flag must be set before JAX starts).
Several hosts are in test_hosts.py."""
import json
import os
import shutil
import subprocess
import sys

import pytest
from helpers import ROOT, cli_env, inproc
from parallel_check import rows

pytestmark = pytest.mark.slow  # trains, or runs the CLIs in processes of their own


def two_devices_env() -> dict:
    env = cli_env()
    return {**env, "XLA_FLAGS": f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2".strip()}


@pytest.fixture(scope="module")
def checks(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("parallel"))
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "tests", "parallel_check.py"), out], cwd=ROOT,
                          env=two_devices_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    # the two devices' data-parallel run resumed here, on this process's one device: the one-device program
    # of the CLI tests' tiny config (test_cli.py), so compiled once in the session's cache for both
    path = os.path.join(out, "data_2-resumed-on-1")
    shutil.copytree(os.path.join(out, "data_2"), path)
    res["data_2_resume_1_rc"] = inproc("train.py", "--resume", path, "--total-steps", "800", "--devices", "1").returncode
    res["data_2_resume_1_rows"] = rows(path).shape[0]
    return res


def test_seeds_across_two_devices_equal_one_device(checks):
    """Two seeds, one per device, resumed from their checkpoint on two devices and on one: the chunk after
    it is the same program, partitioned or not, so equal to fp32 rounding (measured: identical
    metrics.csv values on an AVX-512 Xeon)."""
    assert checks["seeds_2_rc"] == 0
    assert checks["seeds_rows"] == 8  # 4 chunks x 2 seeds
    for devices in ("1", "2"):
        assert checks[f"seeds_2_resume_{devices}_rc"] == 0 and checks[f"seeds_2_resume_{devices}_rows"] == 10
    assert checks["seeds_max_diff"] <= 1e-4


def test_data_parallel_keeps_every_replica_identical_and_resumes_elsewhere(checks):
    assert checks["data_2_rc"] == 0
    assert checks["data_replicas_equal"]  # the same parameters on every device, bit for bit, after 40 updates
    assert checks["data_2_resume_1_rc"] == 0 and checks["data_2_resume_1_rows"] == 5  # two devices' run on one


def test_data_parallel_update_equals_one_device_update(checks):
    """One update on a fixed global batch of 64, as two shards of 32 with averaged gradients, against the
    same update on one device: equal to the rounding of the reordered sums (1e-5 of parameters of order
    0.1, far below the step itself)."""
    u = checks["update"]
    assert u["param_diff"] <= 1e-5 < u["param_step"]
    assert u["critic_loss"][0] == pytest.approx(u["critic_loss"][1], rel=1e-5)


def test_device_benchmark_on_two_devices(checks):
    b = checks["bench"]
    assert b["devices"] == 2 and b["data"]["env_steps_per_s"] > 0 and b["data"]["updates_per_s"] > 0
    assert b["seeds"]["num_seeds"] == 2 and b["seeds"]["chunk_s"] > 0


def test_replica_map_keeps_zero_size_leaves_out_of_the_shard_map():
    """`parallel.replica_map` (here on this process's first device): the function sees one replica's state,
    with zeros of the right shape where the state has a zero-size leaf; what it returns comes back whole,
    the empty leaf rebuilt with its shape and dtype and the metrics with the replica axis (JAX 0.11.2
    crashes compiling a shard_map with such an output beside others: the two-device tests above run
    through it)."""
    import jax
    import jax.numpy as jnp

    from jaxnav.train import parallel
    layout = parallel.Layout("data", tuple(jax.devices()[:1]), 1)
    ts = {"pos": jnp.arange(16.0).reshape(1, 8, 2), "discs": jnp.zeros((1, 8, 0, 2)), "steps": jnp.ones(1, jnp.int32)}
    seen = {}

    def step(t, p):
        seen.update({k: (v.shape, v.dtype) for k, v in t.items()})
        return {**t, "pos": t["pos"] + p, "steps": t["steps"] + 1}, t["pos"].sum()

    out, m = jax.jit(parallel.replica_map(step, layout))(ts, jnp.float32(1.0))
    assert seen == {"pos": ((8, 2), jnp.float32), "discs": ((8, 0, 2), jnp.float32), "steps": ((), jnp.int32)}
    assert out["discs"].shape == (1, 8, 0, 2) and out["discs"].dtype == jnp.float32
    assert out["pos"].tolist() == (ts["pos"] + 1).tolist() and out["steps"].tolist() == [2] and m.tolist() == [120.0]

"""More devices and hosts, on CPU: forced host devices in a child process (the flag must be set before
JAX starts), and two processes on localhost joined by jax.distributed over gloo."""
import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_cli import CACHE, ROOT, TINY, cli_env  # noqa: E402


def two_devices_env() -> dict:
    return {**cli_env(), "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}


@pytest.fixture(scope="module")
def checks(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("parallel"))
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "tests", "parallel_check.py"), out], cwd=ROOT,
                          env=two_devices_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_seeds_across_two_devices_equal_one_device(checks):
    """Two seeds, one per device, against both on one device: the same program but partitioned, so equal
    to fp32 rounding (measured: identical metrics.csv values on an AVX-512 Xeon); and a checkpoint of the
    two-device run resumes on one device and on two."""
    assert checks["seeds_2_rc"] == 0 and checks["seeds_1_rc"] == 0
    assert checks["seeds_rows"] == 8  # 4 chunks x 2 seeds
    assert checks["seeds_max_diff"] <= 1e-4
    for devices in ("1", "2"):
        assert checks[f"seeds_2_resume_{devices}_rc"] == 0 and checks[f"seeds_2_resume_{devices}_rows"] == 10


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
    assert b["seeds"]["num_seeds"] == 4 and b["seeds"]["chunk_s"] > 0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_train_one_agent(tmp_path):
    """Two processes on localhost (one CPU device each), data-parallel through jax.distributed and gloo:
    both hold identical parameters at the end (the checkpoint gathers every device's replica), and only
    process 0 wrote the run folder or printed progress."""
    out = str(tmp_path / "run")
    port = free_port()
    cmd = lambda i: [sys.executable, os.path.join(ROOT, "train.py"), *TINY, "--total-steps", "480", "--out", out,
                     "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i)]
    env = {**cli_env(), "JAX_COMPILATION_CACHE_DIR": CACHE + "-hosts"}
    procs = [subprocess.Popen(cmd(i), cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in (1, 0)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs[1][1][-2000:] + outs[0][1][-2000:]
    (out1, err1), (out0, err0) = outs
    assert "done: 480 env steps" in out0 and "data over 2 devices" in err0
    assert "done:" not in out1 and "steps/s" not in err1 and "replay buffer" not in err1
    from jaxnav import checkpoint
    import jax
    leaves = jax.tree_util.tree_leaves(checkpoint.load(out).state["learner"])
    assert all(np.shape(x)[0] == 2 and np.array_equal(np.asarray(x)[0], np.asarray(x)[1]) for x in leaves)
    assert sorted(os.listdir(out)) == ["checkpoint.ckpt", "curves.png", "metrics.csv", "timing.csv"]

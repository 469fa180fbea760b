"""Several hosts, on one machine: two processes on localhost joined by jax.distributed over gloo."""
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import CACHE, ROOT, TINY, cli_env

pytestmark = pytest.mark.slow  # trains, or runs the CLIs in processes of their own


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
    env = {**cli_env(), "JAX_COMPILATION_CACHE_DIR": os.path.join(CACHE, "hosts")}  # its own: two processes, one program
    procs = [subprocess.Popen(cmd(i), cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in (1, 0)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs[1][1][-2000:] + outs[0][1][-2000:]
    (out1, err1), (out0, err0) = outs
    assert "done: 480 env steps" in out0 and "data over 2 devices" in err0
    assert "done:" not in out1 and "steps/s" not in err1 and "replay buffer" not in err1
    import jax

    from jaxnav.train import checkpoint
    leaves = jax.tree_util.tree_leaves(checkpoint.load(out).state["learner"])
    assert all(np.shape(x)[0] == 2 and np.array_equal(np.asarray(x)[0], np.asarray(x)[1]) for x in leaves)
    assert sorted(os.listdir(out)) == ["checkpoint.ckpt", "curves.png", "metrics.csv", "run.lock", "timing.csv"]


def test_a_lost_peer_ends_the_survivor_at_once_with_one_line(tmp_path):
    """Process 1 is killed after the first chunk: process 0 ends within seconds with one line naming the
    loss and the resume command, exit code 3, and its last checkpoint loads."""
    out = str(tmp_path / "run")
    port = free_port()
    cmd = lambda i: [sys.executable, "-u", os.path.join(ROOT, "train.py"), *TINY, "--total-steps", "4800000", "--out",
                     out, "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i),
                     "--host-timeout", "20"]
    env = {**cli_env(), "JAX_COMPILATION_CACHE_DIR": os.path.join(CACHE, "hosts")}
    p1 = subprocess.Popen(cmd(1), cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    p0 = subprocess.Popen(cmd(0), cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in p0.stderr:  # the first progress line: a chunk done and its checkpoint written
            if "steps/s" in line:
                break
        p1.kill()
        t = time.time()
        _, err = p0.communicate(timeout=120)
    finally:
        for p in (p0, p1):
            p.kill()
            p.wait()
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert p0.returncode == 3 and time.time() - t < 60, err[-2000:]
    assert lines[-1].startswith("error: process 0 lost another process of this run") and f"--resume {out}" in lines[-1]
    assert "Traceback" not in err

    from jaxnav.train import checkpoint
    assert checkpoint.load(out).extra["chunks"] >= 1

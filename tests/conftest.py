"""Shared fixtures: maps and compiled functions are built once per module."""
import os
import shutil
import subprocess
import sys
import tempfile
import warnings

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tests/helpers.py

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAPS = os.path.join(ROOT, "maps")


@pytest.fixture(scope="session")
def train_map():
    from jaxnav.maps.grid import load_map
    return load_map(os.path.join(MAPS, "train.png"))


@pytest.fixture(scope="session")
def room_map():
    from jaxnav.maps.grid import load_map
    return load_map(os.path.join(MAPS, "room16.png"), min_goal_dist=4.0)


# XLA:CPU compiles the suite's programs fastest with LLVM at -O0 and the older fusion emitters, and most
# of the suite's time is compiling (measured on the 2-core Intel Xeon, the tiny room's learning program:
# 13.6 s to compile with XLA's defaults, 5.3 s at -O1, 3.6 s at -O0). But -O0 code runs 3x slower (that
# program: 10.4, 10.6 and 31.9 s to run), so the learning tests' programs, which run for minutes of the
# suite, compile at -O1 (`helpers.learning_jit`; their margins were measured that way). Either way they
# compute the same functions, rounded differently, as another CPU would: the tests are written to hold
# across that (docs/testing.md). `JAXNAV_TEST_XLA_FLAGS= pytest` (empty)
# compiles as a user's run does.
FAST_LEVEL = "--xla_backend_optimization_level=0"
FAST_COMPILE = f"{FAST_LEVEL} --xla_cpu_use_fusion_emitters=false"
LEARNING_LEVEL = 1  # the learning programs' LLVM level under FAST_LEVEL (`helpers.learning_options`)


def accepted(xla_flags: str) -> bool:
    """Whether this XLA knows the flags (an unknown one in XLA_FLAGS aborts the process, so ask a child)."""
    env = {**os.environ, "XLA_FLAGS": xla_flags, "JAX_PLATFORMS": "cpu"}
    probe = "import jax; jax.jit(lambda x: x + 1)(1)"
    return subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True).returncode == 0


def suite_xla_flags() -> tuple[str, str]:
    """The XLA_FLAGS the suite runs under (the user's own plus the fast-compile ones) and the fast-compile
    ones it added: those this XLA knows, with a warning naming any it does not (JAX 0.11.2's XLA has no
    --xla_cpu_use_fusion_emitters, and keeps -O0)."""
    own = os.environ.get("XLA_FLAGS", "")
    extra = os.environ.get("JAXNAV_TEST_XLA_FLAGS", FAST_COMPILE).split()
    if extra and not accepted(" ".join([own, *extra])):
        known = [f for f in extra if accepted(f"{own} {f}")]
        unknown = " ".join(f for f in extra if f not in known)
        warnings.warn(f"this XLA does not accept {unknown}: the tests compile without it")
        extra = known
    return f"{own} {' '.join(extra)}".strip(), " ".join(extra)


def set_suite_xla_flags() -> None:
    """Set XLA_FLAGS for this process and its children (before JAX starts) and JAXNAV_TEST_XLA_FLAGS to the
    flags it added."""
    os.environ["XLA_FLAGS"], os.environ["JAXNAV_TEST_XLA_FLAGS"] = suite_xla_flags()


def pytest_configure(config):
    """JAX's CPU backend unless JAX_PLATFORMS says otherwise (a GPU machine runs the suite as a CPU one;
    `JAX_PLATFORMS=cuda pytest` asks for the GPU, whose margins nobody measured).

    One persistent compilation cache for the whole test session, shared by the workers, their
    subprocesses and the tests in them: a program compiled twice (the same HLO from two tests, or a run
    and its resume) is compiled once. Made by the first process (the controller) and removed by it, which
    also sets the compile flags for all of them (`set_suite_xla_flags`).

    Every program goes in the cache, not only those that took a second to compile (JAX's default): each
    process of the session (the workers, the CLI tests' train.py runs, the two-device child) otherwise
    compiles again the hundreds of small programs of loading a map and building its params (measured on
    the 2-core Intel Xeon, the CLI, bank, two-device and two-host files: 191-210 s of CPU against 215-223 s)."""
    os.environ.setdefault("JAX_PLATFORMS", "cpu")  # a CPU suite (its flags and margins are CPU's), on any machine
    if "JAXNAV_TEST_CACHE" not in os.environ:
        os.environ["JAXNAV_TEST_CACHE"] = tempfile.mkdtemp(prefix="jaxnav-test-xla-cache-")
        config.jaxnav_cache_owner = True
        set_suite_xla_flags()
    os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ["JAXNAV_TEST_CACHE"]  # as helpers.cli_env gives the children
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    pin_worker()


MAX_WORKERS = 6  # past this the heaviest file (about 75 s of the 2-core machine's 4 minutes) bounds the run
WORKER_BYTES = 3 * 2**30  # a worker's peak resident memory with its subprocesses, rounded up


def available_bytes() -> int:
    """Physical memory available now (Linux), or a large number where unknown: `jaxnav.train.memory.available_bytes`,
    which pytest's controller would import JAX for."""
    try:
        with open("/proc/meminfo") as f:
            return next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
    except (OSError, StopIteration):
        return 1 << 62


def worker_cpus(worker: int, workers: int, cpus: list[int]) -> list[int]:
    """The CPUs of test worker `worker` (0 .. workers - 1): every `workers`-th of `cpus`, so that no two
    workers share one while there are CPUs enough (2 CPUs, 2 workers: one each)."""
    return cpus[worker % len(cpus)::workers]


def xdist_worker() -> tuple[int, int] | None:
    """(this pytest-xdist worker's index, the number of workers), or None outside a worker."""
    worker, workers = os.environ.get("PYTEST_XDIST_WORKER"), os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    return (int(worker.removeprefix("gw")), int(workers)) if worker and workers else None


PIN_ERROR = "JAXNAV_TEST_PIN_ERROR"  # why this worker could not be pinned (test_compiler.py skips on it)


def pin_worker() -> None:
    """Keep this pytest-xdist worker, and the processes it starts, on CPUs of its own (`worker_cpus`; Linux,
    before JAX starts). XLA:CPU sizes its thread pool by the CPUs a process may use, and every worker's
    pool spanning every core only makes the workers' threads take turns: on the 2-core Intel Xeon, the
    obstacle learning test's training program runs in 9.4 s of CPU on one core against 17.8 s (11.6 s
    wall) on both, and compiles in 10.1 s against 14.0 s. The results are the same (checked: that test's
    three collision rates, and the room learning test's three success rates)."""
    me = xdist_worker()
    if me and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, worker_cpus(*me, sorted(os.sched_getaffinity(0))))
        except OSError as e:  # a sandbox that refuses: the workers share the CPUs, as without this
            os.environ[PIN_ERROR] = str(e)


def pytest_xdist_auto_num_workers(config):
    """`-n auto` (pyproject.toml): one worker per CPU this process may use, at most MAX_WORKERS and as many
    as the available memory holds (2 on the 2-core machines the suite's times are measured on)."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cpus, MAX_WORKERS, available_bytes() // WORKER_BYTES))


def pytest_unconfigure(config):
    if getattr(config, "jaxnav_cache_owner", False):
        shutil.rmtree(os.environ.pop("JAXNAV_TEST_CACHE"), ignore_errors=True)


# The test files, the heaviest first: the two workers take whole files in this order, so the longest start
# first and neither waits alone at the end (longest-processing-time-first). Files not named here follow in
# their usual order. Worker-seconds on a 2-core Intel Xeon, as the suite compiles at -O0, beside each; the
# order was set by earlier figures, and sorting by these measured slower (245 s against 236-238 s).
HEAVIEST_FIRST = ["test_obstacles.py", "test_bank.py", "test_cli_bank.py", "test_parallel.py", "test_cli.py",
                  "test_bench.py", "test_trainer.py", "test_hosts.py", "test_fleet_cli.py", "test_fleet_learning.py",
                  "test_robot_learning.py", "test_fleet.py", "test_robot.py", "test_rosmap.py", "test_failures.py",
                  "test_controllers.py", "test_env.py", "test_adapters.py", "test_learner.py", "test_policy.py"]


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVIEST_FIRST)}
    items.sort(key=lambda item: rank.get(os.path.basename(str(item.fspath)), len(rank)))  # stable: order kept within files

"""The project's jit: same results as jax.jit, without YNNPACK fusions on CPU, and an escape hatch; the
suite's own compile flags."""
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import compiler
from jaxnav.errors import ConfigError


def _mlp(w, x):
    return jnp.tanh(jnp.tanh(x @ w) @ w.T)


def reassociation_bound(w: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Elementwise bound on how far two fp32 evaluations of `_mlp` may differ when each sums its dot
    products in its own order (and evaluates tanh with its own few-ulp approximation).

    A length-n sum of products computed in any order is within n * u * sum |terms| of the exact one
    (u = 2^-24), so the two programs differ by at most twice that; tanh is 1-Lipschitz and each
    implementation is within a few ulp (here 8 * u, relative) of the exact value. Layer by layer:
    e1 = 2 n1 u (|x| @ |w|) + 8 u for h = tanh(x @ w), then e2 = 2 n2 u (|h| @ |w.T|) + e1 @ |w.T| + 8 u."""
    u = 2.0**-24
    h = np.tanh(x @ w)
    e1 = 2 * x.shape[1] * u * (np.abs(x) @ np.abs(w)) + 8 * u
    return 2 * h.shape[1] * u * (np.abs(h) @ np.abs(w.T)) + e1 @ np.abs(w.T) + 8 * u


def test_jit_matches_jax_jit_and_drops_library_fusions():
    w = jax.random.normal(jax.random.PRNGKey(0), (64, 32))
    x = jax.random.normal(jax.random.PRNGKey(1), (256, 64))
    ours, plain = compiler.jit(_mlp), jax.jit(_mlp)
    # two differently compiled programs: equal within what fp32 reassociation allows, not bit for bit
    # (measured: 5e-6 at most on an AVX-512 Xeon, where this bound is 4e-3 to 1.5e-2)
    bound = reassociation_bound(np.asarray(w, np.float64), np.asarray(x, np.float64))
    diff = np.abs(np.asarray(ours(w, x), np.float64) - np.asarray(plain(w, x), np.float64))
    assert np.all(diff <= bound), f"largest excess over the bound: {np.max(diff - bound):.3g}"
    if jax.default_backend() == "cpu" and compiler.options():
        assert compiler.options() == compiler.CPU_OPTIONS
        assert "ynn" not in ours.lower(w, x).compile().as_text()


def test_defaults_kept_when_asked(monkeypatch):
    monkeypatch.setenv("JAXNAV_XLA_DEFAULTS", "1")
    compiler.options.cache_clear()
    try:
        assert compiler.options() == {}
        w = jnp.ones((8, 8))
        np.testing.assert_allclose(compiler.jit(_mlp)(w, w), jax.jit(_mlp)(w, w))
    finally:
        compiler.options.cache_clear()


def test_the_suite_and_its_children_compile_with_its_flags():
    """conftest.py's compile flags reach this worker and the environments its subprocesses get, the
    two-device child's included (its device flag added, not put in their place)."""
    from helpers import cli_env
    from test_parallel import two_devices_env
    assert "--xla_force_host_platform_device_count=2" in two_devices_env()["XLA_FLAGS"].split()
    want = os.environ["JAXNAV_TEST_XLA_FLAGS"].split()  # what conftest.py added (FAST_COMPILE unless told)
    if not want:
        pytest.skip("the suite compiles with XLA's defaults here (JAXNAV_TEST_XLA_FLAGS empty, or unknown flags)")
    for flags in (os.environ["XLA_FLAGS"], cli_env()["XLA_FLAGS"], two_devices_env()["XLA_FLAGS"]):
        assert set(want) <= set(flags.split()), flags


def test_the_suite_caches_every_program():
    """conftest.py's cache setting reached this worker's JAX and its subprocesses' environments: every
    program goes in the session's compilation cache, however fast it compiled."""
    from helpers import cli_env
    assert jax.config.jax_persistent_cache_min_compile_time_secs == 0
    assert jax.config.jax_compilation_cache_dir == os.environ["JAXNAV_TEST_CACHE"]
    assert cli_env()["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] == "0"
    assert cli_env()["JAXNAV_CACHE_DIR"] == os.environ["JAXNAV_TEST_CACHE"] and "JAX_COMPILATION_CACHE_DIR" not in cli_env()


def test_cache_folder_is_the_users_or_the_default_or_none(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert compiler.cache_folder({"JAXNAV_CACHE_DIR": ""}) is None  # empty: no cache
    given = tmp_path / "given"
    assert compiler.cache_folder({"JAXNAV_CACHE_DIR": str(given)}) == str(given) and given.is_dir()
    assert compiler.cache_folder({"XDG_CACHE_HOME": str(tmp_path / "xdg")}) == str(tmp_path / "xdg" / "jaxnav" / "xla")
    assert compiler.cache_folder({"XDG_CACHE_HOME": str(blocker)}) is None  # the default cannot be made: none
    with pytest.raises(ConfigError, match="JAXNAV_CACHE_DIR .*cannot write there"):
        compiler.cache_folder({"JAXNAV_CACHE_DIR": str(blocker / "sub")})


def test_prune_cache_deletes_the_oldest_first(tmp_path):
    for k in range(6):  # 6 files of 100 bytes, file k last modified at time 1000 + k
        f = tmp_path / ("sub" if k % 2 else "") / f"e{k}-cache"
        f.parent.mkdir(exist_ok=True)
        f.write_bytes(bytes(100))
        os.utime(f, (1000 + k, 1000 + k))
    assert compiler.prune_cache(str(tmp_path), 350) == 300
    left = sorted(p.name for p in tmp_path.rglob("*-cache"))
    assert left == ["e3-cache", "e4-cache", "e5-cache"]
    assert compiler.prune_cache(str(tmp_path), 350) == 0


def test_use_cache_leaves_jaxs_own_setting_alone(tmp_path):
    session = jax.config.jax_compilation_cache_dir  # this worker's, set through JAX_COMPILATION_CACHE_DIR
    assert compiler.use_cache({"JAXNAV_CACHE_DIR": str(tmp_path / "elsewhere")}) == session
    assert jax.config.jax_compilation_cache_dir == session and not (tmp_path / "elsewhere").exists()


@pytest.mark.slow
def test_use_cache_keeps_a_fresh_process_programs(tmp_path):
    """In a process without JAX's own cache setting, `use_cache` (as train.py and eval.py call it) sends
    what it compiles to JAXNAV_CACHE_DIR."""
    import subprocess
    import sys

    from helpers import ROOT, cli_env
    folder = tmp_path / "cache"
    env = {**cli_env(), "JAXNAV_CACHE_DIR": str(folder), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    code = "from jaxnav import compiler; import jax; print(compiler.use_cache()); jax.jit(lambda x: 2 * x)(1.0)"
    proc = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == str(folder) and list(folder.rglob("*-cache"))


def test_a_cache_folder_that_cannot_be_written_is_a_clean_error(tmp_path, monkeypatch):
    from helpers import assert_clean_error, inproc
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("JAXNAV_CACHE_DIR", str(blocker / "sub"))
    session = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", None)  # as a user's process has it (this one keeps its cache)
    try:
        for script, flag in (("train.py", "--total-steps"), ("eval.py", "--episodes")):  # refused first, before the flag
            assert_clean_error(inproc(script, "--map", "room16.png", flag, "0"), "JAXNAV_CACHE_DIR", "cannot write there")
    finally:
        jax.config.update("jax_compilation_cache_dir", session)


def test_the_learning_programs_compile_at_their_own_level(monkeypatch):
    """Under conftest.py's fast-compile flags (LLVM -O0) the learning tests' programs compile at -O1, as
    their margins were measured, with the project's options (or none, for the follower's); under any
    other flags (a user's compile, or flags of one's own), as everything else."""
    from conftest import FAST_COMPILE, FAST_LEVEL
    from helpers import learning_options
    level = {"xla_backend_optimization_level": 1}
    for fast in (FAST_COMPILE, FAST_LEVEL):  # all of them, or the level alone (an XLA that knows only it)
        monkeypatch.setenv("JAXNAV_TEST_XLA_FLAGS", fast)
        assert learning_options() == {**compiler.options(), **level}
        assert learning_options(project_options=False) == level
    for other in ("", "--xla_backend_optimization_level=1"):
        monkeypatch.setenv("JAXNAV_TEST_XLA_FLAGS", other)
        assert learning_options() == compiler.options() and learning_options(project_options=False) == {}


@pytest.mark.slow
def test_the_suite_keeps_the_fast_compile_flags_this_xla_knows(monkeypatch):
    """A flag this XLA does not know (as JAX 0.11.2's XLA does not know --xla_cpu_use_fusion_emitters) is
    dropped with a warning naming it, and the others stay: an unknown flag in XLA_FLAGS would abort every
    worker. The probes run in child processes."""
    from conftest import FAST_LEVEL, suite_xla_flags
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX2")
    monkeypatch.setenv("JAXNAV_TEST_XLA_FLAGS", f"{FAST_LEVEL} --xla_no_such_flag=true")
    with pytest.warns(UserWarning, match="does not accept --xla_no_such_flag=true: the tests compile without it"):
        flags, added = suite_xla_flags()
    assert (flags, added) == (f"--xla_cpu_max_isa=AVX2 {FAST_LEVEL}", FAST_LEVEL)


def test_workers_get_cpus_of_their_own():
    """conftest.py gives each test worker every n-th CPU, none shared while there are enough, and this
    worker (and so its subprocesses) runs on its share only."""
    from conftest import PIN_ERROR, worker_cpus, xdist_worker
    assert [worker_cpus(w, 2, [0, 1]) for w in range(2)] == [[0], [1]]
    assert [worker_cpus(w, 6, list(range(16))) for w in (0, 5)] == [[0, 6, 12], [5, 11]]
    assert [worker_cpus(w, 3, [0, 1]) for w in range(3)] == [[0], [1], [0]]  # more workers than CPUs: shared
    assert worker_cpus(0, 1, [2, 3]) == [2, 3]
    me = xdist_worker()
    if not (me and hasattr(os, "sched_getaffinity")):
        pytest.skip("not a pytest-xdist worker on Linux")
    if PIN_ERROR in os.environ:
        pytest.skip(f"this system refused to pin the worker: {os.environ[PIN_ERROR]}")
    mine = os.sched_getaffinity(0)
    given = sorted(os.sched_getaffinity(os.getppid()))  # pytest's own process, which starts the workers
    assert sorted(mine) == worker_cpus(*me, given)
    probe = "import os; print(sorted(os.sched_getaffinity(0)))"
    assert subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True).stdout.strip() == str(sorted(mine))

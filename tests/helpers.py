"""What the CLI tests share: the tiny training config, running train.py and eval.py as a user does (a
subprocess) or in this process, and the one-line error check."""
import contextlib
import io
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable

import numpy as np
from PIL import Image

# the benchmark's compiled reset, shared by every test: one program per params shape and env count (an
# eager reset compiles each of its operations on first use, about a hundred small programs)
from jaxnav.studies.bench import reset  # noqa: F401

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = ["--map", "room16.png", "--num-envs", "16", "--total-steps", "4800", "--batch-size", "32",
        "--updates-per-iter", "1", "--buffer-size", "512", "--warmup-steps", "64", "--conv", "4x3x2",
        "--hidden", "32", "--goal-features", "8", "--chunk-iters", "10", "--eval-episodes", "20",
        "--min-goal-dist", "4", "--max-steps", "50", "--paper"]  # the tests' runs: the paper's configuration


# The session's persistent compilation cache (conftest.py makes and removes it): runs of the same config
# (repeated, killed, resumed, interrupted) compile their program once.
CACHE = os.environ.get("JAXNAV_TEST_CACHE") or os.path.join(tempfile.gettempdir(), f"jaxnav-test-xla-cache-{os.getpid()}")


def learning_options(project_options: bool = True) -> dict:
    """The compiler options of a learning test's programs: the project's (`compiler.options()`, unless
    `project_options=False`) and, when the suite compiles at conftest.py's FAST_LEVEL (LLVM -O0: with the
    rest of FAST_COMPILE, or what this XLA knows of it), its LEARNING_LEVEL (-O1: their programs run long).
    A per-program option: the same program as with that level in XLA_FLAGS (measured: bit-identical
    parameters after the room's learning run)."""
    from conftest import FAST_LEVEL, LEARNING_LEVEL

    from jaxnav import compiler
    fast = FAST_LEVEL in os.environ.get("JAXNAV_TEST_XLA_FLAGS", "").split()
    return {**(compiler.options() if project_options else {}),
            **({"xla_backend_optimization_level": LEARNING_LEVEL} if fast else {})}


def learning_jit(fn: Callable, project_options: bool = True) -> Callable:
    """`jax.jit(fn)` with `learning_options()`: for a learning test's training and its evaluations."""
    import jax
    options = learning_options(project_options)
    return jax.jit(fn, compiler_options=options) if options else jax.jit(fn)


def cli_env():
    """A child's environment: the session's cache as train.py and eval.py find theirs (JAXNAV_CACHE_DIR),
    not as JAX's own setting, which they would leave alone."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    return {**env, "JAX_PLATFORMS": "cpu", "JAXNAV_CACHE_DIR": CACHE}


def inproc(script, *args, cwd=ROOT):
    """What `cli` does, in this process: train.py's or eval.py's main() (all the script runs) with its
    output captured, so the many error paths and evaluations need no new interpreter. An exception that
    main() lets through fails the test with its traceback."""
    from jaxnav.cli import eval as eval_cli
    from jaxnav.cli import train as train_cli
    main = {"train.py": train_cli.main, "eval.py": eval_cli.main}[script]
    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as e:  # argparse's own errors
                code = e.code
    finally:
        os.chdir(here)
    return subprocess.CompletedProcess([script, *args], code, out.getvalue(), err.getvalue())


def cli(script, *args, timeout=240, cwd=ROOT):
    env = cli_env()
    return subprocess.run([sys.executable, os.path.join(ROOT, script), *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout, env=env)


def assert_clean_error(proc, *needles):
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def room(size=24) -> np.ndarray:
    lum = np.full((size, size), 255, np.uint8)
    lum[size // 2 - 1: size // 2 + 1, size // 2 - 1: size // 2 + 1] = 0
    return lum


def write_unusual_maps(folder) -> list[str]:
    """The same small room in every unusual but valid format: 16-bit, palette, RGBA, 1-bit, BMP, Moving AI."""
    os.makedirs(folder, exist_ok=True)
    lum = room()
    paths = {kind: os.path.join(folder, f"m-{kind}.png") for kind in ("L16", "P", "RGBA", "1")}
    Image.fromarray(lum.astype(np.uint16) * 257).save(paths["L16"])
    Image.fromarray(lum).convert("P").save(paths["P"])
    rgba = np.zeros(lum.shape + (4,), np.uint8)
    rgba[..., 3] = 255 - lum  # transparent = free
    Image.fromarray(rgba).save(paths["RGBA"])
    Image.fromarray(lum).convert("1").save(paths["1"])
    paths["BMP"] = os.path.join(folder, "m.bmp")
    Image.fromarray(lum).convert("RGB").save(paths["BMP"])
    paths["MAP"] = os.path.join(folder, "m.map")
    rows = ["".join("@" if v == 0 else "." for v in r) for r in lum]
    head = f"type octile\nheight {lum.shape[0]}\nwidth {lum.shape[1]}\nmap\n"
    open(paths["MAP"], "w").write(head + "\n".join(rows) + "\n")
    return list(paths.values())

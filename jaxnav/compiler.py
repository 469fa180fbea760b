"""How the project's programs are compiled: `jit` is `jax.jit` with XLA:CPU's YNNPACK fusions off, and
train.py and eval.py keep what they compiled on disk (`use_cache`).

On CPU, XLA hands dots (and some element-wise work) to the YNNPACK library by default. For this
project's small matrices (rows: a batch of 256; columns: at most 288) its kernels are slower than
XLA's own (docs/speed.md#design-choices-measured; `python -m jaxnav.studies.bench` measures both). Other
backends get plain `jax.jit`, as does an XLA that does not know the option. `JAXNAV_XLA_DEFAULTS=1`
in the environment keeps XLA's defaults everywhere (to compare).

train.py and eval.py turn on JAX's persistent compilation cache in a folder of the project's own
(`cache_folder`): a later run of the same config loads its programs instead of compiling them again.
The same program is loaded, so its results are those of the run that compiled it.
"""
from __future__ import annotations

import functools
import os
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp

from jaxnav.errors import ConfigError

CACHE_ENV = "JAXNAV_CACHE_DIR"  # where train.py and eval.py keep compiled programs; empty: nowhere
CACHE_MAX_BYTES = 2**30  # the folder is cut back to this size, oldest entries first, when a CLI starts
CPU_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}  # the empty list: no YNNPACK fusions


@functools.cache
def options() -> dict[str, str]:
    """The compiler options `jit` adds on this backend (empty: none)."""
    if os.environ.get("JAXNAV_XLA_DEFAULTS", "") not in ("", "0") or jax.default_backend() != "cpu":
        return {}
    try:  # a jax without `compiler_options`, or an XLA without the option, keeps its defaults
        jax.jit(lambda x: x + 1, compiler_options=CPU_OPTIONS).lower(jnp.float32(0)).compile()
    except (TypeError, RuntimeError):
        return {}
    return dict(CPU_OPTIONS)


def jit(fn: Callable, **kwargs) -> Callable:
    """`jax.jit(fn, **kwargs)` compiled with `options()`."""
    opts = options()
    return jax.jit(fn, compiler_options=opts, **kwargs) if opts else jax.jit(fn, **kwargs)


def cache_folder(environ: Mapping[str, str] = os.environ) -> str | None:
    """The folder of the compilation cache: $JAXNAV_CACHE_DIR, else $XDG_CACHE_HOME/jaxnav/xla (by default
    ~/.cache/jaxnav/xla); None when JAXNAV_CACHE_DIR is empty (no cache), or when the default folder
    cannot be made. A JAXNAV_CACHE_DIR that cannot be written raises ConfigError."""
    given = environ.get(CACHE_ENV)
    if given is not None and not given.strip():
        return None
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = os.path.abspath(os.path.expanduser(given if given is not None else os.path.join(base, "jaxnav", "xla")))
    try:
        os.makedirs(path, exist_ok=True)
        writable, why = os.access(path, os.W_OK | os.X_OK), "permission denied"
    except OSError as e:
        writable, why = False, e.strerror or str(e)
    if writable:
        return path
    if given is None:  # the default folder: no cache, silently
        return None
    raise ConfigError(f"{CACHE_ENV} {given}: cannot write there ({why}); set it to a writable folder, or to "
                      f"empty for no cache")


def prune_cache(path: str, max_bytes: int = CACHE_MAX_BYTES) -> int:
    """Delete the oldest files (by modification time) of the cache folder `path` until it holds at most
    `max_bytes`; the number of bytes deleted. A file another process removed first is skipped."""
    files = []
    for root, _, names in os.walk(path):
        for name in names:
            try:
                st = os.stat(os.path.join(root, name))
            except OSError:
                continue
            files.append((st.st_mtime, st.st_size, os.path.join(root, name)))
    total, freed = sum(f[1] for f in files), 0
    for _, size, name in sorted(files):
        if total - freed <= max_bytes:
            break
        try:
            os.remove(name)
            freed += size
        except OSError:
            pass
    return freed


def use_cache(environ: Mapping[str, str] = os.environ) -> str | None:
    """Turn on JAX's persistent compilation cache in `cache_folder()` for this process (before its first
    compilation), cut back to CACHE_MAX_BYTES; the folder used, or None. A cache set up through JAX itself
    (JAX_COMPILATION_CACHE_DIR, or jax.config) is left as it is, and its folder returned."""
    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    path = cache_folder(environ)
    if path is None:
        return None
    prune_cache(path)
    jax.config.update("jax_compilation_cache_dir", path)
    return path

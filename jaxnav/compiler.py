"""How the project's programs are compiled: `jit` is `jax.jit` with XLA:CPU's YNNPACK fusions off.

On CPU, XLA hands dots (and some element-wise work) to the YNNPACK library by default. For this
project's small matrices (rows: a batch of 256; columns: at most 288) its kernels are slower than
XLA's own: on a 2-core AMD EPYC the learner's update takes 13.3 ms with them and 10.3 ms without, and
the whole training loop runs 25% faster without (`python -m jaxnav.bench` measures both). Other
backends get plain `jax.jit`, as does an XLA that does not know the option. `JAXNAV_XLA_DEFAULTS=1`
in the environment keeps XLA's defaults everywhere (to compare).
"""
from __future__ import annotations

import functools
import os
from typing import Callable

import jax
import jax.numpy as jnp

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

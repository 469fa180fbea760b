"""The project's jit: same results as jax.jit, without YNNPACK fusions on CPU, and an escape hatch."""
import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import compiler


def _mlp(w, x):
    return jnp.tanh(jnp.tanh(x @ w) @ w.T)


def test_jit_matches_jax_jit_and_drops_library_fusions():
    w = jax.random.normal(jax.random.PRNGKey(0), (64, 32))
    x = jax.random.normal(jax.random.PRNGKey(1), (256, 64))
    ours, plain = compiler.jit(_mlp), jax.jit(_mlp)
    np.testing.assert_allclose(ours(w, x), plain(w, x), rtol=1e-5, atol=1e-6)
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

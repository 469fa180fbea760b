"""sparse.update_where: an expensive per-row function computed only for the rows that need it."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.env import sparse


@pytest.mark.parametrize("p", [0.0, 0.01, 0.3, 1.0])
@pytest.mark.parametrize("n", [1, 33, 5000])  # the mask packs 32 rows to a word: one, a word and one, many
def test_first_rows_equals_nonzero(p, n):
    mask = jax.random.uniform(jax.random.PRNGKey(0), (n,)) < p
    for size in (1, 16, 256):
        np.testing.assert_array_equal(jax.jit(sparse.first_rows, static_argnums=1)(mask, size),
                                      jnp.nonzero(mask, size=size, fill_value=n)[0])


def test_nth_bit_finds_every_set_bit():
    words = [1, 0x80000000, 0xFFFFFFFF, 0b1011000, 0x12345678]
    pairs = [(w, r + 1, b) for w in words for r, b in enumerate(b for b in range(32) if (w >> b) & 1)]
    word, rank, bit = (np.array(c) for c in zip(*pairs))
    got = jax.jit(sparse.nth_bit)(jnp.asarray(word, jnp.uint32), jnp.asarray(rank, jnp.int32))
    np.testing.assert_array_equal(got, bit)


def test_update_where_replaces_exactly_the_masked_rows_in_as_many_rounds_as_needed():
    """Rows where the mask is set get fn's value, the others keep theirs, whether they fit one round or
    need 40 (200 rows, 5 per round); fn sees only masked rows (and the repeated last row in unused slots)."""
    x = jnp.arange(200, dtype=jnp.float32)
    out = jnp.full(200, -1.0)
    for mask in (x % 50 == 3, x >= 0, x < 0):
        got = jax.jit(lambda m: sparse.update_where(m, lambda rows: x[rows] * 10.0, out, 5))(mask)
        np.testing.assert_array_equal(got, jnp.where(mask, x * 10.0, -1.0))

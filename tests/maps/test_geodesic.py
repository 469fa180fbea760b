"""The JAX geodesic distance field against the NumPy reference, and in a U-shaped trap."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxnav.maps import geodesic, shortest

field = jax.jit(geodesic.distance_field)


def random_case(seed: int, fn):
    """A random 9x11 map (30% blocked), a free goal cell on it, `fn`'s field and the exact NumPy reference;
    None when the map has no free cell."""
    rng = np.random.default_rng(seed)
    blocked = rng.random((9, 11)) < 0.3
    free = np.argwhere(~blocked)
    if len(free) == 0:
        return None
    goal = free[rng.integers(len(free))]
    got = np.asarray(fn(jnp.asarray(blocked), jnp.asarray(goal, jnp.int32)))
    return blocked, goal, got, shortest.distance_field(blocked, tuple(goal))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_matches_numpy_reference(seed):
    case = random_case(seed, field)
    if case is None:
        return
    _, _, got, want = case
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    np.testing.assert_allclose(got[np.isfinite(want)], want[np.isfinite(want)], rtol=1e-5)


U_TRAP = """
...........
...........
...#####...
...#...#...
...#...#...
...#...#...
...........
...........
"""


def test_u_trap_sends_the_agent_away_from_the_straight_line():
    blocked = np.array([[c == "#" for c in r.strip()] for r in U_TRAP.strip().splitlines()])
    goal, agent = (0, 5), (4, 5)  # goal above the U's closed top, agent inside the U
    d = np.asarray(field(jnp.asarray(blocked), jnp.asarray(goal, jnp.int32)))
    # out of the open bottom, round a side and over the top: 8 + 2 sqrt 2 = 12.83, against 4 in a straight line
    assert d[agent] == pytest.approx(shortest.shortest_length(blocked, agent, goal), rel=1e-6)
    assert d[agent] > 4 + 3
    # the steepest-descent neighbour points downwards, away from the goal straight above
    nbrs = [(agent[0] + a, agent[1] + b) for a in (-1, 0, 1) for b in (-1, 0, 1) if (a, b) != (0, 0)]
    best = min(nbrs, key=lambda c: d[c])
    assert best[0] > agent[0]


def test_vmap_over_goals():
    blocked = jnp.zeros((6, 7), bool)
    goals = jnp.array([[0, 0], [5, 6]], jnp.int32)
    d = jax.vmap(geodesic.distance_field, (None, 0))(blocked, goals)
    assert float(d[0, 5, 6]) == np.float32(5 * 2**0.5 + 1) and float(d[1, 0, 0]) == float(d[0, 5, 6])


eikonal = jax.jit(geodesic.eikonal_field)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_eikonal_against_the_exact_search(seed):
    """Same reachable set as the exact search (4-connected free space), and a distance between 0.9x the
    8-connected length and the 4-connected step count (every update is at most the best neighbour + 1).

    An any-angle path is at least the 8-connected length / 1.0824, but the first-order scheme is no path:
    where its front bends round a corner it can come out shorter. Measured over 29,446 random maps (seeds
    0-29,999 of `random_case`): at least 0.9066x the 8-connected length, and 7 of them below 1 / 1.0824
    (seed 7716 among them). A tighter upper bound does not hold: along a one-cell staircase only one
    neighbour is ever upwind, so the scheme counts 4-connected steps there (measured over 3,000 random
    maps: up to 1.21x the 8-connected length). Accuracy in the open is the next test's."""
    case = random_case(seed, eikonal)
    if case is None:
        return
    blocked, goal, got, want = case
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    ok = np.isfinite(want)
    steps = shortest.distance_field(blocked, tuple(goal), moves=shortest.MOVES[:4])
    assert np.all(got[ok] >= 0.9 * want[ok] - 1e-4)
    assert np.all(got[ok] <= steps[ok] + 1e-4)


def test_eikonal_open_grid_close_to_straight_line_distance():
    d = np.asarray(eikonal(jnp.zeros((41, 41), bool), jnp.array([20, 20], jnp.int32)))
    ii, jj = np.meshgrid(np.arange(41), np.arange(41), indexing="ij")
    e = np.hypot(ii - 20, jj - 20)
    # the first-order scheme overestimates along diagonals (measured: by 1.02 cells at 28 cells out)
    assert np.all(d >= e - 1e-4) and np.all(d <= 1.03 * e + 0.5)


@pytest.mark.parametrize("descent", geodesic.DESCENTS)
def test_guidance_direction_in_the_open_is_close_to_the_true_heading(descent):
    fields = geodesic.field_table(np.zeros((60, 60), bool), np.array([[30, 30]]))
    pts = np.random.default_rng(0).uniform(2, 58, (1000, 2)).astype(np.float32)
    _, g = jax.jit(jax.vmap(lambda p: geodesic.sample(fields, 0, p, descent)))(jnp.asarray(pts))
    true = np.array([30.5, 30.5]) - pts
    far = np.linalg.norm(true, axis=1) > 3
    cos = np.sum(-np.asarray(g) * true, 1) / np.linalg.norm(g, axis=1) / np.linalg.norm(true, axis=1)
    err = np.degrees(np.arccos(np.clip(cos[far], -1, 1)))
    # measured: central 6.5 and 10.4 degrees, upwind 4.7 and 6.9; the 8-connected field's gradient: 19 and 21
    assert np.percentile(err, 95) < 8 and err.max() < 12


def test_upwind_descent_has_no_rest_point_against_a_wall():
    """The rest point a follower of the central gradient stalls at on scatter-20 (measured: 18 of 500
    episodes time out there): beside a blocked cell below it, the central differences of the four
    centres around it cancel along the wall, so the direction points straight into the wall. The upwind
    differences point along the wall, towards where the path goes round the blocked cell."""
    from jaxnav.maps.files import read_blocked, resolve_map_path
    blocked = read_blocked(resolve_map_path("families/scatter-20.png"))
    assert blocked[28, 11] and not blocked[27, 11] and not blocked[27, 12] and not blocked[28, 12]
    fields = geodesic.field_table(blocked, np.array([[53, 59]]))
    pos = jnp.array([27.999, 11.907], jnp.float32)
    central = np.asarray(geodesic.sample(fields, 0, pos, "central")[1])
    upwind = np.asarray(geodesic.sample(fields, 0, pos, "upwind")[1])
    assert -central[0] > 0.5 and abs(central[1]) < 0.05  # into the wall below, nothing along it
    assert -upwind[1] > 0.3  # along the wall, to the right (measured: 0.42)


def test_upwind_difference_only_steps_towards_a_lower_reachable_neighbour():
    lo, mid, hi = jnp.array([5.0, 3.0, 9.0, 2.0]), jnp.array([4.0, 4.0, 4.0, 4.0]), jnp.array([3.0, 5.0, 9.0, 1.0])
    free_lo, free_hi = jnp.array([True, True, True, True]), jnp.array([True, True, True, False])
    # hi lower: hi - mid; lo lower: mid - lo; neither lower: 0; the lower one blocked: the free one, if lower
    np.testing.assert_allclose(geodesic._upwind(lo, mid, hi, free_lo, free_hi), [-1.0, 1.0, 0.0, 2.0])

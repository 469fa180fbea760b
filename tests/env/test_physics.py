"""Physics on tiny hand-drawn maps: collision, patches, wall distance, reward."""
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.env import physics
from jaxnav.maps.grid import wall_distance


def grid(text: str) -> np.ndarray:
    """A hand-drawn map: '#' blocked, '.' free, one row per line."""
    rows = [r.strip() for r in text.strip().splitlines()]
    return np.array([[c == "#" for c in r] for r in rows])


def occ(text: str) -> jax.Array:
    return jnp.asarray(physics.pad_occupancy(grid(text)))


JIT = [pytest.param(False, id="eager"), pytest.param(True, id="jit")]


def run_move(o, p, v, jit):
    fn = jax.jit(physics.move) if jit else physics.move
    if jit:
        out = fn(o, jnp.asarray(p, jnp.float32), jnp.asarray(v, jnp.float32))
    else:
        with jax.disable_jit():
            out = fn(o, jnp.asarray(p, jnp.float32), jnp.asarray(v, jnp.float32))
    pos, _, contact = out
    return np.asarray(pos), bool(contact)


OPEN = """
.....
.....
.....
.....
.....
"""
WALL = """
..#..
..#..
..#..
..#..
..#..
"""
CORNER = """
.....
.#...
..#..
.....
.....
"""


@pytest.mark.parametrize("jit", JIT)
def test_free_move_is_exact(jit):
    pos, contact = run_move(occ(OPEN), (2.5, 2.5), (0.7, -0.4), jit)
    np.testing.assert_allclose(pos, (3.2, 2.1), atol=1e-6)
    assert not contact


@pytest.mark.parametrize("jit", JIT)
def test_straight_into_wall_stops_at_face(jit):
    # wall is column 2 = [2, 3); moving right from col 1.5 by 1.0 stops just before col 2.0
    pos, contact = run_move(occ(WALL), (1.5, 1.5), (0.0, 1.0), jit)
    np.testing.assert_allclose(pos, (1.5, 2.0 - physics.EDGE_EPS), atol=1e-6)
    assert contact


@pytest.mark.parametrize("jit", JIT)
def test_one_cell_wall_at_full_speed(jit):
    # from col 1.9, a full-speed move would land at col 2.9 (inside the wall) or past it at speed 1.2
    for v in (1.0, 1.2):
        pos, contact = run_move(occ(WALL), (3.5, 1.9), (0.0, v), jit)
        assert pos[1] < 2.0 and contact
    pos, contact = run_move(occ(WALL), (0.5, 1.95), (0.9, 1.0), jit)
    assert pos[1] < 2.0 and contact


@pytest.mark.parametrize("jit", JIT)
def test_diagonal_into_wall_slides_along_it(jit):
    # moving (+0.5 rows, +1 col) from (1.5, 1.5): hits col 2 at t = 0.5 (row 1.75), slides down to row 2.0
    pos, contact = run_move(occ(WALL), (1.5, 1.5), (0.5, 1.0), jit)
    np.testing.assert_allclose(pos, (2.0, 2.0 - physics.EDGE_EPS), atol=1e-5)
    assert contact


@pytest.mark.parametrize("jit", JIT)
def test_move_along_wall_is_free(jit):
    # sliding parallel to the wall face, touching nothing
    pos, contact = run_move(occ(WALL), (0.5, 1.5), (1.0, 0.0), jit)
    np.testing.assert_allclose(pos, (1.5, 1.5), atol=1e-6)
    assert not contact


@pytest.mark.parametrize("jit", JIT)
def test_diagonal_corner_squeeze_is_blocked(jit):
    # cells (1,1) and (2,2) touch at the corner (2,2); the segment (1.5,2.5)->(2.5,1.5) passes exactly
    # through that corner, between the two blocked squares: it must not get through
    pos, contact = run_move(occ(CORNER), (1.5, 2.5), (1.0, -1.0), jit)
    assert contact
    assert np.all(np.floor(pos) == (1, 2))


@pytest.mark.parametrize("jit", JIT)
def test_corner_with_one_free_side_slides(jit):
    # from (0.5, 0.5) towards (1.5, 1.5) = blocked cell (1,1) through its corner: both sides (0,1), (1,0)
    # are free, so the agent stops at the corner rather than entering the blocked cell
    pos, contact = run_move(occ(CORNER), (0.5, 0.5), (1.0, 1.0), jit)
    assert contact
    assert np.all(np.floor(pos) == (0, 0))


@pytest.mark.parametrize("jit", JIT)
def test_map_border_blocks(jit):
    pos, contact = run_move(occ(OPEN), (0.5, 4.5), (-1.0, 1.0), jit)
    np.testing.assert_allclose(pos, (0.0, 5.0 - physics.EDGE_EPS), atol=1e-5)
    assert contact
    pos, contact = run_move(occ(OPEN), (4.6, 0.3), (1.0, -1.0), jit)
    np.testing.assert_allclose(pos, (5.0 - physics.EDGE_EPS, 0.0), atol=1e-5)


@pytest.mark.parametrize("jit", JIT)
def test_start_next_to_wall(jit):
    # agent already at the wall face: moving into it does nothing, moving away is free
    pos, contact = run_move(occ(WALL), (2.5, 2.0 - physics.EDGE_EPS), (0.0, 0.5), jit)
    np.testing.assert_allclose(pos, (2.5, 2.0 - physics.EDGE_EPS), atol=1e-6)
    assert contact
    pos, contact = run_move(occ(WALL), (2.5, 2.0 - physics.EDGE_EPS), (0.0, -0.5), jit)
    np.testing.assert_allclose(pos, (2.5, 1.5 - physics.EDGE_EPS), atol=1e-5)
    assert not contact


PATCH_MAP = """
#..........
...........
...........
...........
...........
.....#.....
...........
...........
...........
...........
...........
"""


@pytest.mark.parametrize("sampler", [physics.patch_map_coordinates, physics.patch_slice])
def test_patch_at_cell_centre_is_the_grid(sampler):
    o = occ(PATCH_MAP)
    p = np.asarray(sampler(o, jnp.array([5.5, 5.5]), 11))
    np.testing.assert_array_equal(p, grid(PATCH_MAP).astype(np.float32))


@pytest.mark.parametrize("sampler", [physics.patch_map_coordinates, physics.patch_slice])
def test_patch_half_cell_offsets(sampler):
    o = occ(PATCH_MAP)
    # half a cell right of the centre: each sample averages two horizontal neighbours
    p = np.asarray(sampler(o, jnp.array([5.5, 6.0]), 11))
    assert p[5, 4] == pytest.approx(0.5) and p[5, 5] == pytest.approx(0.5) and p[5, 6] == 0.0
    # half a cell down and right: the blocked centre cell weighs 1/4 in four samples
    p = np.asarray(sampler(o, jnp.array([6.0, 6.0]), 11))
    for i, j in itertools.product((4, 5), (4, 5)):
        assert p[i, j] == pytest.approx(0.25)
    assert p[3, 3] == 0.0


@pytest.mark.parametrize("sampler", [physics.patch_map_coordinates, physics.patch_slice])
def test_patch_near_border_reads_blocked(sampler):
    o = occ(PATCH_MAP)
    # at (0.5, 10.5) the top five rows and right five columns of the patch lie outside the map
    p = np.asarray(sampler(o, jnp.array([0.5, 10.5]), 11))
    assert np.all(p[:5, :] == 1.0) and np.all(p[:, 6:] == 1.0)
    assert np.all(p[5:, :6] == grid(PATCH_MAP)[:6, 5:11].astype(np.float32))
    # a quarter cell from the top edge of cell row 0: the outside row weighs 1/4
    p = np.asarray(sampler(o, jnp.array([0.25, 5.5]), 11))
    assert p[5, 5] == pytest.approx(0.25)


@pytest.mark.slow
def test_samplers_agree_on_random_positions():
    rng = np.random.default_rng(0)
    o = jnp.asarray(physics.pad_occupancy(rng.random((20, 30)) < 0.3))
    pos = jnp.asarray(rng.uniform(0, 1, (500, 2)) * np.array([20, 30]), jnp.float32)
    a = jax.vmap(physics.patch_map_coordinates, (None, 0, None))(o, pos, 11)
    b = jax.vmap(physics.patch_slice, (None, 0, None))(o, pos, 11)
    assert float(jnp.max(jnp.abs(a - b))) < 1e-5


def brute_wall_distance(blocked: np.ndarray) -> np.ndarray:
    h, w = blocked.shape
    pad = np.pad(blocked, 1, constant_values=True)
    cells = np.argwhere(pad) - 1  # blocked squares in map coordinates
    out = np.empty((h, w))
    for i in range(h):
        for j in range(w):
            dy = np.maximum(np.abs(cells[:, 0] - i) - 0.5, 0)
            dx = np.maximum(np.abs(cells[:, 1] - j) - 0.5, 0)
            out[i, j] = np.sqrt(dy**2 + dx**2).min()
    return out


@pytest.mark.parametrize("seed", range(5))
def test_wall_distance_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    blocked = rng.random((rng.integers(5, 25), rng.integers(5, 25))) < rng.uniform(0.0, 0.3)
    np.testing.assert_allclose(wall_distance(blocked), brute_wall_distance(blocked), atol=1e-5)


def test_wall_distance_hand_values():
    blocked = grid(WALL)
    d = wall_distance(blocked)
    # cell (2, 0): centre (2.5, 0.5); the border (col < 0) is 0.5 away, the wall at col 2 is 1.5 away
    assert d[2, 0] == pytest.approx(0.5)
    assert d[2, 1] == pytest.approx(0.5)  # centre col 1.5: wall face at 2.0
    assert d[2, 2] == 0.0
    assert wall_distance(grid(OPEN))[2, 2] == pytest.approx(2.5)


def test_reward_terms_hand_computed():
    # r_margin at d_wall = 1.5: -0.3 * 2 ** -1.75 = -0.3 * 0.29730 = -0.089190
    m = float(physics.margin_penalty(jnp.float32(1.5), 0.3, 1.75, 6.0))
    assert m == pytest.approx(-0.3 * 2.0**-1.75, rel=1e-5)
    assert float(physics.margin_penalty(jnp.float32(6.5), 0.3, 1.75, 6.0)) == 0.0
    # d_wall 6.0 is still inside the margin: -0.3 * 6.5 ** -1.75 = -0.0112
    assert float(physics.margin_penalty(jnp.float32(6.0), 0.3, 1.75, 6.0)) == pytest.approx(-0.3 * 6.5**-1.75, rel=1e-5)
    # total: r_dist = -0.05 * 10 = -0.5; plus margin -0.089190; plus 10 when reached
    r = float(physics.reward(10.0, 1.5, False, 0.05, 0.3, 1.75, 6.0, 10.0, 1.0))
    assert r == pytest.approx(-0.5 - 0.3 * 2.0**-1.75, rel=1e-5)
    r = float(physics.reward(10.0, 1.5, True, 0.05, 0.3, 1.75, 6.0, 10.0, 0.0))
    assert r == pytest.approx(-0.5 + 10.0, rel=1e-6)


def test_goal_vector_convention():
    # d = (30, 40), |d| = 50: d / (50 + 10) = (0.5, 0.6667)
    g = np.asarray(physics.goal_vector(jnp.array([0.0, 0.0]), jnp.array([30.0, 40.0]), 10.0))
    np.testing.assert_allclose(g, (0.5, 40 / 60), atol=1e-6)
    # d = (0, 2.5): (0, 2.5 / 12.5) = (0, 0.2); the length grows with the distance
    g = np.asarray(physics.goal_vector(jnp.array([0.0, 0.0]), jnp.array([0.0, 2.5]), 10.0))
    np.testing.assert_allclose(g, (0.0, 0.2), atol=1e-6)
